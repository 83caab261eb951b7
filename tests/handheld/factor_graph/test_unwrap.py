"""A segment's phase unwrapped around the hypotheses' predictions
(fg_rfid.handheld.factor_graph.unwrap.unwrap_segment)."""

from __future__ import annotations

import numpy as np

from fg_rfid.handheld.factor_graph.reads import SegmentReads
from fg_rfid.handheld.factor_graph.unwrap import unwrap_segment
from fg_rfid.signal import TWO_PI, wrap_phase

WAVENUMBER = 4 * np.pi / 0.346


def _segment(true: np.ndarray, t_s: np.ndarray, session_phase: np.ndarray | None = None) -> SegmentReads:
    n = t_s.size
    return SegmentReads(
        t_s=t_s, reported_rad=wrap_phase(true, TWO_PI),
        session_phase_rad=np.zeros(n) if session_phase is None else session_phase,
        run=np.zeros(n, dtype=np.int64), wavenumber=np.full(n, WAVENUMBER), rot_rad=np.zeros(n),
        rot_sigma_rad=np.full(n, 0.01), fraction=None, basis=np.ones((n, 1)), heading_basis=np.ones((n, 1)),
        heading_sigma=np.full(1, 0.01),
    )


def _fast_sparse_walk(seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Reads 40 ms apart of a phase turning at 60-70 rad/s, from the first read on: more than
    half a wrap between reads, with no rate to start from, so the raw phase cannot be tracked."""
    rng = np.random.default_rng(seed)
    t = np.arange(40) * 0.04
    return t, 60.0 * t + 10.0 * t**2 + rng.normal(0.0, 0.05, t.size)


def test_a_hypothesis_that_knows_the_motion_unwraps_what_the_raw_phase_cannot() -> None:
    t, true = _fast_sparse_walk()
    seg = _segment(true, t)
    # The hypothesis predicts the phase up to a slow error (a wrong distance, a wrong radius).
    predicted = true + 0.8 * t + 0.3
    reads, rot_sigma = unwrap_segment(seg, [predicted], TWO_PI, min_run_reads=3)
    assert reads.n_runs == 1 and reads.phase_rad.size == t.size
    np.testing.assert_allclose(np.ptp(reads.phase_rad - true), 0.0, atol=1e-6)
    np.testing.assert_array_equal(rot_sigma, seg.rot_sigma_rad)


def test_without_a_model_the_sessions_unwrapping_keeps_more_reads() -> None:
    t, true = _fast_sparse_walk()
    session_phase = np.unwrap(wrap_phase(true, TWO_PI))
    reads, _ = unwrap_segment(_segment(true, t, session_phase), [], TWO_PI, min_run_reads=3)
    # The raw tracker splits the run into pieces too short to keep; the session's run stays whole.
    np.testing.assert_array_equal(reads.phase_rad, session_phase)
    assert reads.n_runs == 1


def test_no_run_long_enough_is_none() -> None:
    t, true = _fast_sparse_walk()
    assert unwrap_segment(_segment(true[:4], t[:4]), [], TWO_PI, min_run_reads=5) is None
