"""Levenberg-Marquardt on a small GTSAM graph with dense linear algebra.

GTSAM's optimizers are built for large sparse problems: every iteration orders the variables,
eliminates into a Bayes tree and, with Python ``CustomFactor`` callbacks, crosses the language
boundary for every factor twice. The handheld factor graph solves a window of a few dozen
variables (a hundred or so scalar dimensions) after every SCAN, for each of several hypotheses,
where that bookkeeping costs more than the arithmetic. :func:`solve` runs the same
Levenberg-Marquardt on the same factors but accumulates the normal equations in one dense
matrix and solves them by Cholesky, and it returns the information matrix at the solution,
from which a marginal covariance is one triangular solve instead of a ``gtsam.Marginals``;
:func:`marginalize` summarises factors by their Schur complement on the same system.

The variables live in one flat vector of coordinates (:class:`FlatValues`: a Pose2 as
``(x, y, theta)``, retracted as GTSAM retracts it), and each factor is evaluated where it is
cheapest: GTSAM's factors that are linear in their variables (vector and point priors and
betweens, linear containers) once per solve, as a fixed quadratic; its Pose2 priors and
betweens in one compiled call with GTSAM's residual and Jacobians
(``fg_rfid._kernels.pose2_factors``); any other GTSAM factor linearised by GTSAM at every step.

Factors written in Python skip GTSAM altogether: a :class:`NativeFactor` computes its whitened
residual and Jacobian from a :class:`ValueReader` or :class:`FlatValues`, which :func:`solve`
calls directly (no callback, no copy of the values, no conversion to Eigen and back); a kind
of native factor with a ``batch`` class method is evaluated all at once (:class:`NativeBatch`:
one compiled or vectorised call for every factor of the kind in the problem), and
:func:`custom_factor` wraps the same object as a ``gtsam.CustomFactor`` for GTSAM's own
optimizers and marginals, so one implementation serves both.

Conventions: GTSAM's. A ``JacobianFactor`` ``(A, b)`` stands for ``0.5 |A dx - b|^2``, so the
Gauss-Newton step solves ``(A'A) dx = A'b`` and ``values.retract(dx)`` applies it; the
covariance is in each variable's local tangent space, as ``gtsam.Marginals`` gives it.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator, Sequence
import math
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from typing import Protocol

import gtsam
import numpy as np
from numpy.linalg import LinAlgError  # scipy.linalg's is this one
from numpy.typing import NDArray
from threadpoolctl import ThreadpoolController

from fg_rfid import _kernels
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
    two processes on two cores, three times: measured), and never much faster.

    The libraries' own setters are called directly: threadpoolctl's ``limit`` costs some
    60 us per entry, which a handheld update (a few solves, each with its covariance) felt."""
    libraries = _blas().lib_controllers
    before = [library.get_num_threads() for library in libraries]
    for library, threads in zip(libraries, before):
        if threads != 1:
            library.set_num_threads(1)
    try:
        yield
    finally:
        for library, threads in zip(libraries, before):
            if threads != 1:
                library.set_num_threads(threads)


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
        cols = key_columns(self.index, keys)
        unit = np.zeros((self.information.shape[0], cols.size))
        unit[cols, np.arange(cols.size)] = 1.0
        return _cho_solve(self._factor, unit)[cols]


def key_columns(index: dict[int, tuple[int, int]], keys: Sequence[int]) -> NDArray[np.int64]:
    """The columns of ``keys`` in a dense system (``index``: each key's first column and
    dimension), stacked in their order."""
    if not keys:
        return np.zeros(0, dtype=np.int64)
    start, dim = np.array([index[k] for k in keys], dtype=np.int64).T
    # Every key's range start .. start + dim, in one pass: its offset within the stack added to
    # its first column.
    first = np.cumsum(dim) - dim
    return np.arange(int(dim.sum()), dtype=np.int64) + np.repeat(start - first, dim)


class RowScatter:
    """Adds ``J'J`` and ``-J'r`` of one-row factors to a dense system: row f has the residual
    ``r[f]`` and the Jacobian ``jac[f]`` at ``columns[f]`` (distinct within a row). The rows are
    gathered on the columns they touch, multiplied there and scattered once.

    Args:
        columns: (F, width) columns of each row.
    """

    def __init__(self, columns: NDArray[np.int64]):
        self.union, inverse = np.unique(columns, return_inverse=True)
        self.local = inverse.reshape(columns.shape)
        self.rows = np.arange(columns.shape[0])[:, None]
        self.block = np.ix_(self.union, self.union)

    def add(self, hessian: NDArray[np.float64], gradient: NDArray[np.float64], r: NDArray[np.float64],
            jac: NDArray[np.float64]) -> None:
        rows = np.zeros((r.size, self.union.size))
        rows[self.rows, self.local] = jac
        hessian[self.block] += rows.T @ rows
        # A JacobianFactor (A, b) of a whitened residual r has A = J, b = -r.
        gradient[self.union] -= rows.T @ r


#: GTSAM's factors whose whitened residual is linear in their variables' coordinates (when no
#: key is a Pose2 and the noise model is not robust): their error is a fixed quadratic.
_LINEAR_BUILTINS = (gtsam.PriorFactorVector, gtsam.PriorFactorPoint2, gtsam.PriorFactorPoint3,
                    gtsam.BetweenFactorVector, gtsam.LinearContainerFactor)


class FlatValues:
    """The variables of a dense problem as one flat vector of coordinates: a Pose2 as ``(x, y,
    theta)``, a Point2, Point3 or Vector as itself, each key at its columns of the dense system
    (tangent and coordinate columns coincide). Reads like :class:`ValueReader` (views, no copy).

    Args:
        x: the coordinates.
        index: each key's first column and dimension.
    """

    def __init__(self, x: NDArray[np.float64], index: dict[int, tuple[int, int]]):
        self.x, self.index = x, index

    def pose2(self, key: int) -> NDArray[np.float64]:
        start = self.index[key][0]
        return self.x[start : start + 3]

    def vector(self, key: int) -> NDArray[np.float64]:
        start, dim = self.index[key]
        return self.x[start : start + dim]

    def point(self, key: int, dim: int) -> NDArray[np.float64]:
        start = self.index[key][0]
        return self.x[start : start + dim]


class NativeBatch(Protocol):
    """All the native factors of one kind in a dense problem, evaluated together (one compiled
    call instead of one Python call per factor)."""

    def normal_equations(self, x: NDArray[np.float64], hessian: NDArray[np.float64],
                         gradient: NDArray[np.float64]) -> float:
        """Adds every factor's ``J'J`` to ``hessian`` and ``-J'r`` to ``gradient`` at the flat
        coordinates ``x`` (:class:`FlatValues`); returns their error."""
        ...

    def error(self, x: NDArray[np.float64]) -> float:
        """Their error at ``x``."""
        ...


class _Layout:
    """Each variable's columns in the dense system, which are Pose2s, and the move between
    ``gtsam.Values`` and flat coordinates (:class:`FlatValues`)."""

    def __init__(self, values: gtsam.Values, pose_keys: Collection[int] | None):
        self.keys = sorted(values.keys())
        self.index: dict[int, tuple[int, int]] = {}
        self.is_pose: dict[int, bool] = {}
        parts, at = [], 0
        for key in self.keys:
            pose = key in pose_keys if pose_keys is not None else _holds_pose(values, key)
            part = _pose_vector(values.atPose2(key)) if pose else np.asarray(values.atVector(key), dtype=float)
            self.index[key], self.is_pose[key] = (at, part.size), pose
            parts.append(part)
            at += part.size
        self.size = at
        self.x0 = np.concatenate(parts) if parts else np.zeros(0)
        starts = np.array([self.index[k][0] for k in self.keys if self.is_pose[k]], dtype=np.int64)
        self.pose_columns = starts[:, None] + np.arange(3)

    def columns(self, keys: Sequence[int]) -> NDArray[np.int64]:
        """The columns of ``keys``, stacked in their order."""
        return key_columns(self.index, keys)

    def values(self, x: NDArray[np.float64], keys: Sequence[int] | None = None) -> gtsam.Values:
        """``gtsam.Values`` of ``keys`` (default: all) at coordinates ``x``."""
        out = gtsam.Values()
        for key in self.keys if keys is None else keys:
            start, dim = self.index[key]
            if self.is_pose[key]:
                out.insert(key, gtsam.Pose2(x[start], x[start + 1], x[start + 2]))
            else:
                out.insert(key, x[start : start + dim].copy())
        return out

    def retract(self, x: NDArray[np.float64], step: NDArray[np.float64]) -> NDArray[np.float64]:
        """``x (+) step``, as ``gtsam.Values.retract``: vectors add; a Pose2 composes with the
        step's exponential, ``X * Expmap(xi)`` (fg_rfid.factors' convention)."""
        out = x + step
        if not self.pose_columns.size:
            return out
        pose, xi = x[self.pose_columns], step[self.pose_columns]
        w = xi[:, 2]
        small = np.abs(w) < 1e-10
        safe_w = np.where(small, 1.0, w)
        cw, sw = np.cos(w), np.sin(w)
        # Pose2::Expmap: t = (v_perp - R(w) v_perp) / w, v_perp = (-v_y, v_x); t = v for w ~ 0.
        px, py = -xi[:, 1], xi[:, 0]
        tx = np.where(small, xi[:, 0], (px - (cw * px - sw * py)) / safe_w)
        ty = np.where(small, xi[:, 1], (py - (sw * px + cw * py)) / safe_w)
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        out[self.pose_columns[:, 0]] = pose[:, 0] + c * tx - s * ty
        out[self.pose_columns[:, 1]] = pose[:, 1] + s * tx + c * ty
        out[self.pose_columns[:, 2]] = np.arctan2(s * cw + c * sw, c * cw - s * sw)
        return out


def _is_pose2_factor(factor: gtsam.NonlinearFactor) -> bool:
    """A ``PriorFactorPose2`` or ``BetweenFactorPose2`` with a diagonal, not robust, noise model."""
    if not isinstance(factor, (gtsam.PriorFactorPose2, gtsam.BetweenFactorPose2)):
        return False
    model = factor.noiseModel()
    return isinstance(model, gtsam.noiseModel.Diagonal) and not isinstance(model, gtsam.noiseModel.Constrained)


class _Pose2Factors:
    """GTSAM's Pose2 priors and between factors of a problem, evaluated in one compiled call
    (``fg_rfid._kernels.pose2_factors``, GTSAM's residual and Jacobians) instead of through a
    ``gtsam.Values`` built at every step: a :class:`NativeBatch`."""

    def __init__(self, factors: list[gtsam.NoiseModelFactor], index: dict[int, tuple[int, int]]):
        starts = []
        for f in factors:
            keys = list(f.keys())
            starts.append([-1, index[keys[0]][0]] if len(keys) == 1 else [index[keys[0]][0], index[keys[1]][0]])
        start = np.array(starts, dtype=np.int64)
        self.start_a, self.start_b = np.ascontiguousarray(start[:, 0]), np.ascontiguousarray(start[:, 1])
        self.measured = np.array([_pose_vector(f.measured() if isinstance(f, gtsam.BetweenFactorPose2) else f.prior())
                                  for f in factors])
        self.inv_sigma = np.array([1.0 / np.asarray(f.noiseModel().sigmas(), dtype=float) for f in factors])
        self.columns = np.concatenate([start[:, :1] + np.arange(3), start[:, 1:] + np.arange(3)], axis=1)

    def normal_equations(self, x: NDArray[np.float64], hessian: NDArray[np.float64],
                         gradient: NDArray[np.float64]) -> float:
        return float(_kernels.pose2_factors(x, self.start_a, self.start_b, self.measured, self.inv_sigma,
                                            self.columns, hessian, gradient))

    def error(self, x: NDArray[np.float64]) -> float:
        return float(_kernels.pose2_factors(x, self.start_a, self.start_b, self.measured, self.inv_sigma,
                                            self.columns, _NO_MATRIX, _NO_VECTOR))


_NO_MATRIX, _NO_VECTOR = np.zeros((0, 0)), np.zeros(0)


def _holds_pose(values: gtsam.Values, key: int) -> bool:
    """The variable is a Pose2 (a vector or point otherwise)."""
    try:
        values.atVector(key)
    except RuntimeError:
        values.atPose2(key)  # neither: GTSAM's type error says which type it is
        return True
    return False


def _pose_vector(pose: gtsam.Pose2) -> NDArray[np.float64]:
    return np.array([pose.x(), pose.y(), pose.theta()])


class _Problem:
    """The graph split by how each factor is evaluated: GTSAM's linear ones once, as a fixed
    quadratic; its other built-in ones linearised together in C++ at every step, on the values
    of their own variables; the natives, a batch per kind (:class:`NativeBatch`) where the kind
    has one, one by one otherwise; every part with its columns in the dense system."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph, natives: Sequence[NativeFactor | None] | None,
                 layout: _Layout, initial: gtsam.Values):
        self.layout = layout
        self.size = size = layout.size
        linear, self.builtin = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
        single: list[NativeFactor] = []
        kinds: dict[type, list[NativeFactor]] = {}
        pose_factors: list[gtsam.NoiseModelFactor] = []
        for i in range(graph.size()):
            native = natives[i] if natives is not None else None
            if native is not None:
                if hasattr(type(native), "batch"):
                    kinds.setdefault(type(native), []).append(native)
                else:
                    single.append(native)
                continue
            factor = graph.at(i)
            if _is_pose2_factor(factor):
                pose_factors.append(factor)
            elif isinstance(factor, _LINEAR_BUILTINS) and not any(layout.is_pose[k] for k in factor.keys()) and not (
                    isinstance(factor, gtsam.NoiseModelFactor) and isinstance(factor.noiseModel(), gtsam.noiseModel.Robust)):
                linear.add(factor)
            else:
                self.builtin.add(factor)
        self.batches: list[NativeBatch] = [kind.batch(factors, layout.index) for kind, factors in kinds.items()]
        if pose_factors:
            self.batches.append(_Pose2Factors(pose_factors, layout.index))
        self.single = single
        self.single_columns = [layout.columns(f.keys) for f in single]
        self.single_flat = [(c[:, None] * size + c[None, :]).ravel() for c in self.single_columns]
        self.builtin_keys, self.ordering, self.builtin_columns = self._keys(self.builtin)
        # The linear factors' error is exactly e0 - g'd + 0.5 d'H d, d = x - x0, with H and g
        # those at x0 (in the whole system's columns: each linearisation starts from H).
        self.linear_hessian, self.linear_gradient = np.zeros((size, size)), np.zeros(size)
        self.linear_error = 0.0
        if linear.size():
            _, ordering, cols = self._keys(linear)
            h, g = linear.linearize(initial).hessian(ordering)
            self.linear_hessian[np.ix_(cols, cols)] = h
            self.linear_gradient[cols] = np.ravel(g)
            self.linear_error = float(linear.error(initial))

    def _keys(self, graph: gtsam.NonlinearFactorGraph) -> tuple[list[int], gtsam.Ordering, NDArray[np.int64]]:
        held = graph.keys()  # held: iterating the temporary KeySet crashes
        keys = sorted(list(held))
        ordering = gtsam.Ordering()
        for key in keys:
            ordering.push_back(key)
        return keys, ordering, self.layout.columns(keys)

    def _linear(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
        """The linear factors' ``A'b`` and error at ``x``. (A pose's coordinates differ from
        x0 too, by a retraction, but no linear factor has a pose: its rows and columns are 0.)"""
        delta = x - self.layout.x0
        h_delta = self.linear_hessian @ delta
        return self.linear_gradient - h_delta, self.linear_error - self.linear_gradient @ delta + 0.5 * delta @ h_delta

    def normal_equations(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(A'A, A'b)`` of the graph linearised at the coordinates ``x``."""
        hessian = self.linear_hessian.copy()
        gradient = self._linear(x)[0]
        if self.builtin.size():
            h, g = self.builtin.linearize(self.layout.values(x, self.builtin_keys)).hessian(self.ordering)
            cols = self.builtin_columns
            hessian[np.ix_(cols, cols)] += h
            gradient[cols] += np.ravel(g)
        for batch in self.batches:
            batch.normal_equations(x, hessian, gradient)
        flat_hessian = hessian.reshape(-1)
        reader = FlatValues(x, self.layout.index)
        for native, cols, flat in zip(self.single, self.single_columns, self.single_flat):
            r, jac = native.evaluate(reader, True)
            assert jac is not None
            flat_hessian[flat] += (jac.T @ jac).ravel()
            # A JacobianFactor (A, b) of a whitened residual r has A = J, b = -r.
            gradient[cols] -= jac.T @ r
        return hessian, gradient

    def error(self, x: NDArray[np.float64]) -> float:
        total = self._linear(x)[1]
        if self.builtin.size():
            total += float(self.builtin.error(self.layout.values(x, self.builtin_keys)))
        for batch in self.batches:
            total += batch.error(x)
        reader = FlatValues(x, self.layout.index)
        for native in self.single:
            r, _ = native.evaluate(reader, False)
            total += 0.5 * float(r @ r)
        return total


def solve(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, max_iterations: int = 30,
          relative_tolerance: float = 1e-3, absolute_tolerance: float = 1e-3,
          lambda_initial: float = 1e-5, lambda_max: float = 1e8,
          natives: Sequence[NativeFactor | None] | None = None,
          pose_keys: Collection[int] | None = None) -> DenseSolution:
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
        initial: the start: a value (a Pose2, Point2, Point3 or vector) for every variable of
            the graph, and no others.
        max_iterations: linearisations at most.
        relative_tolerance, absolute_tolerance: see above.
        lambda_initial, lambda_max: Marquardt damping, relative to the diagonal.
        natives: for each factor of ``graph``, the :class:`NativeFactor` it wraps (evaluated
            directly instead of through its callback), or ``None``.
        pose_keys: the keys of the Pose2 variables (the others are vectors or points), when
            the caller knows them; found by asking ``initial`` otherwise (slower).

    Raises:
        RuntimeError: a non-finite error at the start.
        ValueError: ``initial`` does not hold exactly the graph's variables.
    """
    with single_threaded_blas():
        return _solve(graph, initial, max_iterations, relative_tolerance, absolute_tolerance, lambda_initial,
                      lambda_max, natives, pose_keys)


def _solve(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, max_iterations: int, relative_tolerance: float,
           absolute_tolerance: float, lambda_initial: float, lambda_max: float,
           natives: Sequence[NativeFactor | None] | None, pose_keys: Collection[int] | None) -> DenseSolution:
    graph_keys = graph.keys()  # held: iterating the temporary KeySet crashes
    if set(initial.keys()) != set(list(graph_keys)):
        raise ValueError("initial must hold exactly the graph's variables")
    if natives is not None and len(natives) != graph.size():
        raise ValueError("natives must have one entry per factor of the graph")
    layout = _Layout(initial, pose_keys)
    problem = _Problem(graph, natives, layout, initial)
    x = layout.x0
    error = problem.error(x)
    if not np.isfinite(error):
        raise RuntimeError("the graph's error is not finite at the initial values")
    lam = lambda_initial
    hessian, gradient = problem.normal_equations(x)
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
            trial = layout.retract(x, step)
            trial_error = problem.error(trial)
            verdict = lm.judge(lm.MARQUARDT, error, trial_error, predicted, error, relative_tolerance, 0.0)
            lam = lm.next_damping(lam, verdict, LAMBDA_FACTOR, LAMBDA_MIN)
            if verdict == lm.ACCEPT:
                x, error, accepted = trial, trial_error, True
                break
        # The information matrix is the one linearised just before the last (small) step.
        if lm.converged(lm.MARQUARDT, before, error, predicted, accepted, iterations, max_iterations,
                        relative_tolerance, absolute_tolerance):
            break
        hessian, gradient = problem.normal_equations(x)
        iterations += 1
    return DenseSolution(layout.values(x), error, iterations, hessian, layout.index)


class LinearSummary:
    """The Gaussian marginal of factors that were summarised (:func:`marginalize`): a
    :class:`NativeFactor` on the variables they shared with the rest of the graph.

    Its residual is ``r = R d - R^-T eta`` with ``R'R = Lambda``, the marginal's information,
    ``eta`` its ``A'b`` at the linearisation point and ``d`` each variable's local coordinates
    there (a vector's difference, a Pose2's ``Logmap(lin^-1 x)``), so that its error is
    ``0.5 d'Lambda d - eta'd`` plus a constant; the Jacobian stays the one at the linearisation
    point, as GTSAM's ``LinearContainerFactor`` keeps it.

    ``middle`` is the summarised factors' share of a sandwich covariance's middle, in the
    same coordinates as ``Lambda`` (``fg_rfid.handheld.factor_graph.uncertainty``), set by
    whoever computes it; ``None`` stands for ``Lambda`` itself.
    """

    def __init__(self, keys: list[int], dims: list[int], is_pose: list[bool], linearization: NDArray[np.float64],
                 information: NDArray[np.float64], gradient: NDArray[np.float64]):
        self.keys, self.dims, self.is_pose = keys, dims, is_pose
        self.linearization = linearization
        starts = np.concatenate([[0], np.cumsum(dims)[:-1]]).astype(int)
        self._pose_starts = [int(s) for s, pose in zip(starts, is_pose) if pose]
        # R'R = Lambda on its range: a direction the summarised factors did not see adds nothing.
        scale, vectors = np.linalg.eigh(0.5 * (information + information.T))
        kept = scale > 1e-12 * max(float(scale[-1]), 1e-300)
        root = np.sqrt(scale[kept])
        self.sqrt_information = root[:, None] * vectors[:, kept].T
        self.offset = (vectors[:, kept].T @ gradient) / root
        self.residual_dim = int(kept.sum())
        self.middle: NDArray[np.float64] | None = None

    def local(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The local coordinates ``d`` of the stacked coordinates ``x`` of the keys."""
        delta = x - self.linearization
        for s in self._pose_starts:
            a, b = self.linearization[s : s + 3], x[s : s + 3]
            c, sn = math.cos(a[2]), math.sin(a[2])
            dx, dy = b[0] - a[0], b[1] - a[1]
            delta[s : s + 3] = _kernels.pose2_logmap(c * dx + sn * dy, -sn * dx + c * dy,
                                                     math.cos(b[2] - a[2]), math.sin(b[2] - a[2]))
        return delta

    def evaluate(self, values: ValueReader | FlatValues, jacobian: bool) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        x = np.concatenate([values.pose2(k) if pose else values.vector(k) for k, pose in zip(self.keys, self.is_pose)])
        r = self.sqrt_information @ self.local(x) - self.offset
        return r, self.sqrt_information if jacobian else None


def marginalize(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keep: list[int],
                natives: Sequence[NativeFactor | None] | None = None,
                pose_keys: Collection[int] | None = None) -> tuple[LinearSummary, float]:
    """The graph linearised at ``values`` and marginalised onto ``keep`` (the Schur complement
    of the other variables), with the graph's error at ``values``.

    Args:
        graph, natives, pose_keys: as for :func:`solve`; ``values`` holds exactly the graph's
            variables.
        keep: the variables the summary is on (the others are eliminated).

    Raises:
        RuntimeError: the eliminated variables are not determined by the graph (as GTSAM's
            elimination raises for an indeterminate system).
    """
    with single_threaded_blas():
        layout = _Layout(values, pose_keys)
        problem = _Problem(graph, natives, layout, values)
        hessian, gradient = problem.normal_equations(layout.x0)
        kept = layout.columns(keep)
        gone = np.setdiff1d(np.arange(layout.size), kept)
        information, kept_gradient = hessian[np.ix_(kept, kept)], gradient[kept]
        if gone.size:
            try:
                factor = _cholesky(hessian[np.ix_(gone, gone)])
            except LinAlgError as exc:
                raise RuntimeError(f"indeterminate system: {exc}") from None
            # Lambda = H_kk - H_km H_mm^-1 H_mk,  eta = g_k - H_km H_mm^-1 g_m
            coupled = hessian[np.ix_(gone, kept)]
            solved = _cho_solve(factor, np.column_stack([coupled, gradient[gone]]))
            information = information - coupled.T @ solved[:, :-1]
            kept_gradient = kept_gradient - coupled.T @ solved[:, -1]
        summary = LinearSummary(list(keep), [layout.index[k][1] for k in keep], [layout.is_pose[k] for k in keep],
                                layout.x0[kept], information, kept_gradient)
        return summary, problem.error(layout.x0)
