"""The robot comparison's phase-at-truth diagnostic on a simulated pass, and its height coverage."""

from __future__ import annotations

import numpy as np
import pytest

from comparisons.known_trajectory_robot import (
    CANDIDATES,
    TagResult,
    calibrate_height_systematic,
    inside_fraction_z,
    phase_at_truth,
)
from fg_rfid.recording import Setup
from fg_rfid.signal import wrap_to_pi
from tests.known_trajectory.simulated import LANE_AREA, straight_pass


def test_the_phase_at_the_true_position_is_coherent_and_gives_the_offset() -> None:
    tag = np.array([2.0, -1.0, 1.0])
    reads, poses = straight_pass(7, tag[:2], boresight_rad=-np.pi / 2, noise_rad=0.05)
    setup = Setup(mode="known_trajectory", phase_wrap_rad=np.pi, area=LANE_AREA)
    options = CANDIDATES["beam 50 deg"]
    at_truth = phase_at_truth(reads, poses, setup, tag.tolist(), options)
    assert set(at_truth) == {1}
    # Doubled phase: the simulated offset 1.3 rad becomes 2.6 rad, the noise 0.1 rad.
    assert abs(at_truth[1]) > 0.95
    assert abs(wrap_to_pi(np.angle(at_truth[1]) - 2.6)) < 0.05
    # 5 cm off along the pass, the reads no longer agree.
    assert abs(phase_at_truth(reads, poses, setup, (tag + [0.05, 0.0, 0.0]).tolist(), options)[1]) < 0.8


def _result(height_error_m: float, sigma_z_m: float, phase_error_m: float | None = None) -> TagResult:
    covariance = np.diag([0.01**2, 0.01**2, sigma_z_m**2]).tolist()
    truth = [2.0, -1.0, 1.0]
    phase = None if phase_error_m is None else [2.0, -1.0, 1.0 + phase_error_m]
    return TagResult(
        "12", "E", truth, [2.0, -1.0, 1.0 + height_error_m], covariance, 0.1, truth, truth, None, False, False,
        None, phase, None if phase is None else covariance,
    )


def test_the_height_systematic_sigma_covers_68_percent_of_the_phase_heights() -> None:
    rng = np.random.default_rng(0)
    errors = rng.normal(0.0, 0.25, 400)
    # The fused heights are good, the phase's are not: only the phase's are calibrated.
    results = [_result(0.01 * e, 0.02, phase_error_m=e) for e in errors]
    sigma = calibrate_height_systematic(results)
    assert sigma == pytest.approx(np.sqrt(np.quantile(errors**2, 0.683) - 0.02**2), abs=0.005)
    assert inside_fraction_z(results, sigma, phase_only=True) == pytest.approx(0.683, abs=0.01)
    assert inside_fraction_z(results) == 1.0
