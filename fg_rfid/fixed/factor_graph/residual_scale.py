"""The reported covariance's scale, from what the window's residuals show.

The solver's marginal assumes every read's phase error independent, of ``phase_sigma_rad``,
and every pair link's of ``link_sigma_rad``. Multipath breaks both: it bends the phase of each
antenna and carrier by an error that depends on where the tag is, so it changes only as the
tag moves by a fraction of a wavelength; the reads of one run, tens a second, then share most
of their error, and a second of them is worth a few independent reads, not a hundred.

The scale is the long-run variance of the whitened residuals ``e = r / sigma`` of the latest
interval factors (their reads and links), estimated by batch means over clusters (the scalar
form of a cluster-robust sandwich covariance): the reads of one run within one block of
``BLOCK_S`` form a cluster, each link its own, and

    ``kappa = sum_c (sum_{i in c} e_i)^2 / (N - p)``

with ``N`` rows and ``p`` the variables they estimate. Independent errors of the assumed
scale give ``kappa = 1``; errors of ``s`` times that scale, correlated over ``n`` reads of a
block, give ``s^2 n``: what dividing the reads' information by the effective number of
independent reads costs. The reported covariance is the marginal times ``max(kappa, 1)``: the
residuals of a fit are smaller than its errors (the offsets absorb each run's mean, the states
the rest they can), so they may raise the model's sigma, never lower it.

What the residuals cannot show stays out of the scale: an error that every read of a window
shares in a way some position explains exactly (a reference tag's own multipath in its
calibrated offsets, a tag held off the plane ``tag_height_m``) moves the track without leaving
a residual.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable

import gtsam
import numpy as np
from numpy.typing import NDArray

from fg_rfid import _kernels
from fg_rfid.factors import MIN_RANGE_M, IntervalFactor
from fg_rfid.fixed.factor_graph.intervals import StateClock
from fg_rfid.fixed.factor_graph.options import TRACK_SHIFT

#: Length of a block of one run's reads (s): several decorrelation lengths of multipath at
#: walking speed (the tag moves by half a wavelength, 0.16 m, in 0.1-0.3 s), well within a run
#: (``max_run_s``), whose offset absorbs the mean of its reads.
BLOCK_S = 1.0
#: Residuals of this much time before the newest state enter the scale (s; at most half the
#: lag, so that every variable they touch is still held).
WINDOW_S = 4.0
#: Fewest rows that make a scale; fewer keep the model's covariance.
MIN_ROWS = 30

_INDEX_MASK = (1 << TRACK_SHIFT) - 1
_NO_ROWS = np.zeros((0, 0))
_NOTHING = np.zeros(0)


class ResidualScale:
    """The latest interval factors of each track, and the scale their residuals give.

    Args:
        clock: the states' times.
        lag_s: the solver's fixed lag (``None``: it keeps everything).
    """

    def __init__(self, clock: StateClock, lag_s: float | None):
        self.clock = clock
        self.window_ns = int(1e9 * (WINDOW_S if lag_s is None else min(WINDOW_S, 0.5 * lag_s)))
        self._factors: deque[tuple[int, int, IntervalFactor]] = deque()  # (track, interval start ns, factor)

    def add(self, factors: Iterable[object]) -> None:
        """Keeps the interval factors among a solver update's factors."""
        for factor in factors:
            if isinstance(factor, IntervalFactor):
                index = gtsam.Symbol(factor.keys[0]).index()
                self._factors.append((index >> TRACK_SHIFT, self.clock.t(index & _INDEX_MASK), factor))

    def clear(self) -> None:
        """Forgets every factor (the solver that held their variables is gone)."""
        self._factors.clear()

    def inflation(self, track: int, t_ns: int, value: Callable[[int], NDArray[np.float64]]) -> float:
        """``max(kappa, 1)`` over ``track``'s factors of the window before ``t_ns`` (see the module).

        Args:
            track: the track whose states the covariance is of.
            t_ns: the newest state's time.
            value: a variable's current estimate by key.
        """
        while self._factors and self._factors[0][1] < t_ns - 2 * self.window_ns:
            self._factors.popleft()
        values: dict[int, NDArray[np.float64]] = {}
        sums: dict[tuple[int, int], float] = {}
        squares, n_rows, variables = 0.0, 0, 0
        for owner, start_ns, factor in self._factors:
            if owner != track or not t_ns - self.window_ns <= start_ns < t_ns:
                continue
            e, runs, is_link = _whitened(factor, values, value)
            for key in factor.keys:
                if key not in values:
                    values[key] = value(key)
                    variables += values[key].size
            block = int((start_ns - self.clock.origin_ns) // int(BLOCK_S * 1e9))
            for run, total in zip(*_run_sums(runs[~is_link], e[~is_link])):
                sums[(run, block)] = sums.get((run, block), 0.0) + total
            squares += float(np.sum(e[is_link] ** 2))
            n_rows += e.size
        if n_rows < MIN_ROWS or n_rows <= variables:
            return 1.0
        kappa = (sum(s * s for s in sums.values()) + squares) / (n_rows - variables)
        return max(kappa, 1.0)


def _whitened(factor: IntervalFactor, values: dict[int, NDArray[np.float64]],
              value: Callable[[int], NDArray[np.float64]]) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_]]:
    """The factor's read and link rows whitened (``r / sigma``, no robust weight) at the
    current estimate, each read's run (offset key) and which rows are links."""
    rows = factor.rows
    n_states = 4 if rows.n_dwells else 2
    parts = []
    for i, key in enumerate(factor.keys):
        if n_states == 4 and i in (2, 3):
            parts.append(np.zeros(rows.dim))  # the velocities enter only the dwell rows, not used
            continue
        if key not in values:
            values[key] = value(key)
        parts.append(np.atleast_1d(values[key]))
    x = np.concatenate(parts)
    states, offsets = rows.local_columns
    r = _kernels.interval_rows(x, rows.kind, rows.alpha, rows.antenna, rows.plane_sq, rows.kappa, rows.measured,
                               _NOTHING, states, offsets, rows.wrap_rad, MIN_RANGE_M, _kernels.GAUSSIAN, 1.0,
                               _NO_ROWS, _NO_ROWS, _NOTHING)
    used = rows.kind != _kernels.DWELL
    offset_keys = np.array(factor.keys[n_states:] + [-1], dtype=np.int64)
    return (r / factor.sigma)[used], offset_keys[rows.offsets[used, 0]], (rows.kind == _kernels.LINK)[used]


def _run_sums(runs: NDArray[np.int64], e: NDArray[np.float64]) -> tuple[list[int], list[float]]:
    """Sums of ``e`` by run."""
    keys, at = np.unique(runs, return_inverse=True)
    return keys.tolist(), np.bincount(at, weights=e, minlength=keys.size).tolist()
