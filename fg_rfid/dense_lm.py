"""Levenberg-Marquardt on a small GTSAM graph with dense linear algebra.

GTSAM's optimizers are built for large sparse problems: every iteration orders the variables,
eliminates into a Bayes tree and, with Python ``CustomFactor`` callbacks, crosses the language
boundary for every factor twice. The handheld factor graph solves a window of a few dozen
variables (a hundred or so scalar dimensions) after every SCAN, for each of several hypotheses,
where that bookkeeping costs more than the arithmetic. :func:`solve` runs the same
Levenberg-Marquardt on the same factors (each linearised by GTSAM, ``factor.linearize``, in its
own tangent space) but accumulates the normal equations in one dense matrix and solves them
by Cholesky, and it returns the information matrix at the solution, from which a marginal
covariance is one triangular solve instead of a ``gtsam.Marginals``.

Factors written in Python can skip GTSAM altogether: a :class:`NativeFactor` computes its
whitened residual and Jacobian from a :class:`ValueReader`, which :func:`solve` calls directly
(no callback, no copy of the values, no conversion to Eigen and back), and
:func:`custom_factor` wraps the same object as a ``gtsam.CustomFactor`` for GTSAM's own
optimizers and marginals, so one implementation serves both.

Conventions: GTSAM's. A ``JacobianFactor`` ``(A, b)`` stands for ``0.5 |A dx - b|^2``, so the
Gauss-Newton step solves ``(A'A) dx = A'b`` and ``values.retract(dx)`` applies it; the
covariance is in each variable's local tangent space, as ``gtsam.Marginals`` gives it.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from typing import Protocol

import gtsam
import numpy as np
from numpy.linalg import LinAlgError  # scipy.linalg's is this one
from numpy.typing import NDArray
from threadpoolctl import ThreadpoolController

from fg_rfid import levenberg_marquardt as lm

#: Marquardt's damping: tenfold up after a refused step, down after a taken one, never below the floor.
LAMBDA_FACTOR = 10.0
LAMBDA_MIN = 1e-12


@cache
def _blas() -> ThreadpoolController:
    return ThreadpoolController().select(user_api="blas")


def _cholesky(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """The lower Cholesky factor (LAPACK directly: scipy's checking wrappers cost as much as
    the factorisation of a 100-dimensional matrix)."""
    # scipy.linalg loads on the first solve: the fixed-antenna tracker, which takes only
    # single_threaded_blas from here, starts without it (a few tenths of a second).
    from scipy.linalg.lapack import dpotrf

    factor, info = dpotrf(matrix, lower=1, clean=0)
    if info != 0:
        raise LinAlgError(f"the matrix is not positive definite (LAPACK info {info})")
    return factor


def _cho_solve(factor: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    from scipy.linalg.lapack import dpotrs

    out, info = dpotrs(factor, rhs, lower=1)
    if info != 0:
        raise LinAlgError(f"LAPACK dpotrs failed (info {info})")
    return out


@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """BLAS on one thread while inside: a multithreaded factorisation of a 100-300 dimensional
    matrix is several times slower than a single-threaded one when the cores are busy (with
    two processes on two cores, three times: measured), and never much faster."""
    with _blas().limit(limits=1):
        yield


class ValueReader:
    """Reads variables out of a ``gtsam.Values`` as numpy arrays, each once: a Pose2 as
    ``(x, y, theta)``, a Point2, Point3 or Vector as itself."""

    def __init__(self, values: gtsam.Values):
        self.values = values
        self._memo: dict[int, NDArray[np.float64]] = {}

    def pose2(self, key: int) -> NDArray[np.float64]:
        out = self._memo.get(key)
        if out is None:
            pose = self.values.atPose2(key)
            out = self._memo[key] = np.array([pose.x(), pose.y(), pose.theta()])
        return out

    def vector(self, key: int) -> NDArray[np.float64]:
        out = self._memo.get(key)
        if out is None:
            out = self._memo[key] = np.asarray(self.values.atVector(key), dtype=float)
        return out

    def point(self, key: int, dim: int) -> NDArray[np.float64]:
        out = self._memo.get(key)
        if out is None:
            value = self.values.atPoint2(key) if dim == 2 else self.values.atPoint3(key)
            out = self._memo[key] = np.asarray(value, dtype=float)
        return out


class NativeFactor(Protocol):
    """A factor with a whitened residual ``r`` (its error is ``0.5 |r|^2``) and its Jacobian.

    Attributes:
        keys: the variables, in the Jacobian's column order.
        dims: their tangent-space dimensions.
        residual_dim: the length of ``r``.
    """

    keys: Sequence[int]
    dims: Sequence[int]
    residual_dim: int

    def evaluate(self, values: ValueReader, jacobian: bool) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """``(r, J)``: ``J`` one ``(len(r), sum(dims))`` array (Pose2 columns in GTSAM's local
        tangent space), ``None`` unless ``jacobian``."""
        ...


def custom_factor(native: NativeFactor) -> gtsam.CustomFactor:
    """``native`` as a ``gtsam.CustomFactor`` (its callback fills every ``H[i]`` with a 2-D
    block and returns a 1-D residual)."""
    bounds = np.concatenate([[0], np.cumsum(native.dims)]).astype(int)
    blocks = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[np.ndarray] | None) -> np.ndarray:
        r, jac = native.evaluate(ValueReader(values), jacobians is not None)
        if jacobians is not None:
            assert jac is not None
            for i, cols in enumerate(blocks):
                jacobians[i] = jac[:, cols]
        return r

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(native.residual_dim), list(native.keys), error)


@dataclass
class DenseSolution:
    """What :func:`solve` found.

    Attributes:
        values: the solution (the variables of the graph).
        error: the graph's error there (``graph.error``: half the whitened squared residuals).
        iterations: linearisations done.
        information: ``A'A`` of the graph linearised at ``values`` (tangent space).
        index: each key's first column in ``information`` and its dimension.
    """

    values: gtsam.Values
    error: float
    iterations: int
    information: NDArray[np.float64]
    index: dict[int, tuple[int, int]]
    _factor: NDArray[np.float64] | None = None

    def covariance(self, keys: list[int]) -> NDArray[np.float64]:
        """The joint marginal covariance of ``keys`` (stacked in that order).

        Raises:
            RuntimeError: the information matrix is singular (a variable the graph does not
                determine), as ``gtsam.Marginals`` raises for an indeterminate system.
        """
        with single_threaded_blas():
            return self._covariance(keys)

    def _covariance(self, keys: list[int]) -> NDArray[np.float64]:
        if self._factor is None:
            try:
                self._factor = _cholesky(self.information)
            except LinAlgError as exc:
                raise RuntimeError(f"indeterminate system: {exc}") from None
        cols = np.concatenate([np.arange(self.index[k][0], self.index[k][0] + self.index[k][1]) for k in keys])
        unit = np.zeros((self.information.shape[0], cols.size))
        unit[cols, np.arange(cols.size)] = 1.0
        return _cho_solve(self._factor, unit)[cols]


def _index(values: gtsam.Values) -> tuple[dict[int, tuple[int, int]], int]:
    zero = values.zeroVectors()
    index, at = {}, 0
    for key in sorted(values.keys()):
        dim = int(zero.at(key).size)
        index[key] = (at, dim)
        at += dim
    return index, at


class _Problem:
    """The graph split into GTSAM's built-in factors (linearised together, in C++) and the
    native ones (evaluated here), with every native's columns in the dense system."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph, natives: Sequence[NativeFactor | None] | None,
                 index: dict[int, tuple[int, int]], size: int):
        self.size = size
        self.builtin = gtsam.NonlinearFactorGraph()
        self.natives: list[NativeFactor] = []
        for i in range(graph.size()):
            native = natives[i] if natives is not None else None
            if native is None:
                self.builtin.add(graph.at(i))
            else:
                self.natives.append(native)
        self.columns = [np.concatenate([np.arange(index[k][0], index[k][0] + index[k][1]) for k in f.keys])
                        for f in self.natives]
        self.flat = [(c[:, None] * size + c[None, :]).ravel() for c in self.columns]
        builtin_keys = self.builtin.keys()  # held: iterating the temporary KeySet crashes
        keys = sorted(list(builtin_keys))
        self.ordering = gtsam.Ordering()
        for key in keys:
            self.ordering.push_back(key)
        self.builtin_columns = np.concatenate([np.arange(index[k][0], index[k][0] + index[k][1]) for k in keys]) \
            if keys else np.zeros(0, dtype=int)
        self.everywhere = len(self.builtin_columns) == size

    def normal_equations(self, values: gtsam.Values) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(A'A, A'b)`` of the graph linearised at ``values``."""
        hessian = np.zeros((self.size, self.size))
        gradient = np.zeros(self.size)
        if self.builtin.size():
            h, g = self.builtin.linearize(values).hessian(self.ordering)
            if self.everywhere:
                hessian += h
                gradient += np.ravel(g)
            else:
                cols = self.builtin_columns
                hessian[np.ix_(cols, cols)] += h
                gradient[cols] += np.ravel(g)
        flat_hessian = hessian.reshape(-1)
        reader = ValueReader(values)
        for native, cols, flat in zip(self.natives, self.columns, self.flat):
            r, jac = native.evaluate(reader, True)
            assert jac is not None
            flat_hessian[flat] += (jac.T @ jac).ravel()
            # A JacobianFactor (A, b) of a whitened residual r has A = J, b = -r.
            gradient[cols] -= jac.T @ r
        return hessian, gradient

    def error(self, values: gtsam.Values) -> float:
        reader = ValueReader(values)
        total = float(self.builtin.error(values)) if self.builtin.size() else 0.0
        for native in self.natives:
            r, _ = native.evaluate(reader, False)
            total += 0.5 * float(r @ r)
        return total


def solve(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, max_iterations: int = 30,
          relative_tolerance: float = 1e-3, absolute_tolerance: float = 1e-3,
          lambda_initial: float = 1e-5, lambda_max: float = 1e8,
          natives: Sequence[NativeFactor | None] | None = None) -> DenseSolution:
    """Levenberg-Marquardt from ``initial`` on every factor of ``graph``.

    Each iteration linearises the graph at the current values and tries damped steps,
    ``(H + lambda diag(H)) dx = g``, raising lambda tenfold until one lowers the error and
    lowering it after every success; the rule is :data:`fg_rfid.levenberg_marquardt.MARQUARDT`
    (its damping, step acceptance and stopping are stated there). It stops after a step whose
    predicted decrease (the Gauss-Newton model's) is below ``absolute_tolerance`` or
    ``relative_tolerance`` of the error: the information matrix returned is then the one
    linearised just before that last, small step.

    Args:
        graph: the factors; every key they name must be in ``initial``.
        initial: the start: a value for every variable of the graph, and no others.
        max_iterations: linearisations at most.
        relative_tolerance, absolute_tolerance: see above.
        lambda_initial, lambda_max: Marquardt damping, relative to the diagonal.
        natives: for each factor of ``graph``, the :class:`NativeFactor` it wraps (evaluated
            directly instead of through its callback), or ``None``.

    Raises:
        RuntimeError: a non-finite error at the start.
        ValueError: ``initial`` does not hold exactly the graph's variables.
    """
    with single_threaded_blas():
        return _solve(graph, initial, max_iterations, relative_tolerance, absolute_tolerance, lambda_initial,
                      lambda_max, natives)


def _solve(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, max_iterations: int, relative_tolerance: float,
           absolute_tolerance: float, lambda_initial: float, lambda_max: float,
           natives: Sequence[NativeFactor | None] | None) -> DenseSolution:
    graph_keys = graph.keys()  # held: iterating the temporary KeySet crashes
    if set(initial.keys()) != set(list(graph_keys)):
        raise ValueError("initial must hold exactly the graph's variables")
    if natives is not None and len(natives) != graph.size():
        raise ValueError("natives must have one entry per factor of the graph")
    values = initial
    index, size = _index(values)
    keys = sorted(index)
    problem = _Problem(graph, natives, index, size)
    error = problem.error(values)
    if not np.isfinite(error):
        raise RuntimeError("the graph's error is not finite at the initial values")
    lam = lambda_initial
    hessian, gradient = problem.normal_equations(values)
    iterations = 1
    while True:
        before, predicted, accepted = error, 0.0, False
        while not lm.exhausted(lm.MARQUARDT, lam, lambda_max):
            try:
                step = _cho_solve(_cholesky(lm.damped(hessian, lam, lm.MARQUARDT)), gradient)
            except LinAlgError:
                lam = lm.next_damping(lam, lm.REJECT, LAMBDA_FACTOR, LAMBDA_MIN)
                continue
            # The decrease the (undamped) Gauss-Newton model predicts for this step.
            predicted = float(gradient @ step - 0.5 * step @ hessian @ step)
            if lm.screen(lm.MARQUARDT, predicted, absolute_tolerance) == lm.STOP:
                break
            delta = gtsam.VectorValues()
            for key in keys:
                start, dim = index[key]
                delta.insert(key, step[start : start + dim])
            trial = values.retract(delta)
            trial_error = problem.error(trial)
            verdict = lm.judge(lm.MARQUARDT, error, trial_error, predicted, error, relative_tolerance, 0.0)
            lam = lm.next_damping(lam, verdict, LAMBDA_FACTOR, LAMBDA_MIN)
            if verdict == lm.ACCEPT:
                values, error, accepted = trial, trial_error, True
                break
        # The information matrix is the one linearised just before the last (small) step.
        if lm.converged(lm.MARQUARDT, before, error, predicted, accepted, iterations, max_iterations,
                        relative_tolerance, absolute_tolerance):
            break
        hessian, gradient = problem.normal_equations(values)
        iterations += 1
    return DenseSolution(values, error, iterations, hessian, index)
