"""Batch problems over a window of consecutive intervals, and their dense Levenberg-Marquardt
solution: what acquisition and turn checks solve, many times per second."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from fg_rfid import _kernels
from fg_rfid._kernels import READ
from fg_rfid.dense_lm import single_threaded_blas
from fg_rfid.factors import MIN_RANGE_M, IntervalFactor, StackedIntervals
from fg_rfid.fixed.factor_graph.intervals import Interval
from fg_rfid.fixed.factor_graph.options import (
    LM_ABSOLUTE_TOL,
    LM_LAMBDA_FACTOR,
    LM_LAMBDA_INITIAL,
    LM_LAMBDA_MAX,
    LM_MIN_FIDELITY,
    SAME_START,
    START_SIGMA_M,
    START_SIGMA_M_S,
    WINDOW_ITERATIONS,
    WINDOW_RELATIVE_TOL,
)
from fg_rfid.fixed.factor_graph.track_factors import TrackFactors, offset_key, position_key, velocity_key
from fg_rfid.signal import TWO_PI

#: A factor of a window: GTSAM's (motion, priors) or an interval's.
WindowFactor = gtsam.NonlinearFactor | IntervalFactor
#: A prior ``(p, P, v, V)`` (means and covariances) on a window's first state.
StartPrior = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


@dataclass
class Window:
    """The factors of a window of consecutive intervals, without the prior on its first state,
    over one vector of its variables: the states ``p_k, v_k`` in time order, then the offsets
    of the runs in the order the window first reads them.

    Attributes:
        factors: GTSAM's (motion, height) and the intervals', in graph order.
        keys, column: the variables in the vector's order, and each one's first column.
        intervals_stacked: the interval factors for a dense solver.
        first_reads: the stacked rows that give the runs their initial offsets: the reads
            of each run in the interval that first reads it.
        linear: GTSAM's factors of the window as whitened rows ``(A, c)`` (:func:`linear_rows`),
            made once.
    """

    track: int
    intervals: list[Interval]
    factors: list[WindowFactor]
    keys: list[int]
    column: dict[int, int]
    size: int
    dim: int
    wrap_rad: float
    intervals_stacked: StackedIntervals
    first_reads: NDArray[np.bool_]
    linear: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    @property
    def n_states(self) -> int:
        return len(self.intervals) + 1

    def initial(self, positions: NDArray, velocities: NDArray) -> NDArray[np.float64]:
        """The vector of a seed trajectory (one row per state), with the initial offsets: the
        circular mean of what each run's first reads leave after the distance along the seed
        (summed per column, all runs at once)."""
        d, n = self.dim, self.n_states
        x = np.zeros(self.size)
        states = x[: 2 * d * n].reshape(n, 2, d)
        states[:, 0], states[:, 1] = positions, velocities
        if self.first_reads.any():
            r = self.intervals_stacked.residual(x, raw=True)[self.first_reads]
            cols = self.intervals_stacked.offsets[self.first_reads, 0]
            angle = TWO_PI / self.wrap_rad * r
            y = np.bincount(cols, np.sin(angle), minlength=x.size)
            z = np.bincount(cols, np.cos(angle), minlength=x.size)
            offsets = slice(2 * d * n, x.size)
            x[offsets] = np.arctan2(y[offsets], z[offsets]) * self.wrap_rad / TWO_PI
        return x

    def states(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(positions, velocities)`` of a vector, one row per state."""
        states = x[: 2 * self.dim * self.n_states].reshape(self.n_states, 2, self.dim)
        return states[:, 0].copy(), states[:, 1].copy()

    def values(self, x: NDArray[np.float64]) -> gtsam.Values:
        """A vector as GTSAM values (for the incremental solver)."""
        out = gtsam.Values()
        d, n = self.dim, self.n_states
        for i, key in enumerate(self.keys):
            c = self.column[key]
            if i < 2 * n:
                out.insert(key, x[c : c + d])
            else:
                out.insert(key, float(x[c]))
        return out


@dataclass
class Batch:
    """A window's batch problem from one seed: the window, the prior on its first state and the
    initial vector."""

    window: Window
    priors: list[gtsam.NonlinearFactor]
    x0: NDArray[np.float64]

    def factor_graph(self) -> gtsam.NonlinearFactorGraph:
        """All the factors as one GTSAM graph, in their order: for GTSAM's own optimizers, against which
        the tests check the dense window solver."""
        graph = gtsam.NonlinearFactorGraph()
        for factor in [*self.priors, *self.window.factors]:
            graph.add(factor.custom_factor() if isinstance(factor, IntervalFactor) else factor)
        return graph


#: Solutions of one window from earlier rough starts: ``(start, (cost, batch, x))``.
SolvedStarts = list[tuple[NDArray[np.float64], tuple[float, Batch, NDArray[np.float64]]]]


class Windows:
    """Builds and solves the batch problems of windows of a track's intervals.

    Args:
        factors: the track's factors.
    """

    def __init__(self, factors: TrackFactors):
        self.factors = factors

    def window(self, track: int, intervals: Sequence[Interval]) -> Window:
        """The factors of a batch graph of consecutive intervals (with their runs and links),
        to be solved from one seed or several. Links to runs that have no read in the window
        are left out."""
        make = self.factors
        d = make.plane.dim
        ks = [iv.k for iv in intervals] + [intervals[-1].k + 1]
        keys = [key for k in ks for key in (position_key(track, k), velocity_key(track, k))]
        factors: list[WindowFactor] = []
        natives: list[IntervalFactor] = []
        native_interval: list[int] = []  # the interval of each
        first_interval: dict[int, int] = {}  # run -> the interval that first reads it
        seen: set[int] = set()
        for i, interval in enumerate(intervals):
            k = interval.k
            factors.append(make.motion_factor(track, k))
            if d == 3:
                factors.append(make.height_prior(position_key(track, k + 1)))
            for run in dict.fromkeys(interval.run.tolist()):
                if run not in seen:
                    seen.add(run)
                    first_interval[run] = i
                    keys.append(offset_key(run))
            links = [link for link in interval.links if link[0] in seen and link[1] in seen]
            factor, _ = make.interval_factor(track, interval, links)
            if factor is not None:
                factors.append(factor)
                natives.append(factor)
                native_interval.append(i)
        column, at = {}, 0
        for j, key in enumerate(keys):
            column[key] = at
            at += d if j < 2 * len(ks) else 1
        stacked = StackedIntervals(natives, column, d)
        # a read gives its run's initial offset in the interval that first reads it
        first_of_column = np.full(at, -1)
        for run, i in first_interval.items():
            first_of_column[column[offset_key(run)]] = i
        row_interval = np.repeat(np.array(native_interval, dtype=np.int64), [f.rows.size for f in natives])
        reads = stacked.kind == READ
        first_reads = reads & (first_of_column[np.where(reads, stacked.offsets[:, 0], 0)] == row_interval)
        return Window(track, list(intervals), factors, keys, column, at, d, make.wrap_rad, stacked, first_reads)

    def batch(self, window: Window, positions: NDArray, velocities: NDArray, start: StartPrior | None = None) -> Batch:
        """A window's batch problem from a seed trajectory.

        Args:
            window: the intervals and their factors.
            positions, velocities: the seed, one row per state (len(intervals) + 1).
            start: prior ``(p, P, v, V)`` on the first state; ``None`` for a weak one.
        """
        track, k0, dim = window.track, window.intervals[0].k, window.dim
        if start is None:
            p_sigma = np.r_[np.full(2, START_SIGMA_M), np.full(dim - 2, self.factors.options.height_sigma_m)]
            start = (positions[0], np.diag(p_sigma**2), np.zeros(dim), np.eye(dim) * START_SIGMA_M_S**2)
        p0, p_cov, v0, v_cov = start
        prior = gtsam.PriorFactorPoint2 if dim == 2 else gtsam.PriorFactorPoint3
        priors = [
            prior(position_key(track, k0), p0, gtsam.noiseModel.Gaussian.Covariance(p_cov)),
            gtsam.PriorFactorVector(velocity_key(track, k0), v0, gtsam.noiseModel.Gaussian.Covariance(v_cov)),
        ]
        return Batch(window, priors, window.initial(positions, velocities))

    def solve(
        self, window: Window, positions: NDArray, velocities: NDArray, start: StartPrior | None = None,
        solved: SolvedStarts | None = None,
    ) -> tuple[float, Batch, NDArray[np.float64]]:
        """The window's batch solution (with its real runs) from a rough solution of its
        states; its cost.

        ``solved`` keeps the solutions of one window: a rough solution that coincides with an
        earlier one (several seeds often reach the same coarse optimum) takes its solution.
        """
        state = np.concatenate([positions.ravel(), velocities.ravel()])
        for earlier, solution in solved or []:
            if np.abs(earlier - state).max() < SAME_START:
                return solution
        batch = self.batch(window, positions, velocities, start)
        x, cost = optimize(batch)
        if solved is not None:
            solved.append((state, (cost, batch, x)))
        return cost, batch, x


def optimize(batch: Batch, iterations: int = 0) -> tuple[NDArray[np.float64], float]:
    """Levenberg-Marquardt on a window: the solution and its cost.

    GTSAM's ``LevenbergMarquardtOptimizer`` step for step (its default parameters: damping
    ``lambda I`` from ``1e-5``, ten times larger after a failed step and smaller after a
    successful one, a step taken when its model fidelity exceeds ``1e-3``, stopped by its
    convergence test with ``WINDOW_RELATIVE_TOL``), on dense normal equations in one compiled
    loop (``fg_rfid._kernels.window_lm``): a window has 50-80 scalar variables, where GTSAM's
    sparse elimination and its Python callbacks cost ten times the arithmetic. The variables
    are vector spaces (Point2/3, Vector, double: retracted by addition), GTSAM's factors of a
    window (the motion factors and priors) are linear in them (:func:`linear_rows`), the
    interval factors are evaluated all at once (:class:`fg_rfid.factors.StackedIntervals`).
    The decisions taken on the cost (the acquisition's hypothesis, a turn check's re-seed) are
    then GTSAM's; ``fg_rfid.dense_lm.solve`` is Marquardt's variant (damping by the diagonal)
    with another stopping rule, which reaches other points within the tolerance.

    Args:
        batch: the problem.
        iterations: the most iterations; 0 for ``WINDOW_ITERATIONS``.
    """
    window = batch.window
    if window.linear is None:
        window.linear = linear_rows([f for f in window.factors if not isinstance(f, IntervalFactor)], window,
                                    batch.x0)
    # the priors on the first state: whitened R (x - mean)
    prior_a = np.zeros((sum(f.dim() for f in batch.priors), window.size))
    prior_c = np.empty(prior_a.shape[0])
    at = 0
    for factor in batch.priors:
        r_matrix = factor.noiseModel().R()
        column = window.column[factor.keys()[0]]
        prior_a[at : at + r_matrix.shape[0], column : column + r_matrix.shape[1]] = r_matrix
        prior_c[at : at + r_matrix.shape[0]] = r_matrix @ factor.prior()
        at += r_matrix.shape[0]
    a, c = np.vstack([window.linear[0], prior_a]), np.concatenate([window.linear[1], prior_c])
    rows = window.intervals_stacked
    with single_threaded_blas():
        return _kernels.window_lm(
            batch.x0, a, c, rows.kind, rows.alpha, rows.antenna, rows.plane_sq, rows.kappa, rows.measured,
            rows.sigma, rows.states, rows.offsets, rows.wrap_rad, MIN_RANGE_M, rows.loss, rows.threshold,
            iterations or WINDOW_ITERATIONS, WINDOW_RELATIVE_TOL, LM_ABSOLUTE_TOL, LM_LAMBDA_INITIAL,
            LM_LAMBDA_FACTOR, LM_LAMBDA_MAX, LM_MIN_FIDELITY,
        )


def linear_rows(factors: Sequence[gtsam.NonlinearFactor], window: Window, x: NDArray[np.float64]
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """GTSAM factors linear in a window's states (its motion factors and height priors) as
    whitened rows ``(A, c)``, linearised by GTSAM at ``x``: their residual at any ``x'`` is
    ``A x' - c``."""
    graph = gtsam.NonlinearFactorGraph()
    for factor in factors:
        graph.add(factor)
    values = gtsam.Values()
    ordering = gtsam.Ordering()
    columns = []
    graph_keys = graph.keys()  # held: iterating the temporary KeySet crashes
    for key in sorted(list(graph_keys)):
        c = window.column[key]
        values.insert(key, x[c : c + window.dim])
        ordering.push_back(key)
        columns.extend(range(c, c + window.dim))
    a, b = graph.linearize(values).jacobian(ordering)
    full = np.zeros((a.shape[0], window.size))
    full[:, columns] = a
    # a JacobianFactor (A, b) at x: the residual A (x' - x) - b
    return full, full @ x + b
