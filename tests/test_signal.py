"""The signal model against closed-form cases, unwrapping, channel plans and reader units."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fg_rfid import signal


def test_wavelength_at_866_9_mhz():
    assert signal.wavelength_m(866.9e6) == pytest.approx(299_792_458.0 / 866.9e6)
    assert signal.wavelength_m(866.9e6) == pytest.approx(0.34582, abs=1e-5)


def test_phase_model_closed_form():
    lam = signal.wavelength_m(900e6)
    # A quarter wavelength away: the round trip is half a wavelength, i.e. pi.
    assert signal.phase_model(lam / 4, 900e6) == pytest.approx(np.pi)
    # Phase grows with distance (docs/contract.md): one wavelength further adds 4 pi.
    d = np.array([1.0, 1.0 + lam])
    p = signal.phase_model(d, 900e6, offset_rad=0.3)
    assert p[1] - p[0] == pytest.approx(4 * np.pi)
    assert p[0] == pytest.approx(4 * np.pi / lam + 0.3)
    wrapped = signal.phase_model(d, 900e6, offset_rad=0.3, wrap_rad=np.pi)
    assert np.all((wrapped >= 0) & (wrapped < np.pi))
    assert wrapped[0] == pytest.approx(np.mod(4 * np.pi / lam + 0.3, np.pi))


def test_wrap_phase_range():
    x = np.array([-1e-18, 0.0, np.pi, 2 * np.pi, 7.0, -7.0])
    w = signal.wrap_phase(x, 2 * np.pi)
    assert np.all((w >= 0) & (w < 2 * np.pi))
    assert signal.wrap_to_pi(np.array([np.pi + 0.1]))[0] == pytest.approx(-np.pi + 0.1)


@pytest.mark.parametrize("wrap", [np.pi, 2 * np.pi])
def test_unwrap_recovers_a_smooth_phase(wrap):
    t = np.linspace(0, 1, 500)
    true = 40.0 + 25.0 * np.sin(2 * np.pi * t)  # moves by many wraps
    measured = signal.wrap_phase(true, wrap)
    unwrapped = signal.unwrap_phase(measured, wrap)
    # Known up to a constant multiple of the wrap.
    diff = unwrapped - true
    assert np.ptp(diff) < 1e-9
    assert np.mod(diff[0], wrap) == pytest.approx(0.0, abs=1e-9) or np.mod(diff[0], wrap) == pytest.approx(wrap)


def test_fold_random_pi_makes_pi_jumps_consistent():
    rng = np.random.default_rng(3)
    true = np.linspace(0, 30, 400)
    reported = signal.wrap_phase(true + np.pi * rng.integers(0, 2, true.size), 2 * np.pi)
    unwrapped = signal.unwrap_phase(signal.fold_random_pi(reported), np.pi)
    assert np.ptp(unwrapped - true) < 1e-9


def test_unwrap_per_channel_with_hopping_never_mixes_channels():
    rng = np.random.default_rng(0)
    n = 3000
    t = np.sort(rng.integers(0, 10_000_000_000, n))
    freqs = np.array([865.7e6, 866.3e6, 866.9e6, 867.5e6])
    f = freqs[(t // 400_000_000) % 4]  # 0.4 s dwell per channel
    ant = rng.integers(1, 3, n)
    d = 2.0 + 0.3 * (t * 1e-9)  # slow radial motion: 0.3 m/s
    offsets = {(a, fr): rng.uniform(0, 2 * np.pi) for a in (1, 2) for fr in freqs}
    off = np.array([offsets[(a, fr)] for a, fr in zip(ant, f)])
    true = signal.phase_model(d, f, off)
    for wrap in (np.pi, 2 * np.pi):
        unwrapped, run = signal.unwrap_per_channel(t, signal.wrap_phase(true, wrap), ant, f, wrap, max_gap_s=0.05)
        for s in np.unique(run):
            m = run == s
            # One run is one channel, and inside it the unwrapped phase equals the truth + const.
            assert np.unique(ant[m]).size == 1 and np.unique(f[m]).size == 1
            assert np.ptp(unwrapped[m] - true[m]) < 1e-6
        # Runs numbered by first appearance in time.
        first = [t[run == s].min() for s in range(run.max() + 1)]
        assert first == sorted(first)


def test_unwrap_per_channel_splits_at_gaps():
    t = np.array([0, 1, 2, 10_000_000_000, 10_000_000_001], dtype=np.int64)
    phase = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    ones = np.ones(5, dtype=int)
    _, run = signal.unwrap_per_channel(t, phase, ones, ones * 866e6, max_gap_s=1.0)
    assert list(run) == [0, 0, 0, 1, 1]
    _, run = signal.unwrap_per_channel(t, phase, ones, ones * 866e6)
    assert list(run) == [0] * 5


def test_channel_plans():
    assert signal.ETSI.frequencies_hz == (865.7e6, 866.3e6, 866.9e6, 867.5e6)
    fcc = np.array(signal.FCC.frequencies_hz)
    assert fcc.size == 50 and fcc[0] == 902.75e6 and fcc[-1] == 927.25e6
    assert np.allclose(np.diff(fcc), 0.5e6)
    seq = signal.FCC.hop_sequence(np.random.default_rng(1), 120)
    # Each round of 50 hops visits every channel once, in a shuffled order.
    assert sorted(seq[:50]) == sorted(fcc) and sorted(seq[50:100]) == sorted(fcc)
    assert not np.array_equal(seq[:50], fcc)
    assert signal.channel_plan("fixed", 915e6).frequencies_hz == (915e6,)
    with pytest.raises(ValueError):
        signal.channel_plan("mars")


def test_impinj_units():
    assert signal.impinj_phase_to_rad(0) == 0.0
    assert signal.impinj_phase_to_rad(2048) == pytest.approx(np.pi)
    assert signal.impinj_phase_to_rad(4095) == pytest.approx(2 * np.pi * 4095 / 4096)
    with pytest.raises(ValueError):
        signal.impinj_phase_to_rad(4096)
    with pytest.raises(ValueError):
        signal.impinj_phase_to_rad(float("nan"))
    assert signal.impinj_rssi_to_dbm(-5525) == pytest.approx(-55.25)
    assert signal.impinj_doppler_to_hz(-40) == pytest.approx(-2.5)
    assert signal.microseconds_to_ns(1_500_000) == 1_500_000_000


@settings(max_examples=60, deadline=None)
@given(st.floats(min_value=0.1, max_value=30.0), st.floats(min_value=0.0, max_value=6.28), st.sampled_from([np.pi, 2 * np.pi]))
def test_wrapped_model_is_consistent_modulo_wrap(d, offset, wrap):
    raw = signal.phase_model(d, 915e6, offset)
    wrapped = signal.phase_model(d, 915e6, offset, wrap_rad=wrap)
    k = (raw - wrapped) / wrap
    assert abs(k - round(k)) < 1e-6


def test_wrap_centred_range():
    x = np.array([-10.0, -np.pi, 0.0, np.pi, 10.0])
    for wrap in (np.pi, 2 * np.pi):
        w = signal.wrap_centred(x, wrap)
        assert np.all((w >= -wrap / 2) & (w < wrap / 2))
        assert np.allclose(np.mod(w - x, wrap) * (np.mod(w - x, wrap) < wrap - 1e-9), 0.0)
