"""The range hypothesis bank of the handheld graph (fg_rfid.handheld.factor_graph.hypotheses)."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import A, X

from fg_rfid.errors import EstimationError
from fg_rfid.factors import ArcReads, LogRangePrior
from fg_rfid.handheld.factor_graph import HandheldGraphOptions
from fg_rfid.handheld.factor_graph.hypotheses import Hypothesis, HypothesisBank
from fg_rfid.handheld.factor_graph.variables import TARGET, UserPose
from fg_rfid.handheld.session import build_session
from tests.handheld.synthetic import EPC, synthetic_handheld


def _hypothesis(xy: tuple[float, float], log_weight: float, sigma_m: float = 0.05) -> Hypothesis:
    values = gtsam.Values()
    values.insert(TARGET, np.array(xy))
    h = Hypothesis(values, LogRangePrior(TARGET, np.zeros(2), 1.0, 0.4, 2), range_m=1.0, log_weight=log_weight)
    h.covariance = np.diag([sigma_m**2] * 2 + [1e-4] * 3)
    return h


def test_the_first_scan_spans_the_range_grid_at_the_fitted_bearing() -> None:
    syn = synthetic_handheld(target_xy=(-1.0, 3.0))
    scan = build_session(syn.reads, syn.yaw, syn.commands, epc=EPC).scans[0]
    reads = ArcReads(phase_rad=scan.phase_rad, wavenumber=4 * np.pi / scan.wavelength_m, rot_rad=scan.rot_rad,
                     run=scan.run, sigma_rad=np.ones(len(scan)))
    options = HandheldGraphOptions()
    bank = HypothesisBank(options, target_dim=2)
    pose = UserPose(X(0), int(scan.t_start_ns), 0.0, 0.01)
    bank.place_gauge(pose, A(0))
    assert not bank.started
    bank.start(pose, reads)
    assert bank.started
    assert len(bank) == len(options.range_hypotheses_m)
    true_bearing = math.degrees(math.atan2(1.0, 3.0))  # to the left: positive
    for h, d in zip(bank, options.range_hypotheses_m):
        x, y = bank.target(h)
        assert math.hypot(x, y) == pytest.approx(d)
        assert math.degrees(math.atan2(-x, y)) == pytest.approx(true_bearing, abs=2.0)
        # Each hypothesis's graph holds its range prior; its prior cost enters its weight.
        assert h.graph.size() == 1 and h.prior_cost == pytest.approx(2 * math.log(d))


def test_pruning_merging_and_normalised_weights() -> None:
    bank = HypothesisBank(HandheldGraphOptions(prune_log_weight=7.0, merge_mahalanobis=0.5), target_dim=2)
    best, same, far, unlikely = (_hypothesis((0.0, 3.0), 0.0), _hypothesis((0.0, 3.01), -1.0),
                                 _hypothesis((-2.0, 5.0), -2.0), _hypothesis((2.0, 6.0), -10.0))
    bank.members = [unlikely, far, same, best]
    bank.prune_and_merge()
    assert bank.members == [best, far] and bank.reference is best
    assert best.weight == pytest.approx(1.0 / (1.0 + math.exp(-2.0)))
    assert best.weight + far.weight == pytest.approx(1.0)


def test_a_bank_where_every_solve_failed_is_an_error() -> None:
    bank = HypothesisBank(HandheldGraphOptions(), target_dim=2)
    bank.members = [_hypothesis((0.0, 3.0), -math.inf)]
    with pytest.raises(EstimationError, match="did not converge"):
        bank.prune_and_merge()


def test_laplace_weight_and_settling() -> None:
    bank = HypothesisBank(HandheldGraphOptions(linear_fraction=0.1), target_dim=2)
    h = _hypothesis((0.0, 3.0), 0.0, sigma_m=0.2)
    h.error, h.summary_error, h.prior_cost = 4.0, 1.0, 0.5
    bank.weigh(h)
    assert h.log_weight == pytest.approx(-5.5 + 0.5 * math.log(0.2**4))
    assert bank.settled(h)  # 0.2 m at 3 m: within a tenth of the distance
    assert not bank.settled(_hypothesis((0.0, 3.0), 0.0, sigma_m=0.4))
