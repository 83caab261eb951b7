"""IntervalReads: intervals of a tag's reads and the radial velocities of their reader dwells."""

import numpy as np
import pytest

from fg_rfid.fixed.factor_graph.intervals import IntervalReads, StateClock
from fg_rfid.fixed.factor_graph.options import TrackerOptions
from fg_rfid.recording import READS
from fg_rfid.recording.types import TagReads


def _reference_dwells(interval, wrap, phase_sigma):
    """Dwell velocities one dwell at a time: each antenna's reads, cut at carrier changes and
    gaps of 15 ms, unwrapped, and the slope of phase over time."""
    alpha, rate, sigma = [], [], []
    for port in np.unique(interval.port):
        index = np.flatnonzero(interval.port == port)
        cuts = np.flatnonzero((np.diff(interval.t_ns[index]) > 15e6) | (np.diff(interval.freq_key[index]) != 0)) + 1
        for dwell in np.split(index, cuts):
            t = (interval.t_ns[dwell] - interval.t_ns[dwell[0]]) * 1e-9
            if dwell.size < 2 or t[-1] < 0.008:
                continue
            phase = np.unwrap(interval.phase_rad[dwell], period=wrap)
            spread = np.sum((t - t.mean()) ** 2)
            kappa = interval.kappa[dwell[0]]
            alpha.append(interval.alpha[dwell].mean())
            rate.append(np.sum((t - t.mean()) * (phase - phase.mean())) / spread / kappa)
            sigma.append(1.5 * phase_sigma / (kappa * np.sqrt(spread)))
    return np.array(alpha), np.array(rate), np.array(sigma)


@pytest.mark.parametrize("wrap", [2 * np.pi, np.pi])
def test_dwell_velocities_match_one_dwell_at_a_time(straight, wrap):
    _, sim = straight
    reads = TagReads.from_messages(sim.messages[READS])
    reads = reads.select(reads.epc == sim.truth.target_epc)
    options = TrackerOptions()
    clock = StateClock(options.state_rate_hz, origin_ns=int(reads.t_ns[0]))
    geometry = sim.truth.geometry
    cutter = IntervalReads(clock, {p: geometry.antenna_position(p) for p in geometry.antennas}, wrap,
                           options.phase_sigma_rad)
    step = clock.steps(reads.t_ns)
    dwells = 0
    for k in range(0, int(step[-1]), 3):
        part = reads.select(step == k)
        part.phase_rad = np.mod(part.phase_rad, wrap)
        interval = cutter.interval(k, part)
        assert np.all((interval.alpha >= 0) & (interval.alpha < 1))
        alpha, rate, sigma = _reference_dwells(interval, wrap, options.phase_sigma_rad)
        assert np.allclose(interval.dwell_alpha, alpha) and np.allclose(interval.dwell_rate, rate, atol=1e-9)
        assert np.allclose(interval.dwell_sigma, sigma)
        dwells += alpha.size
    assert dwells > 50


def test_clock_starts_once_and_counts_intervals():
    clock = StateClock(10.0)
    assert not clock.started
    clock.start(1_000)
    clock.start(5_000_000_000)  # already running: state 0 stays at the first read
    assert clock.started and clock.t(3) == 1_000 + 300_000_000
    assert clock.steps(np.array([1_000, 100_000_999, 100_001_000])).tolist() == [0, 0, 1]
    assert clock.stamp(clock.t(25)) == pytest.approx(2.5)
