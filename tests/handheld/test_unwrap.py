"""Read-by-read unwrapping of a handheld run (fg_rfid.handheld.unwrap): the session's
rate-predicted unwrapping and the factor graph's Kalman tracker."""

from __future__ import annotations

import numpy as np
import pytest

from fg_rfid.handheld.unwrap import track_unwrap, unwrap_rate_predicted
from fg_rfid.signal import TWO_PI, wrap_phase
from tests.handheld.synthetic import F0, LAM


@pytest.mark.parametrize("wrap, reads_per_s", [(TWO_PI, 40), (np.pi, 80)])
def test_rate_predicted_unwrap_survives_fast_walking(wrap, reads_per_s):
    # A 1.2 m step at the tag in 1 s, from rest to rest (peak 1.9 m/s), Poisson reads: steps of
    # the phase often exceed half a wrap, where plain unwrapping slips; the rate predictor does not.
    rng = np.random.default_rng(4)
    t = np.sort(rng.uniform(0.0, 1.0, reads_per_s))
    t_ns = np.round(t * 1e9).astype(np.int64)
    true = 4 * np.pi / LAM * (5.0 - 1.2 * (0.5 - 0.5 * np.cos(np.pi * t))) + rng.normal(0, 0.05, t.size)
    reported = wrap_phase(true, wrap)
    run = np.zeros(t.size, dtype=np.int64)
    got = unwrap_rate_predicted(t_ns, reported, run, np.full(t.size, F0), wrap)
    assert np.ptp(got - true) < 1e-6
    assert np.ptp(np.unwrap(reported, period=wrap) - true) > wrap / 2  # plain unwrapping slips here


def test_track_unwrap_follows_fast_phase_and_splits_gaps() -> None:
    t = np.cumsum(np.full(200, 0.02))
    true = 40.0 * t + 30.0 * t**2  # rad: 40 rad/s accelerating, > pi between some reads
    wrapped = np.mod(true, 2 * np.pi)
    out, starts, _ = track_unwrap(t, wrapped, 2 * np.pi)
    np.testing.assert_allclose(np.diff(out), np.diff(true), atol=1e-9)
    assert not starts.any()
    gap = np.concatenate([t[:100], t[100:] + 2.0])
    _, starts, _ = track_unwrap(gap, np.mod(40.0 * gap, 2 * np.pi), 2 * np.pi)
    assert starts[100] and starts.sum() == 1
