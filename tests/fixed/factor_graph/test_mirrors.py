"""Mirror images of the pairs' hyperbolas: a tag standing still is not reported on one."""

import numpy as np
import pytest

from fg_rfid.fixed.factor_graph import FactorGraphTracker
from fg_rfid.fixed.factor_graph.mirrors import MIRROR_MARGIN, SignalStrength, mirror_candidates
from fg_rfid.fixed.factor_graph.track_factors import position_key
from fg_rfid.geometry import geometry_from_setup
from fg_rfid.recording import Setup
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import wavelength_m, wrap_phase

F0 = 866.9e6
#: A museum reader's two pairs on two walls of a 4.5 x 4 m room (the layout of
#: ``fg-rfid simulate museum``): their hyperbolas cross twice in the room for many places.
SETUP = Setup(
    mode="fixed", target_epc="e1",
    antennas=[{"port": 1, "x": 2.36, "y": -0.035, "z": 1.06}, {"port": 2, "x": 2.48, "y": -0.042, "z": 1.06},
              {"port": 3, "x": -0.078, "y": 3.48, "z": 1.56}, {"port": 4, "x": -0.075, "y": 3.63, "z": 1.56}],
    antenna_pairs=[[1, 2], [3, 4]], area={"x_min": 0.0, "x_max": 4.5, "y_min": 0.0, "y_max": 4.0},
    tag_height_m=1.0,
)
GEOMETRY = geometry_from_setup(SETUP.to_metadata())
#: Where the visitor stands, and the mirror image of the hyperbolas through it.
STAND = np.array([1.5, 1.5])


def _standing_reads(duration_s: float, seed: int) -> TagReads:
    """A visitor standing at ``STAND`` (swaying 2 cm) among a dozen others: a reader dwelling
    50 ms per antenna reads the tag in about every other dwell (3 reads per antenna per
    second); RSSI ``-40 log10 d`` (the radar equation) with 2 dB of shadowing."""
    rng = np.random.default_rng(seed)
    dwell = np.arange(0.0, duration_s, 0.05)
    dwell = dwell[rng.uniform(size=dwell.size) < 0.6]
    t = dwell + rng.uniform(0.0, 0.05, dwell.size)
    port = 1 + (np.round(dwell / 0.05).astype(int) % 4)
    xy = STAND[None, :] + 0.02 * np.stack([np.sin(0.9 * t), np.cos(0.6 * t)], axis=1)
    antenna = np.array([GEOMETRY.antenna_position(int(p)) for p in port])
    d = np.linalg.norm(np.column_stack([xy, np.full(t.size, 1.0)]) - antenna, axis=1)
    phase = wrap_phase(4 * np.pi * d / wavelength_m(F0) + rng.normal(0.0, 0.1, t.size))
    n = t.size
    return TagReads(t_ns=np.round(t * 1e9).astype(np.int64) + 1_000_000_000, epc=np.full(n, "e1"),
                    antenna=port.astype(np.int64), phase_rad=phase, frequency_hz=np.full(n, F0),
                    rssi_dbm=-40.0 * np.log10(d) - 30.0 + rng.normal(0.0, 2.0, n), doppler_hz=np.full(n, np.nan))


def test_the_signal_strength_tells_a_mirror_image_from_the_tag():
    mirrors = mirror_candidates(GEOMETRY, STAND)
    # the other crossing of the two hyperbolas, by the first pair's wall
    assert any(np.hypot(*(m - np.array([2.1, 0.4]))) < 0.1 for m in mirrors)
    signal = SignalStrength(GEOMETRY)
    reads = _standing_reads(3.0, seed=1)
    signal.add(reads)
    span = (int(reads.t_ns[0]), int(reads.t_ns[-1]))
    mirror = min(mirrors, key=lambda m: np.hypot(*(m - np.array([2.1, 0.4]))))
    at = [signal.misfit(np.array(span), np.array([p, p]), 1.0) for p in (STAND, mirror)]
    # 0.55 m from the first pair and 3.9 m from the second, where the visitor stands 1.8 m
    # and 2.65 m away: the stations' RSSI difference is off by 27 dB there
    assert at[0] < 2.0 and at[1] > at[0] + MIRROR_MARGIN


@pytest.mark.parametrize("seed", [1, 2])
def test_a_track_put_on_the_mirror_comes_back_within_three_seconds(seed):
    reads = _standing_reads(12.0, seed)
    tracker = FactorGraphTracker(SETUP, "e1")
    head = reads.t_ns < reads.t_ns[0] + 5e9
    tracker.push(reads.select(head))
    assert tracker.tracking
    # the track as a mirror would hold it: moved onto the other crossing of the hyperbolas
    mirror = min(mirror_candidates(GEOMETRY, STAND), key=lambda m: np.hypot(*(m - np.array([2.1, 0.4]))))
    window = tracker.turns.recent
    ks = [iv.k for iv in window] + [window[-1].k + 1]
    now = np.array([tracker.smoother.position(position_key(tracker._track, k)) for k in ks])
    start = (mirror, np.eye(2) * 0.01, np.zeros(2), np.eye(2) * 0.01)
    tracker._reseed(window, now - now[-1] + mirror, np.zeros_like(now), start)
    on_mirror_ns = tracker.clock.t(tracker._k)
    assert np.hypot(*(tracker.estimate().x - mirror[0], tracker.estimate().y - mirror[1])) < 0.3
    points = tracker.push(reads.select(~head))
    tracker.flush()
    assert tracker.mirrors >= 1
    # within 3 s the estimates are back at the visitor (1.25 m from the mirror), and stay there
    late = [p for p in points if p.t_ns >= on_mirror_ns + 3e9]
    assert late
    errors = np.array([np.hypot(p.x - STAND[0], p.y - STAND[1]) for p in late])
    assert errors.max() < 0.4 and errors.mean() < 0.25


def test_the_signal_strength_scores_many_moves_as_one():
    signal = SignalStrength(GEOMETRY)
    reads = _standing_reads(3.0, seed=3)
    signal.add(reads)
    span = np.array([int(reads.t_ns[0]), int(reads.t_ns[-1])])
    track = np.array([STAND, STAND])
    shifts = np.array([[0.0, 0.0], [1.0, -0.5], [-1.2, 2.0]])
    many = signal.misfits(span, track, 1.0, shifts)
    one = [signal.misfit(span, track, 1.0, s) for s in shifts]
    assert np.allclose(many, one)
    # the RSSI alone puts the visitor near where it stands
    best = signal.likely_places(span, track + np.array([2.0, 1.5]), 1.0, GEOMETRY.area)[0]
    assert np.hypot(*(best - STAND)) < 0.5
