"""The IMU of the handheld graph (fg_rfid.handheld.factor_graph.imu): the smoothed yaw and the
heading wander."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fg_rfid.errors import SessionError
from fg_rfid.handheld.factor_graph.imu import HeadingWander, YawTrack
from fg_rfid.recording.types import YawSamples

RATE_HZ = 100.0


def _yaw(noise_rad: float, seed: int = 0) -> tuple[YawSamples, np.ndarray]:
    """4 s of a smooth sweep (one period of a sine, 0.8 rad) sampled at 100 Hz, with white noise."""
    t = np.arange(0.0, 4.0, 1.0 / RATE_HZ)
    true = 0.8 * np.sin(2 * np.pi * t / 4.0)
    noisy = true + np.random.default_rng(seed).normal(0.0, noise_rad, t.size)
    return YawSamples(t_ns=np.round(t * 1e9).astype(np.int64) + 10**18, yaw_rad=noisy), true


def test_noise_is_measured_from_second_differences() -> None:
    yaw, _ = _yaw(math.radians(0.5))
    assert YawTrack(yaw).noise_rad == pytest.approx(math.radians(0.5), rel=0.1)
    # A given noise is used as it is, but never below the floor of 0.05 deg.
    assert YawTrack(yaw, noise_rad=0.0).noise_rad == pytest.approx(math.radians(0.05))


def test_fit_smooths_the_noise_and_reports_its_sigma() -> None:
    yaw, true = _yaw(math.radians(1.0))
    track = YawTrack(yaw, bandwidth_s=0.1)
    reads_ns = yaw.t_ns[50:350:7]
    fitted, sigma = track.fit(reads_ns, int(yaw.t_ns[0]), int(yaw.t_ns[-1]))
    error = fitted - true[50:350:7]
    # The fit averages the noise down to its reported sigma (well below one sample's 1 deg).
    assert np.all(sigma < 0.5 * track.noise_rad)
    assert np.sqrt(np.mean(error**2)) < 2.0 * np.mean(sigma)
    # Per-read sigmas for reads denser than the IMU's samples are no more confident than the samples.
    dense = yaw.t_ns[100] + np.arange(0, 50) * 1_000_000  # 1 kHz reads
    white = track.white_equivalent_sigma(dense, np.full(dense.size, 1e-4))
    assert np.all(white >= track.noise_rad / math.sqrt(0.1 + 1e-9) - 1e-12)


def test_still_needs_five_samples() -> None:
    yaw, true = _yaw(0.0)
    track = YawTrack(yaw)
    mean, sigma = track.still(int(yaw.t_ns[0]), int(yaw.t_ns[10]))
    assert mean == pytest.approx(np.mean(true[:11]), abs=1e-12) and sigma > 0
    assert track.still(int(yaw.t_ns[0]), int(yaw.t_ns[3])) is None


def test_fewer_than_two_samples_are_a_session_error() -> None:
    yaw, _ = _yaw(0.0)
    with pytest.raises(SessionError, match="fewer than 2 IMU yaw samples"):
        YawTrack(yaw.select(np.arange(len(yaw)) < 1))


def test_wander_grows_with_time_to_twice_its_variance() -> None:
    wander = HeadingWander(sigma_deg=2.0, time_s=3.0, knot_s=1.0)
    s2 = math.radians(2.0) ** 2
    assert wander.variance(0.0) == 0.0
    assert wander.variance(0.3) == pytest.approx(2 * s2 * (1 - math.exp(-0.1)))
    assert wander.variance(100.0) == pytest.approx(2 * s2)


def test_heading_basis_is_zero_at_a_scans_start_and_constant_after_an_anchor() -> None:
    wander = HeadingWander(sigma_deg=2.0, time_s=3.0, knot_s=1.0)
    t = np.linspace(0.0, 4.0, 41)
    basis, sigma = wander.heading_basis(t, 4.0, 0.0)
    np.testing.assert_allclose(basis[0], 0.0, atol=1e-12)
    # Coefficients sized so the error's variance at the SCAN's end is the wander's over it.
    assert float(np.sum(basis[-1] ** 2) * sigma[0] ** 2) == pytest.approx(wander.variance(4.0), rel=1e-9)
    later, later_sigma = wander.heading_basis(t, 4.0, -2.0)
    assert later.shape == (t.size, 1) and np.all(later == 1.0)
    assert later_sigma[0] == pytest.approx(math.sqrt(wander.variance(4.0)))
