"""A segment's phase unwrapped around the hypotheses' predictions and split into runs.

A walking user's phase moves by up to ~55 rad/s, more than half a wrap between Poisson-spaced
reads, so the session's own unwrapping (``Scan.phase_rad``) can slip. Here each run is tracked
read by read (:func:`fg_rfid.handheld.unwrap.track_unwrap`) around the phase each hypothesis
predicts, and around none: what is tracked is the slow difference between the phase and a
model that roughly knows the motion. The track with the best innovation score wins, so a wrong
hypothesis cannot corrupt the data; wherever the next read's wrap cannot be told, a new run (a
new offset) starts.

The session's first SCAN comes before any hypothesis: its reads are tracked around the phase
of targets on a grid of bearings and distances (:func:`bearing_grid_predictions`) instead.
Tracked raw, a sweep's phase turns at up to ~30 rad/s, so a pi-ambiguous reader or a sparse
one (10 reads/s) slips whole wraps there; every hypothesis would start from the slipped reads,
and the slips, fitted into the geometry, would be carried to the end of the walk.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from fg_rfid.factors import ArcReads
from fg_rfid.handheld.factor_graph.reads import SegmentReads
from fg_rfid.handheld.scan_ls import device_positions
from fg_rfid.handheld.unwrap import track_unwrap
from fg_rfid.signal import wrap_phase


#: Bearing spacing of the first SCAN's grid: the phase of a target this far off the true bearing
#: drifts from the truth's by at most ``k a sin(5 deg)`` (about 2 rad over a sweep of a 0.45 m
#: arm): slow enough for the model-aided tracker to follow.
GRID_BEARING_STEP_DEG = 10.0


def bearing_grid_predictions(seg: SegmentReads, radius_m: float, ranges_m: tuple[float, ...]
                             ) -> list[NDArray[np.float64]]:
    """The phase (offsets aside) of a SCAN's reads for targets every ``GRID_BEARING_STEP_DEG``
    of bearing at each of ``ranges_m``, the device at ``radius_m`` from a still user.

    Args:
        seg: a SCAN's reads (``rot_rad`` relative to the facing the SCAN starts with).
        radius_m: the arc radius.
        ranges_m: the distances of the grid.
    """
    # The user frame of [P1] eq. (9) (facing +y): the grid covers every bearing, so the frame
    # only has to be the arc's.
    device = device_positions(seg.rot_rad, radius_m)
    predictions = []
    for bearing in np.radians(np.arange(-180.0, 180.0, GRID_BEARING_STEP_DEG)):
        for d in ranges_m:
            target = d * np.array([-math.sin(bearing), math.cos(bearing)])
            predictions.append(seg.wavenumber * np.linalg.norm(target - device, axis=1))
    return predictions


def unwrap_segment(seg: SegmentReads, predictions: list[NDArray[np.float64]], wrap_rad: float,
                   min_run_reads: int) -> tuple[ArcReads, NDArray[np.float64]] | None:
    """Unwraps the segment's phase and splits it into runs.

    Args:
        seg: the segment's reads.
        predictions: the phase every hypothesis predicts at the reads (unwrapped, offsets
            aside); the raw phase is tracked too.
        wrap_rad: the reader's phase wrap.
        min_run_reads: runs with fewer reads carry nothing but their own offset; dropped.

    Returns:
        The reads of the runs long enough to keep (sigma still to be set) and their rotation
        sigma; ``None`` if none is.
    """
    n = seg.t_s.size
    candidates: list[tuple[NDArray[np.float64], bool]] = [(np.zeros(n), False)]
    candidates += [(predicted, True) for predicted in predictions]
    best: tuple[float, NDArray[np.float64], NDArray[np.int64]] | None = None
    for predicted, aided in candidates:
        phase = np.empty(n)
        run = np.empty(n, dtype=np.int64)
        next_run, score = 0, 0.0
        for r_id in np.unique(seg.run):
            idx = np.flatnonzero(seg.run == r_id)
            x = wrap_phase(seg.reported_rad[idx] - predicted[idx], wrap_rad)
            tracked, starts, sc = track_unwrap(seg.t_s[idx], x, wrap_rad, model_aided=aided)
            phase[idx] = tracked + predicted[idx]
            run[idx] = next_run + np.cumsum(starts)
            next_run = int(run[idx].max()) + 1
            score += sc
        if best is None or score < best[0]:
            best = (score, phase, run)
    assert best is not None
    _, phase, run = best
    counts = np.bincount(run)
    keep = counts[run] >= min_run_reads
    # Sparse reads of a far tag can leave the tracker unsure of every wrap (a pi-ambiguous
    # reader halves its margin); the session's unwrapping, which never splits a run, then keeps
    # more of them.
    session_keep = np.bincount(seg.run)[seg.run] >= min_run_reads
    if session_keep.sum() > 2 * keep.sum():
        phase, run, keep = seg.session_phase_rad, seg.run, session_keep
    if not keep.any():
        return None
    _, local = np.unique(run[keep], return_inverse=True)
    reads = ArcReads(phase_rad=phase[keep], wavenumber=seg.wavenumber[keep], rot_rad=seg.rot_rad[keep],
                     run=local.ravel().astype(np.int64), sigma_rad=np.ones(int(keep.sum())),
                     fraction=None if seg.fraction is None else seg.fraction[keep], basis=seg.basis[keep],
                     heading_basis=seg.heading_basis[keep])
    return reads, seg.rot_sigma_rad[keep]
