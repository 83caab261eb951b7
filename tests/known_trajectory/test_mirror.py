"""The two sides of a straight pass: the boresight decides, and an undecided side is reported."""

from __future__ import annotations

import numpy as np
import pytest

from fg_rfid.known_trajectory import KnownTrajectoryOptions, fit_known_trajectory
from fg_rfid.known_trajectory.mirror import mirror_across, mixture_covariance, side_log_odds, straight_line
from fg_rfid.known_trajectory.track import AntennaTrack
from tests.known_trajectory.simulated import LANE_AREA, straight_pass


@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_the_boresight_picks_the_side_of_a_straight_pass(side: float) -> None:
    """The same tag distance on either side of the lane: the estimate follows the side the
    antenna faces, the other side is kept as a hypothesis of small probability."""
    tag = np.array([2.0, side * 1.0])
    reads, poses = straight_pass(1, tag, boresight_rad=side * np.pi / 2)
    fit = fit_known_trajectory(reads, poses, LANE_AREA, phase_wrap_rad=np.pi)
    assert np.linalg.norm(fit.position[:2] - tag) < 0.03
    assert fit.other_side is not None
    assert fit.other_side.position[1] == pytest.approx(-side * 1.0, abs=0.05)
    assert fit.other_side.probability < 0.01 and not fit.ambiguous


def test_a_pass_without_beam_evidence_is_ambiguous_with_a_sigma_covering_both_sides() -> None:
    """An antenna whose back lobe is as strong as its front (``back_gain_db = 0``) on a straight
    pass: both sides explain the reads, the estimate says so and its sigma spans them."""
    tag = np.array([2.0, -1.0])
    reads, poses = straight_pass(2, tag, boresight_rad=-np.pi / 2, back_gain_db=0.0)
    options = KnownTrajectoryOptions(back_gain_db=0.0)
    fit = fit_known_trajectory(reads, poses, LANE_AREA, phase_wrap_rad=np.pi, options=options)
    assert fit.ambiguous and fit.other_side is not None
    assert 0.2 < fit.other_side.probability <= 0.5
    assert np.sqrt(fit.covariance[1, 1]) > 0.5  # the two places are 2 m apart


def test_geometry_of_the_mirror() -> None:
    xy = np.column_stack([np.linspace(0, 3, 20), 0.5 + 0.5 * np.linspace(0, 3, 20)])
    centre, direction, rms = straight_line(xy)
    assert rms < 1e-9
    reflected = mirror_across(np.array([0.0, 1.5, 0.7]), centre, direction)
    np.testing.assert_allclose(mirror_across(reflected, centre, direction), [0.0, 1.5, 0.7], atol=1e-12)
    assert reflected[2] == 0.7
    # The point (0, 1.5) is 1 m above the line y = 0.5 + 0.5 x at x = 0: its image lies across it.
    assert reflected[1] < 0.5 + 0.5 * reflected[0]


def test_the_beam_prefers_the_faced_side() -> None:
    tag = np.array([2.0, -1.0])
    reads, poses = straight_pass(3, tag, boresight_rad=-np.pi / 2)
    xyz = poses.position_at(reads.t_ns)
    track = AntennaTrack(xyz, np.full(len(reads), -np.pi / 2), xyz[:, 0])
    odds = side_log_odds(np.array([2.0, -1.0]), np.array([2.0, 1.0]), track, np.radians(70), -15.0)
    assert odds > 10.0


def test_mixture_covariance_covers_both_places() -> None:
    a, b = np.zeros(2), np.array([0.0, 2.0])
    small = np.eye(2) * 1e-4
    cov = mixture_covariance(a, small, b, small, 0.5)
    assert np.sqrt(cov[1, 1]) == pytest.approx(np.sqrt(0.5 * 4.0 + 1e-4), rel=1e-6)
    np.testing.assert_allclose(mixture_covariance(a, small, b, small, 0.0), small)
