"""Rejection of candidate trajectories (fg_rfid.fixed.rejection)."""

import numpy as np
import pytest

from fg_rfid.errors import EstimationError
from fg_rfid.fixed.rejection import hyperbola_mismatch, score_trajectory, select_trajectory
from fg_rfid.geometry import Area
from tests.fixed.synthetic import GEOM, NS

AREA = Area(0.0, 3.0, 0.0, 6.0)


def test_trajectory_leaving_the_area_is_rejected():
    t = np.arange(20) * NS // 10
    inside = np.stack([np.linspace(1, 2, 20), np.linspace(2, 3, 20)], axis=1)
    leaving = inside + np.array([0.0, 3.5])
    good = score_trajectory(t, inside, AREA, 2.0, 0.1, (0, 0))
    bad = score_trajectory(t, leaving, AREA, 2.0, 0.1, (0, -1))
    assert not good.rejected and bad.rejected and bad.outside > 0 and bad.impossible_steps == 0
    assert select_trajectory([bad, good]) == 1


def test_impossible_step_is_rejected():
    t = np.arange(20) * NS // 10
    xy = np.stack([np.full(20, 1.5), np.linspace(2, 3, 20)], axis=1)
    xy[10:, 0] += 0.5  # 0.5 m in 0.1 s: 5 m/s
    jump = score_trajectory(t, xy, AREA, 2.0, 0.1)
    assert jump.rejected and jump.impossible_steps == 1 and jump.outside == 0
    nan = xy.copy()
    nan[3] = np.nan
    assert score_trajectory(t, nan, AREA, 2.0, 0.1).outside == 1


def test_non_logical_positions_reject_a_trajectory():
    # a wrong reading that the network maps to a quiet spot inside the area: inside, no
    # fast step, but its positions do not produce the distance differences it came from
    t = np.arange(20) * NS // 10
    xy = np.stack([np.linspace(1, 1.5, 20), np.linspace(3, 4, 20)], axis=1)
    true_dd = GEOM.distance_differences(xy[:, 0], xy[:, 1])
    wrong_dd = true_dd - np.array([0.1729, 0.0])
    blob = np.tile([[1.4, 2.0]], (20, 1))
    good = score_trajectory(
        t, xy, AREA, 2.0, 0.1, (0, 0), 0.15, hyperbola_mismatch(GEOM, xy, true_dd), 0.005
    )
    bad = score_trajectory(
        t, blob, AREA, 2.0, 0.1, (-1, 0), 0.15, hyperbola_mismatch(GEOM, blob, wrong_dd), 0.005
    )
    assert not good.rejected and good.mismatch_m < 1e-12
    assert bad.rejected and bad.non_logical == 20 and bad.outside == 0 and bad.impossible_steps == 0
    assert select_trajectory([bad, good]) == 1
    assert np.isinf(hyperbola_mismatch(GEOM, np.full((1, 2), np.nan), true_dd[:1])[0])


def test_selection_prefers_fewest_violations_then_smallest_mismatch():
    t = np.arange(5) * NS
    xy = np.stack([np.full(5, 1.0), np.linspace(3, 4, 5)], axis=1)
    a = score_trajectory(t, xy, AREA, 2.0, 0.1, mismatch_m=np.full(5, 0.003), consistency_tolerance_m=0.005)
    b = score_trajectory(t, xy, AREA, 2.0, 0.1, mismatch_m=np.full(5, 0.001), consistency_tolerance_m=0.005)
    c = score_trajectory(t, xy + [0, 3], AREA, 2.0, 0.1, mismatch_m=np.zeros(5), consistency_tolerance_m=0.005)
    assert not a.rejected and not b.rejected and c.rejected
    assert select_trajectory([a, c, b]) == 2
    with pytest.raises(EstimationError):
        select_trajectory([])
