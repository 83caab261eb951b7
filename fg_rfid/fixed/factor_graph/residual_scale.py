"""The reported covariance: the solver's marginal made honest by what the residuals show.

The marginal assumes every read's phase error independent, of ``phase_sigma_rad``, and every
pair link's of ``link_sigma_rad``. Multipath breaks both. It bends the phase of each antenna
and carrier by ``m(x)``, an error that depends on where the tag is, so it changes only as the
tag moves by a fraction of a wavelength:

Correlated reads
    The reads of one run, tens a second, share most of their error: a second of them is worth
    a few independent reads, not a hundred. The marginal is scaled by the long-run variance of
    the whitened residuals ``e = r / sigma`` of the latest interval factors (reads and links),
    by batch means over clusters (the scalar form of a cluster-robust sandwich covariance):
    the reads of one run within one block of ``BLOCK_S`` form a cluster, each link its own,
    ``kappa = sum_c (sum_{i in c} e_i)^2 / (N - p)`` with ``N`` rows and ``p`` variables.
    Independent errors of the assumed scale give 1; errors of ``s`` times it, correlated over
    ``n`` reads of a block, ``s^2 n``. It may raise the model's sigma, never lower it: a fit's
    residuals are smaller than its errors.
Pair biases
    What the residuals cannot show: a pair's phase difference biased by ``b = m_a - m_b``
    where the tag is. A position explains it exactly ([P2] eq. 9-10: the hyperbola moves by
    ``b``), so a tag standing still or walking slowly leaves no residual for it. Its scale does
    show where the tag walks: ``m`` changes along the path, and each run's reads, blocked by
    ``BIAS_BLOCK_S``, see their block means move about the run's mean (its offset). For each
    pair, the difference of its two antennas' block means on one carrier (their median
    square: a moment the track lags the tag is no multipath), less their read noise (from
    the reads within a reader dwell, where ``m`` does not change), estimates ``var(b)``; the
    windows' estimates are averaged, each weighted by the path the track walked in its window
    (a standing tag samples one ``m``), with a memory of ``MEMORY_S``. The position error of
    pair biases of that variance is, with the pairs' phase-difference gradients
    ``h_j = (4 pi / lambda) grad(d_a - d_b)`` as rows of ``H``, ``var(b) (H'H)^-1``. The tag
    meets a new draw of ``b`` every half wavelength it walks, and the pairs pin its position
    over about ``BLOCK_S``: the mean of the draws it meets there is what moves it.
Reference tags
    The calibrated offset differences carry the reference tags' own pair biases: one draw
    each, the same for the whole recording, so no residual of the moving tag shows them.
    They come from the same room, so their variance is taken as ``var(b)``, divided among the
    tags the offsets average (the setup's ``reference_tags``; none: offsets taken as
    calibrated, no such term).

Reported covariance: ``kappa * marginal + var(b) (1 / draws + 1 / n_ref) (H'H)^-1`` (x, y).
With white read noise both added terms vanish and the marginal stays as it is.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from fg_rfid import _kernels
from fg_rfid.factors import MIN_RANGE_M, IntervalFactor
from fg_rfid.fixed.factor_graph.intervals import StateClock
from fg_rfid.fixed.factor_graph.options import DWELL_GAP_S, TRACK_SHIFT
from fg_rfid.geometry import Geometry

FloatArray = NDArray[np.float64]

#: Length of a block of one run's reads (s): several decorrelation lengths of multipath at
#: walking speed (the tag moves by half a wavelength, 0.16 m, in 0.1-0.3 s), well within a run
#: (``max_run_s``), whose offset absorbs the mean of its reads.
BLOCK_S = 1.0
#: Length of a block whose means sample the pairs' bias (s): about one decorrelation length
#: at walking speed (a longer one averages the draws it holds), two reader cycles over the
#: antennas (each antenna's dwell in it holds several reads).
BIAS_BLOCK_S = 0.25
#: Residuals of this much time before the newest state enter the scale (s; at most half the
#: lag, so that every variable they touch is still held).
WINDOW_S = 4.0
#: Fewest rows that make a scale; fewer keep the model's covariance.
MIN_ROWS = 30
#: Fewest reads of a block whose mean enters a pair's bias estimate.
MIN_BLOCK_READS = 5
#: Memory of the pair-bias variance (s): a visitor's stop at an exhibit is shorter; the room's
#: multipath does not change.
MEMORY_S = 60.0

#: Median of chi-square with one degree of freedom.
MEDIAN_CHI2 = 0.4549
_INDEX_MASK = (1 << TRACK_SHIFT) - 1
_NO_ROWS = np.zeros((0, 0))
_NOTHING = np.zeros(0)


@dataclass(frozen=True)
class _FactorReads:
    """What a factor's rows say of its reads, apart from the estimate (made once per factor)."""

    carrier: NDArray[np.int64]  # 4 pi / lambda, in thousandths
    antenna: NDArray[np.int64]
    t_s: FloatArray
    is_link: NDArray[np.bool_]  # of the factor's rows
    n_rows: int  # its reads and links


@dataclass
class _WindowReads:
    """The window's read rows: whitened and raw residuals, run, carrier, antenna, time."""

    e: FloatArray
    r: FloatArray
    run: NDArray[np.int64]
    carrier: NDArray[np.int64]
    antenna: NDArray[np.int64]
    t_s: FloatArray


class ResidualScale:
    """The latest interval factors of each track, and the reported covariance they give.

    Args:
        clock: the states' times.
        lag_s: the solver's fixed lag (``None``: it keeps everything).
        geometry: the antennas (``antennas``: port -> (x, y, z)) and their ``pairs``.
        plane_z: the tag's plane (the height of 2-D states).
        dim: the states' dimension (2 or 3).
        reference_tags: how many reference tags the calibrated offsets come from.
    """

    def __init__(self, clock: StateClock, lag_s: float | None, geometry: Geometry, plane_z: float, dim: int,
                 reference_tags: int = 0):
        self.clock = clock
        self.reference_share = 1.0 / reference_tags if reference_tags > 0 else 0.0
        self.window_ns = int(1e9 * (WINDOW_S if lag_s is None else min(WINDOW_S, 0.5 * lag_s)))
        ports = sorted(geometry.antennas)
        self.antennas = np.array([geometry.antennas[p] for p in ports], dtype=float)
        self.plane_z = float(plane_z)
        # what an interval row holds of its antenna: its position in the states' coordinates,
        # and for 2-D states the squared height of the plane above it
        self._row_xyz = self.antennas[:, :dim]
        self._row_plane_sq = (self.plane_z - self.antennas[:, 2]) ** 2 if dim == 2 else np.zeros(len(ports))
        self.pairs = [(ports.index(a), ports.index(b)) for a, b in geometry.pairs]
        #: (track, interval start ns, factor, its reads)
        self._factors: deque[tuple[int, int, IntervalFactor, _FactorReads]] = deque()
        #: The pair-bias variance's running sums: (weight, weighted variance, time of the latest, ns).
        self._bias: tuple[float, float, int | None] = (0.0, 0.0, None)

    def add(self, factors: Iterable[object]) -> None:
        """Keeps the interval factors among a solver update's factors."""
        for factor in factors:
            if isinstance(factor, IntervalFactor):
                index = gtsam.Symbol(factor.keys[0]).index()
                start_ns = self.clock.t(index & _INDEX_MASK)
                rows, n = factor.rows, factor.rows.n_reads
                reads = _FactorReads(
                    carrier=np.round(rows.kappa[:n] * 1e3).astype(np.int64),
                    antenna=self._antenna_of(rows.antenna[:n], rows.plane_sq[:n]),
                    t_s=(start_ns - self.clock.origin_ns) * 1e-9 + rows.alpha[:n] * self.clock.dt_s,
                    is_link=rows.kind == _kernels.LINK,
                    n_rows=int(np.count_nonzero(rows.kind != _kernels.DWELL)),
                )
                self._factors.append((index >> TRACK_SHIFT, start_ns, factor, reads))

    def clear(self) -> None:
        """Forgets every factor (the solver that held their variables is gone)."""
        self._factors.clear()

    @property
    def bias_variance(self) -> float:
        """The pairs' phase-difference bias variance (rad^2) the residuals have shown so far."""
        weight, total, _ = self._bias
        # each window's estimate is unbiased (its read noise subtracted), so it may be negative
        return max(total / weight, 0.0) if weight > 0.0 else 0.0

    def honesty(self, track: int, t_ns: int, position: FloatArray, value: Callable[[int], FloatArray]
                ) -> tuple[float, FloatArray]:
        """What the residuals add to the marginal of ``track``'s state at ``t_ns`` (see the
        module): the scale ``kappa`` of the marginal and the pairs' bias covariance (x, y).

        Args:
            track: the track whose state it is.
            t_ns: the state's time (the newest).
            position: the state's position estimate.
            value: a variable's current estimate by key.
        """
        while self._factors and self._factors[0][1] < t_ns - 2 * self.window_ns:
            self._factors.popleft()
        window = [(f, reads) for owner, start, f, reads in self._factors
                  if owner == track and t_ns - self.window_ns <= start < t_ns]
        values: dict[int, FloatArray] = {}
        for factor, _ in window:
            for key in factor.keys:
                if key not in values:
                    values[key] = value(key)
        kappa, reads, kappas = self._scale(window, values)
        walked = self._walked(window, values)
        if reads is not None:
            self._learn_bias(t_ns, reads, walked)
        var_b = self.bias_variance
        if var_b <= 0.0 or not kappas.size:
            return kappa, np.zeros((2, 2))
        wave = float(np.mean(kappas))  # 4 pi / lambda
        # a new draw of the tag's biases every half wavelength it walks (the reflected path then
        # changes by up to a wavelength) over the block that pins the position
        draws = 1.0 + walked * BLOCK_S / (self.window_ns * 1e-9) / (0.5 * 4.0 * math.pi / wave)
        share = 1.0 / draws + self.reference_share
        return kappa, var_b * share * self._pair_geometry(position, wave, reads)

    # -- the scale of the marginal ------------------------------------------------------

    def _scale(self, window: Sequence[tuple[IntervalFactor, _FactorReads]], values: dict[int, FloatArray]
               ) -> tuple[float, _WindowReads | None, FloatArray]:
        """``max(kappa, 1)``, the window's reads and their ``4 pi / lambda``."""
        parts, link_squares, n_rows = [], 0.0, 0
        variables = sum(v.size for v in values.values())
        for factor, known in window:
            r, sigma, run = _raw_rows(factor, values)
            e = r / sigma
            link_squares += float(np.sum(e[known.is_link] ** 2))
            n_rows += known.n_rows
            n = factor.rows.n_reads
            parts.append((e[:n], r[:n], run[:n], known.carrier, known.antenna, known.t_s))
        if not parts:
            return 1.0, None, _NOTHING
        reads = _WindowReads(*(np.concatenate(column) for column in zip(*parts)))
        kappas = reads.carrier * 1e-3
        if n_rows < MIN_ROWS or n_rows <= variables:
            return 1.0, reads, kappas
        block = np.floor(reads.t_s / BLOCK_S).astype(np.int64)
        _, cluster, _ = _clusters(reads.run, block)
        sums = np.bincount(cluster, weights=reads.e)
        kappa = (float(np.sum(sums**2)) + link_squares) / (n_rows - variables)
        return max(kappa, 1.0), reads, kappas

    def _antenna_of(self, xy: FloatArray, plane_sq: FloatArray) -> NDArray[np.int64]:
        """Index of each read's antenna (the rows carry its position, not its port)."""
        d = np.abs(xy[:, None, :] - self._row_xyz[None, :, :]).sum(axis=2)
        d += np.abs(plane_sq[:, None] - self._row_plane_sq[None, :])
        return np.argmin(d, axis=1)

    # -- the pair biases -----------------------------------------------------------------

    def _walked(self, window: Sequence[tuple[IntervalFactor, _FactorReads]], values: dict[int, FloatArray]) -> float:
        """The path the track walked over the window (m)."""
        ends = {}
        for factor, _ in window:
            ends[factor.keys[0]] = factor.keys[1]
        return float(sum(np.linalg.norm(values[b][:2] - values[a][:2]) for a, b in ends.items()))

    def _learn_bias(self, t_ns: int, reads: _WindowReads, walked_m: float) -> None:
        """Adds the window's estimate of the pairs' bias variance, weighted by ``walked_m``."""
        weight, total, last = self._bias
        if last is not None:
            fade = math.exp(-(t_ns - last) * 1e-9 / MEMORY_S)
            weight, total = weight * fade, total * fade
        estimate = self._window_bias(reads)
        if estimate is not None and walked_m > 0.0:
            weight, total = weight + walked_m, total + walked_m * estimate
        self._bias = (weight, total, t_ns)

    def _window_bias(self, reads: _WindowReads) -> float | None:
        """``var(m_a - m_b)`` over the window's pairs, blocks and carriers: the squared
        difference of the two antennas' block means about their runs' means, less the read
        noise (``None``: no block of both antennas of a pair)."""
        noise = _read_noise(reads)
        block = np.floor(reads.t_s / BIAS_BLOCK_S).astype(np.int64)
        # each run's block means about the run's mean (the run's offset takes that mean)
        means: dict[tuple[int, int, int], tuple[float, int]] = {}  # (antenna, carrier, block) -> (mean, n)
        keys, at, counts = _clusters(reads.run, block)
        block_mean = np.bincount(at, weights=reads.r) / counts
        first = np.zeros(keys.shape[1], dtype=np.int64)
        first[at[::-1]] = np.arange(at.size)[::-1]
        for run in np.unique(keys[0]).tolist():
            mine = np.flatnonzero((keys[0] == run) & (counts >= MIN_BLOCK_READS))
            if mine.size < 2:
                continue
            centred = block_mean[mine] - np.average(block_mean[mine], weights=counts[mine])
            # the mean of R blocks removed leaves (R - 1) / R of their variance
            inflate = math.sqrt(mine.size / (mine.size - 1))
            for c, m in zip(mine.tolist(), (centred * inflate).tolist()):
                i = first[c]
                means[(int(reads.antenna[i]), int(reads.carrier[i]), int(keys[1, c]))] = (m, int(counts[c]))
        squares, noises = [], []
        for (antenna, carrier, b), (m_a, n_a) in means.items():
            for pa, pb in self.pairs:
                if antenna != pa:
                    continue
                other = means.get((pb, carrier, b))
                if other is not None:
                    m_b, n_b = other
                    squares.append((m_a - m_b) ** 2)
                    noises.append(noise * (1.0 / n_a + 1.0 / n_b))
        if not squares:
            return None
        # the median (of a Gaussian difference's square: MEDIAN_CHI2 of its variance): a
        # window whose track lagged the tag for a moment (a turn, a re-seed) shows large block
        # means that are not the room's multipath
        return float(np.median(squares)) / MEDIAN_CHI2 - float(np.mean(noises))

    def _pair_geometry(self, position: FloatArray, kappa: float, reads: _WindowReads) -> FloatArray:
        """``(H'H)^-1`` (x, y) of the pairs read in the window at ``position``."""
        read = set(np.unique(reads.antenna).tolist())
        rows = []
        xyz = np.array([position[0], position[1], position[2] if position.size > 2 else self.plane_z], dtype=float)
        for a, b in self.pairs:
            if a in read and b in read:
                rows.append(kappa * (self._range_gradient(xyz, a) - self._range_gradient(xyz, b)))
        if not rows:
            return np.zeros((2, 2))
        h = np.array(rows)
        return np.linalg.pinv(h.T @ h)

    def _range_gradient(self, xyz: FloatArray, antenna: int) -> FloatArray:
        """The gradient in (x, y) of the range from an antenna to the tag at ``xyz``."""
        delta = xyz - self.antennas[antenna]
        return delta[:2] / max(float(np.linalg.norm(delta)), MIN_RANGE_M)


def _raw_rows(factor: IntervalFactor, values: dict[int, FloatArray]) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
    """The factor's rows unweighted (``r``, no robust weight) at the current estimate, their
    sigmas, and each row's first offset key (a read's run; -1 without)."""
    rows = factor.rows
    x = np.concatenate([np.atleast_1d(values[key]) for key in factor.keys])
    states, offsets = rows.local_columns
    r = _kernels.interval_rows(x, rows.kind, rows.alpha, rows.antenna, rows.plane_sq, rows.kappa, rows.measured,
                               _NOTHING, states, offsets, rows.wrap_rad, MIN_RANGE_M, _kernels.GAUSSIAN, 1.0,
                               _NO_ROWS, _NO_ROWS, _NOTHING)
    n_states = 4 if rows.n_dwells else 2
    offset_keys = np.array(factor.keys[n_states:] + [-1], dtype=np.int64)
    return r, factor.sigma, offset_keys[rows.offsets[:, 0]]


def _read_noise(reads: _WindowReads) -> float:
    """The reads' phase noise variance: half the mean squared difference of consecutive reads
    of one run within a reader dwell, where the tag moves by a fraction of a millimetre and
    ``m`` does not change; without such reads (sparse reads), their variance about their
    run's mean in each block, which counts the multipath within a block as noise too."""
    order = np.lexsort((reads.t_s, reads.run))
    run, t, r = reads.run[order], reads.t_s[order], reads.r[order]
    near = (run[1:] == run[:-1]) & (np.diff(t) < DWELL_GAP_S)
    if near.any():
        return 0.5 * float(np.mean(np.diff(r)[near] ** 2))
    block = np.floor(reads.t_s / BLOCK_S).astype(np.int64)
    _, at, counts = _clusters(reads.run, block)
    mean = np.bincount(at, weights=reads.r) / counts
    spread = np.sum((reads.r - mean[at]) ** 2)
    return float(spread / max(reads.r.size - counts.size, 1))


def _clusters(run: NDArray[np.int64], block: NDArray[np.int64]
              ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The distinct (run, block) of the reads (2, clusters), each read's cluster and the
    clusters' sizes (``np.unique`` of the pairs, on one integer key: its ``axis`` is slow)."""
    runs, run_at = np.unique(run, return_inverse=True)
    low = int(block.min()) if block.size else 0
    span = (int(block.max()) - low + 1) if block.size else 1
    key, at, counts = np.unique(run_at.ravel() * span + (block - low), return_inverse=True, return_counts=True)
    return np.stack([runs[key // span], key % span + low]), at.ravel(), counts
