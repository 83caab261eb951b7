"""The beam-weighted coherence search: the compiled sum against its definition, coarse to fine."""

from __future__ import annotations

import numpy as np
import pytest

from fg_rfid.known_trajectory.coherence import beam_coherence, beam_gain, beam_search, read_amplitude
from fg_rfid.known_trajectory.looks import scaled_phase, usable_reads
from fg_rfid.signal import wavelength_m
from tests.known_trajectory.simulated import FREQUENCY_HZ, straight_pass

TAG = np.array([2.0, -0.9])


def _pass(seed: int = 3):
    reads, poses = straight_pass(seed, TAG, boresight_rad=-np.pi / 2, noise_rad=0.15)
    r, track = usable_reads(reads, poses)
    phase, k = scaled_phase(r, np.pi)
    phasor = read_amplitude(r.rssi_dbm, r.antenna) * np.exp(1j * phase)
    return phasor, k, np.zeros(len(r), dtype=np.int64), track


def test_beam_coherence_is_its_definition() -> None:
    phasor, k, channel, track = _pass()
    # Two channels, so the per-channel moduli are exercised.
    channel[::2] = 1
    points = np.random.default_rng(0).uniform([0.0, -2.0, 0.5], [4.0, 1.0, 1.5], (200, 3))
    half_width = np.radians(60.0)
    dx = points[:, 0:1] - track.xyz[None, :, 0]
    dy = points[:, 1:2] - track.xyz[None, :, 1]
    d = np.sqrt(dx**2 + dy**2 + (points[:, 2:3] - track.xyz[None, :, 2]) ** 2)
    cos_off = (dx * np.cos(track.boresight_rad) + dy * np.sin(track.boresight_rad)) / np.hypot(dx, dy)
    terms = beam_gain(cos_off, half_width) * phasor[None, :] * np.exp(-1j * k[None, :] * d)
    expected = np.abs(terms[:, channel == 0].sum(axis=1)) + np.abs(terms[:, channel == 1].sum(axis=1))
    # Single-precision cosines and sines: a few parts in 10^7 (a wrong phase or gain is off by far more).
    np.testing.assert_allclose(beam_coherence(points, phasor, k, channel, 2, track, half_width), expected, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("seed", [3, 4])
def test_coarse_to_fine_finds_the_fine_grid_peak(seed: int) -> None:
    phasor, k, channel, track = _pass(seed)
    step = wavelength_m(FREQUENCY_HZ) / 16.0
    common = dict(
        half_width_rad=np.radians(70.0), range_m=(0.3, 2.0), along_m=0.6, step_m=step,
        heights_m=np.array([1.0]), n_peaks=3, window_m=wavelength_m(FREQUENCY_HZ) / 4.0,
    )
    fine = beam_search(phasor, k, channel, 1, track, range_coarsening=1, **common)
    coarse = beam_search(phasor, k, channel, 1, track, range_coarsening=3, **common)
    np.testing.assert_allclose(coarse[0], fine[0], atol=1e-9)
    assert np.linalg.norm(coarse[0][:2] - TAG) < 0.05
    # Each returned peak is a distinct lobe.
    assert all(np.max(np.abs(a[:2] - b[:2])) > step for i, a in enumerate(coarse) for b in coarse[:i])
