"""Read-by-read phase unwrapping of a handheld segment's runs.

A run (one (antenna, frequency) channel without a long silence, split off by
:func:`fg_rfid.signal.unwrap_per_channel`) is unwrapped here. Plain unwrapping (``numpy.unwrap``)
takes each step as the one below half a wrap, which a walking user breaks: at 1-2 m/s the
round-trip phase turns at 35-70 rad/s, so a gap of 50-90 ms between Poisson-timed reads (common
at 30-50 reads/s) slips a whole wrap, lambda/2 of range. Both unwrappers below therefore follow
the phase's rate; they are two different algorithms, each used where it fits:

- :func:`unwrap_rate_predicted`: every read goes to the wrap nearest ``last + rate * dt``, the
  rate the slope of the run's last reads. No model, no split: the phase every ``Session``
  carries (``Scan.phase_rad``), which the single-scan fit and the particle filter use.
- :func:`track_unwrap`: a constant-rate Kalman filter that splits a run where the wrap cannot
  be told and scores its track; the factor graph runs it around each hypothesis's predicted
  phase (model-aided) and keeps the best-scoring track
  (``fg_rfid.handheld.factor_graph.unwrap``).

Mod-pi readers (``phase_wrap_rad = pi``) are unwrapped with period pi, which also removes a
reader's random pi jumps.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fg_rfid import _kernels
from fg_rfid.signal import wavelength_m

#: Phase-rate predictor of :func:`unwrap_rate_predicted`: the slope of the last reads of the
#: run within this window (at most ``RATE_POINTS`` of them).
RATE_WINDOW_S = 0.2
RATE_POINTS = 10
#: The rate is estimated only over reads spanning at least this long (two reads a millisecond
#: apart give a rate dominated by phase noise), and clipped at the round-trip phase rate of a
#: device moving at ``MAX_SPEED_M_S`` straight at the tag.
RATE_MIN_SPAN_S = 0.04
MAX_SPEED_M_S = 3.0
#: Score of splitting a run in :func:`track_unwrap` (a new offset): worth a few sigma of
#: innovation.
SPLIT_SCORE = 9.0


def unwrap_rate_predicted(t_ns: NDArray[np.int64], phase_rad: NDArray[np.float64], run: NDArray[np.int64],
                          frequency_hz: NDArray[np.float64], wrap_rad: float) -> NDArray[np.float64]:
    """Unwraps every run with a phase-rate predictor instead of assuming a small step.

    Every read is unwrapped to the multiple of the wrap nearest the prediction
    ``last + rate * dt``, with the rate the least-squares slope of the run's last reads
    (``RATE_WINDOW_S``, ``RATE_POINTS``, at least ``RATE_MIN_SPAN_S`` apart, clipped at
    ``MAX_SPEED_M_S``); with no rate yet (the first reads) it is plain unwrapping.

    Args:
        t_ns: read times; each run is taken in time order.
        phase_rad: reported phase in ``[0, wrap_rad)``.
        run: the run of every read (:func:`fg_rfid.signal.unwrap_per_channel`).
        frequency_hz: carrier frequency of every read (bounds the rate).
        wrap_rad: the reader's phase wrap, 2 pi or pi.

    Returns:
        The unwrapped phase, in the input order.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    out = np.empty(t.size)
    for r in np.unique(run):
        idx = np.flatnonzero(run == r)
        idx = idx[np.argsort(t[idx], kind="stable")]
        ts = (t[idx] - t[idx[0]]) * 1e-9
        raw = np.asarray(phase_rad, dtype=float)[idx]
        max_rate = 4.0 * np.pi / float(wavelength_m(frequency_hz[idx[0]])) * MAX_SPEED_M_S
        u = np.empty(idx.size)
        u[0] = raw[0]
        for k in range(1, idx.size):
            j0 = max(0, k - RATE_POINTS)
            j0 += int(np.searchsorted(ts[j0:k], ts[k - 1] - RATE_WINDOW_S))
            rate = 0.0
            if ts[k - 1] - ts[j0] >= RATE_MIN_SPAN_S:
                tw, uw = ts[j0:k], u[j0:k]
                dt = tw - tw.mean()
                rate = float(np.clip(dt @ (uw - uw.mean()) / (dt @ dt), -max_rate, max_rate))
            predicted = u[k - 1] + rate * (ts[k] - ts[k - 1])
            u[k] = raw[k] + wrap_rad * np.round((predicted - raw[k]) / wrap_rad)
        out[idx] = u
    return out


def track_unwrap(t_s: NDArray[np.float64], wrapped: NDArray[np.float64], wrap_rad: float,
                 model_aided: bool = False, phase_sigma_rad: float = 0.3) -> tuple[NDArray[np.float64], NDArray[np.bool_], float]:
    """Unwraps one run of phase by tracking its value and rate (a constant-rate Kalman filter).

    The rate changes slowly (people start and stop smoothly), so each read's wrap is the one
    nearest the tracked prediction. Where the prediction is too uncertain to tell the wrap
    (a long gap) or a read lands far from it, the run is split: ``starts[i]`` marks reads that
    begin a new run. The loop is compiled (``fg_rfid._kernels.track_unwrap``).

    Args:
        t_s: read times (s), increasing.
        wrapped: phase in ``[0, wrap_rad)`` (or a wrapped difference from a model's prediction).
        wrap_rad: the wrap, 2 pi or pi.
        model_aided: the phase is a difference from a model's prediction, whose rate and
            acceleration are small; otherwise the raw phase, which starts from rest.
        phase_sigma_rad: per-read noise of the tracked phase.

    Returns:
        ``(unwrapped, starts, score)``: ``score`` is the sum of the squared normalised
        innovations plus ``SPLIT_SCORE`` per split, lower for a better-fitting track.
    """
    return _kernels.track_unwrap(np.ascontiguousarray(t_s, dtype=float), np.ascontiguousarray(wrapped, dtype=float),
                                 float(wrap_rad), bool(model_aided), float(phase_sigma_rad), SPLIT_SCORE)
