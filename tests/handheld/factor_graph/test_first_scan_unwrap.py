"""The session's first SCAN unwrapped around a grid of targets
(fg_rfid.handheld.factor_graph.unwrap.bearing_grid_predictions)."""

from __future__ import annotations

import math

import numpy as np

from fg_rfid.handheld.factor_graph.reads import SegmentReads
from fg_rfid.handheld.factor_graph.unwrap import bearing_grid_predictions, unwrap_segment
from fg_rfid.signal import wrap_phase

WAVENUMBER = 4 * np.pi / 0.346
RADIUS = 0.45


def _sparse_sweep(seed: int, wrap: float) -> tuple[SegmentReads, np.ndarray]:
    """A SCAN of a pi-ambiguous reader at 25 reads/s: +-55 deg in 3 s, a target 3 m away
    25 deg to the left. Returns the segment and the true unwrapped phase of its reads."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 3.0, 75))
    rot = np.radians(55.0) * np.sin(2 * np.pi * t / 3.0)
    device = RADIUS * np.stack([np.cos(rot), np.sin(rot)], axis=1)
    bearing = math.radians(25.0)
    target = 3.0 * np.array([math.cos(bearing), math.sin(bearing)])
    true = WAVENUMBER * np.linalg.norm(target - device, axis=1) + 0.7 + rng.normal(0.0, 0.1, t.size)
    n = t.size
    seg = SegmentReads(
        t_s=t, reported_rad=wrap_phase(true, wrap), session_phase_rad=np.unwrap(wrap_phase(true, wrap), period=wrap),
        run=np.zeros(n, dtype=np.int64),
        wavenumber=np.full(n, WAVENUMBER), rot_rad=rot, rot_sigma_rad=np.full(n, 0.01), fraction=None,
        basis=np.ones((n, 1)), heading_basis=np.ones((n, 1)), heading_sigma=np.full(1, 0.01),
    )
    return seg, true


def _reads_off_by_a_wrap(seg: SegmentReads, true: np.ndarray, predictions: list[np.ndarray], wrap: float) -> int:
    """Reads of the kept runs whose unwrapped phase is a wrap (or more) off the truth's."""
    out = unwrap_segment(seg, predictions, wrap, min_run_reads=3)
    assert out is not None
    reads, _ = out
    kept = np.isin(seg.rot_rad, reads.rot_rad)
    diff = reads.phase_rad - true[kept]
    off = 0
    for r in np.unique(reads.run):
        d = diff[reads.run == r]
        off += int(np.sum(np.round((d - np.median(d)) / wrap) != 0))
    return off


def test_a_grid_of_targets_unwraps_a_sparse_pi_sweep_with_fewer_slips() -> None:
    wrap = math.pi
    raw, grid = [], []
    for seed in range(8):
        seg, true = _sparse_sweep(seed, wrap)
        raw.append(_reads_off_by_a_wrap(seg, true, [], wrap))
        grid.append(_reads_off_by_a_wrap(seg, true, bearing_grid_predictions(seg, RADIUS, (0.8, 1.8, 4.0, 9.0)), wrap))
    # Tracked raw, the sweep's phase (up to ~25 rad/s here) cannot be followed across reads
    # 40 ms apart and the session's unwrapping, which slips wraps, stands in every time;
    # around the grid's nearest target the phase turns slowly, and half the sweeps come out
    # without a slip.
    assert all(n > 0 for n in raw)
    assert sum(n == 0 for n in grid) >= 4
    assert sum(grid) < 0.6 * sum(raw)


def test_grid_spans_every_bearing_at_every_range() -> None:
    seg, _ = _sparse_sweep(0, math.pi)
    predictions = bearing_grid_predictions(seg, RADIUS, (1.0, 4.0))
    assert len(predictions) == 2 * 36
    # Straight ahead at 4 m: the device at the facing is 4 - RADIUS from the target.
    ahead = predictions[18 * 2 + 1]
    at_rest = np.argmin(np.abs(seg.rot_rad))
    assert abs(ahead[at_rest] / WAVENUMBER - (4.0 - RADIUS)) < 0.02
