"""A native fixed-lag smoother for the tracker: Gauss-Newton over the window, the states and
offsets that leave it marginalised into a Gaussian prior (Schur complement).

iSAM2 with GTSAM's fixed-lag smoother spends most of a tracker update outside the arithmetic:
it calls every interval factor's Python callback through a copy of every value it holds (a
few hundred at a 10 s lag), for every factor it relinearises, and its per-variable estimate
queries walk the Bayes tree. Here the window's variables are one vector (Point2/Point3,
Vector, double: vector spaces, retracted by addition), the interval factors' rows are
evaluated by one compiled loop (``fg_rfid._kernels.interval_rows``, as the batch windows do),
and GTSAM's factors of a track (the motion factors and priors, linear in these variables)
enter once as a quadratic. Every update takes one Gauss-Newton step with every row
relinearised at the current estimate (iSAM2's default step, without its relinearisation
threshold). The normal equations are an arrow: the states in time order a band (a row
couples two consecutive states), the runs' offsets its border (a run spans many states);
``fg_rfid._kernels.arrow_factor`` factorises that in ``O(n b^2 + n m^2)``.

Marginalisation: a variable whose latest timestamp is older than the newest one by more than
the lag leaves the window (the rule of GTSAM's ``IncrementalFixedLagSmoother``); the rows
that touch it are linearised at the current estimate, added to the quadratic, and the
leaving variables are eliminated from it. They leave in batches (``MARGINALISE_EVERY_S``
beyond the lag), which costs one elimination a batch instead of one a state. On a
linear-Gaussian track this is exact (``tests/fixed/factor_graph/test_sliding.py``).

Every product runs on one BLAS thread (``single_threaded_blas``): the result must not depend
on the thread count, so that a tag tracked in a worker process or on Ray gets the tracks it
gets inline.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import gtsam
import numpy as np
from numpy.typing import NDArray
from numpy.linalg import LinAlgError  # scipy.linalg's is this one (the LAPACK calls of dense_lm raise it)

from fg_rfid import _kernels
from fg_rfid.dense_lm import _cho_solve, _cholesky, single_threaded_blas
from fg_rfid.factors import MIN_RANGE_M, IntervalFactor

FloatArray = NDArray[np.float64]

#: Variables leave the window in batches, once the oldest is this far beyond the lag (s).
MARGINALISE_EVERY_S = 1.0
#: Column kinds (``_kind``): positions, velocities, offsets, in the band's order within a state.
_POSITION, _VELOCITY, _OFFSET = 0, 1, 2
_KINDS = {"p": _POSITION, "v": _VELOCITY, "c": _OFFSET}

_NO_ROWS = np.zeros((0, 0))
#: Columns the quadratic's storage keeps spare: a few states' worth of new variables.
_SPARE = 64
#: The arrays of the stacked interval rows (``fg_rfid._kernels.interval_rows``), by key.
_ROW_ARRAYS = ("kind", "alpha", "antenna", "plane_sq", "kappa", "measured", "sigma", "state_keys", "offset_keys")


class IndeterminateSystem(Exception):
    """The window's normal equations are not positive definite (GTSAM's indeterminate system).

    Internal to the tracker: :class:`~fg_rfid.fixed.factor_graph.smoother.Smoother` turns it
    into the end of the track, as it does GTSAM's.
    """


class SlidingWindow:
    """The window's variables, its interval rows and the quadratic of its linear factors and
    of the marginalised past.

    Args:
        dim: the states' dimension (2 or 3).
        lag_s: how long a variable stays after its latest timestamp.
    """

    def __init__(self, dim: int, lag_s: float):
        self.dim = dim
        self.lag_s = float(lag_s)
        self.x = np.zeros(0)
        # per column: its variable's symbol index (the state's time) and kind (_KINDS)
        self._index = np.zeros(0, dtype=np.int64)
        self._kind = np.zeros(0, dtype=np.int64)
        self.column: dict[int, int] = {}  # key -> first column
        self._width: dict[int, int] = {}  # key -> its dimension
        self._stamp: dict[int, float] = {}  # key -> latest timestamp
        self._newest = -np.inf
        # the quadratic 0.5 x'Hx - q'x of the linear factors and the marginalised past
        self._capacity = np.zeros((0, 0))  # the quadratic's storage, _h its top-left n x n
        # the rows' J'J of a step, zero between steps (a fresh matrix a step costs its pages)
        self._scratch = np.zeros((0, 0))
        self._h = self._capacity
        self._q = np.zeros(0)
        self._rank: dict[int, tuple[int, str]] = {}  # key -> (symbol index, kind): the time order
        self._reach: dict[int, int] = {}  # state index -> the earliest state index it couples with
        # the interval rows, stacked as one compiled loop's arrays: their variables by key and
        # by column (the columns change as variables leave)
        self._rows: dict[str, NDArray] = {name: np.zeros(0) for name in _ROW_ARRAYS}
        self._rows.update(kind=np.zeros(0, dtype=np.int64), antenna=np.zeros((0, dim)),
                          state_keys=np.zeros((0, 4), dtype=np.int64), offset_keys=np.zeros((0, 2), dtype=np.int64))
        self._row_columns = (np.zeros((0, 4), dtype=np.int64), np.zeros((0, 2), dtype=np.int64))
        self._kernel: tuple[float, int, float] | None = None  # wrap, loss, threshold
        self._lookup: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None  # keys sorted, their columns
        self._order: tuple[NDArray[np.int64], int] | None = None  # see _ordering
        self._factor: FloatArray | None = None  # Cholesky factor of the last normal equations

    @property
    def size(self) -> int:
        """Variables held."""
        return len(self.column)

    def __contains__(self, key: int) -> bool:
        return key in self.column

    def value(self, key: int) -> FloatArray:
        """A variable's estimate."""
        c = self.column[key]
        return self.x[c : c + self._width[key]].copy()

    def update(self, factors: Sequence[gtsam.NonlinearFactor | IntervalFactor], values: gtsam.Values,
               stamps: Mapping[int, float]) -> None:
        """Adds variables (``values``) and factors, takes one Gauss-Newton step, then lets the
        variables older than the lag go.

        Raises:
            IndeterminateSystem: the normal equations are not positive definite.
        """
        with single_threaded_blas():
            self._update(factors, values, stamps)

    def _update(self, factors: Sequence[gtsam.NonlinearFactor | IntervalFactor], values: gtsam.Values,
                stamps: Mapping[int, float]) -> None:
        self._insert(values)
        for key, stamp in stamps.items():
            self._stamp[key] = max(self._stamp.get(key, -np.inf), stamp)
            self._newest = max(self._newest, stamp)
        for factor in factors:
            if isinstance(factor, IntervalFactor):
                self._add_rows(factor)
            else:
                self._add_linear(factor)
        self._step()
        if min(self._stamp.values()) < self._newest - self.lag_s - MARGINALISE_EVERY_S:
            # what this update brought stays for one update at least (its caller holds it)
            self._marginalise([key for key, t in self._stamp.items()
                               if t < self._newest - self.lag_s and key not in stamps])

    def iterate(self) -> None:
        """One Gauss-Newton step with every row relinearised at the current estimate.

        Raises:
            IndeterminateSystem: the normal equations are not positive definite.
        """
        with single_threaded_blas():
            self._step()

    def _step(self) -> None:
        fixed, rows, gradient = self._normal_equations()
        self._factor = self._factorise(fixed, rows)
        self.x = self.x + self._solve(gradient[:, None])[:, 0]

    def marginal(self, key: int) -> FloatArray:
        """A variable's marginal covariance, from the normal equations of the last step."""
        if self._factor is None:
            self.iterate()
        c, w = self.column[key], self._width[key]
        unit = np.zeros((self.x.size, w))
        unit[c : c + w] = np.eye(w)
        return self._solve(unit)[c : c + w]

    def _factorise(self, fixed: FloatArray, rows: FloatArray) -> tuple:
        """The normal equations' Cholesky factors: the states in time order are a band (each
        row couples two consecutive states), the offsets its border
        (``fg_rfid._kernels.arrow_factor``): a window of 10 s factorises in a fraction of a
        millisecond, where a dense factorisation of its 400-odd variables takes tens.

        Raises:
            IndeterminateSystem: ``fixed + rows`` is not positive definite.
        """
        order, n_band, first = self._ordering()
        *factors, ok = _kernels.arrow_factor(fixed, rows, order, n_band, first)
        if not ok:
            self._scratch = np.zeros((0, 0))  # left half read
            raise IndeterminateSystem("the window's normal equations are not positive definite")
        return (*factors, order)

    def _solve(self, rhs: FloatArray) -> FloatArray:
        return _kernels.arrow_solve(*self._factor, np.ascontiguousarray(rhs))

    def _ordering(self) -> tuple[NDArray[np.int64], int, NDArray[np.int64]]:
        """The columns of the states in time order (track, then state, then position before
        velocity), then those of the offsets; how many the states take; and the first band
        position each state row couples with (the envelope, from the factors' keys: a row
        couples two consecutive states, the marginalised past the states it touched)."""
        if self._order is None:
            kind, index = self._kind, self._index
            columns = np.arange(kind.size)
            is_state = kind != _OFFSET
            band = columns[is_state][np.lexsort((columns[is_state], kind[is_state], index[is_state]))]
            band_index = index[band]
            states, at = np.unique(band_index, return_inverse=True)
            reach = np.array([self._reach.get(i, i) for i in states.tolist()], dtype=np.int64)
            # the earliest state still held at or after the one reached: an envelope never narrower
            first = np.searchsorted(band_index, reach[at], side="left").astype(np.int64)
            self._order = (np.concatenate([band, columns[~is_state]]), band.size, first)
        return self._order

    def _couple(self, keys: Sequence[int]) -> None:
        """Records that ``keys`` share a factor (or a marginal): the envelope of the band."""
        index = [self._rank[key][0] for key in keys if self._rank[key][1] != "c"]
        if index:
            earliest = min(index)
            for i in index:
                self._reach[i] = min(self._reach.get(i, i), earliest)

    # -- building --------------------------------------------------------------------

    def _insert(self, values: gtsam.Values) -> None:
        held = values.keys()  # held: iterating a temporary key container crashes
        keys = [key for key in held if key not in self.column]
        if not keys:
            return
        start = self.x.size
        parts = []
        for key in keys:
            kind = chr(gtsam.Symbol(key).chr())
            if kind == "c":
                value = np.array([values.atDouble(key)])
            elif kind == "v":
                value = np.asarray(values.atVector(key), dtype=float)
            else:
                value = np.asarray(values.atPoint2(key) if self.dim == 2 else values.atPoint3(key), dtype=float)
            symbol = gtsam.Symbol(key)
            self._rank[key] = (symbol.index(), kind)
            self.column[key] = start + sum(p.size for p in parts)
            self._width[key] = value.size
            parts.append(value)
        widths = [part.size for part in parts]
        self._index = np.concatenate([self._index, np.repeat([self._rank[key][0] for key in keys], widths)])
        self._kind = np.concatenate([self._kind, np.repeat([_KINDS[self._rank[key][1]] for key in keys], widths)])
        self.x = np.concatenate([self.x, *parts])
        self._lookup = self._order = None
        n = self.x.size
        if n > self._capacity.shape[0]:
            # room for about a lag's new variables: the quadratic grows without a copy a state
            grown = np.zeros((n + _SPARE, n + _SPARE))
            grown[:start, :start] = self._h
            self._capacity = grown
        self._h = self._capacity[:n, :n]
        self._q = np.concatenate([self._q, np.zeros(n - start)])

    def _add_rows(self, factor: IntervalFactor) -> None:
        rows, keys = factor.rows, factor.keys
        n_states = 4 if rows.n_dwells else 2
        self._couple(keys[:n_states])
        state_keys = np.array(keys[:n_states] + [-1] * (4 - n_states), dtype=np.int64)
        offset_keys = np.array(keys[n_states:] + [-1], dtype=np.int64)  # -1: no offset
        new = {"kind": rows.kind, "alpha": rows.alpha, "antenna": rows.antenna, "plane_sq": rows.plane_sq,
               "kappa": rows.kappa, "measured": rows.measured, "sigma": factor.sigma,
               "state_keys": np.broadcast_to(state_keys, (rows.size, 4)), "offset_keys": offset_keys[rows.offsets]}
        kernel = (rows.wrap_rad, factor.loss, factor.threshold)
        if self._kernel is not None and kernel != self._kernel:
            raise ValueError("the interval factors of one window need one wrap and one robust kernel")
        self._kernel = kernel
        for name in _ROW_ARRAYS:
            self._rows[name] = np.concatenate([self._rows[name], new[name]])
        states, offsets = self._row_columns
        self._row_columns = (np.concatenate([states, self._columns(new["state_keys"])]),
                             np.concatenate([offsets, self._columns(new["offset_keys"])]))

    def _columns(self, keys: NDArray[np.int64]) -> NDArray[np.int64]:
        """The columns of variables by key; -1 (no variable) stays -1."""
        if self._lookup is None:
            held = np.array(list(self.column), dtype=np.int64)
            order = np.argsort(held)
            self._lookup = held[order], np.array(list(self.column.values()), dtype=np.int64)[order]
        held, columns = self._lookup
        if held.size == 0:
            return np.full(keys.shape, -1, dtype=np.int64)
        at = np.minimum(np.searchsorted(held, keys), held.size - 1)
        return np.where(held[at] == keys, columns[at], -1)

    def _add_linear(self, factor: gtsam.NonlinearFactor) -> None:
        """A factor linear in the window's variables (GTSAM's motion factors and priors), as
        GTSAM linearises it: its quadratic enters once."""
        keys = list(factor.keys())
        self._couple(keys)
        values = gtsam.Values()
        cols: list[int] = []
        for key in keys:
            c, w = self.column[key], self._width[key]
            if chr(gtsam.Symbol(key).chr()) == "c":
                values.insert(key, float(self.x[c]))
            else:
                values.insert(key, self.x[c : c + w].copy())
            cols.extend(range(c, c + w))
        a, b = factor.linearize(values).jacobian()  # columns in the factor's key order
        # residual A (x' - x) - b: the quadratic 0.5 x'A'Ax - (A'(A x + b))'x
        x_local = self.x[cols]
        idx = np.ix_(cols, cols)
        self._h[idx] += a.T @ a
        self._q[cols] += a.T @ (a @ x_local + b)

    def _add_gradient(self, x: FloatArray, hessian: FloatArray, gradient: FloatArray, rows: Mapping[str, NDArray],
                      columns: tuple[NDArray[np.int64], NDArray[np.int64]]) -> None:
        """Adds the rows' ``J'J`` and ``-J'r`` at ``x`` (the variables in ``columns``)."""
        if rows["kind"].size == 0:
            return
        wrap, loss, threshold = self._kernel
        _kernels.interval_rows(x, rows["kind"], rows["alpha"], rows["antenna"], rows["plane_sq"], rows["kappa"],
                               rows["measured"], rows["sigma"], columns[0], columns[1], wrap, MIN_RANGE_M, loss,
                               threshold, _NO_ROWS, hessian, gradient)

    def _normal_equations(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The quadratic's Hessian, the rows' ``J'J`` (apart: only the band and the border of
        either are ever read), and the gradient ``q - H x - J'r``."""
        n = self.x.size
        if self._scratch.shape[0] < n:
            self._scratch = np.zeros(self._capacity.shape)
        rows_hessian = self._scratch[:n, :n]  # zero: the factorisation clears what it reads
        gradient = self._q - self._h @ self.x
        self._add_gradient(self.x, rows_hessian, gradient, self._rows, self._row_columns)
        return self._h, rows_hessian, gradient

    # -- marginalisation ---------------------------------------------------------------

    def _marginalise(self, leaving: list[int]) -> None:
        """Folds the rows that touch ``leaving`` into the quadratic at the current estimate and
        eliminates ``leaving`` from it (Schur complement).

        Raises:
            IndeterminateSystem: the leaving variables' block is not positive definite.
        """
        gone = np.array(leaving, dtype=np.int64)
        rows = self._rows
        fold = np.isin(rows["state_keys"], gone).any(axis=1) | np.isin(rows["offset_keys"], gone).any(axis=1)
        if fold.any():
            folded = {name: np.ascontiguousarray(array[fold]) for name, array in rows.items()}
            states, offsets = self._row_columns_of(folded)
            # the folded rows on the few columns they touch (a state's columns stay consecutive)
            touched = np.unique(np.concatenate([(states[states >= 0][:, None] + np.arange(self.dim)).ravel(),
                                                offsets[offsets >= 0]]))
            local = tuple(np.where(cols >= 0, np.searchsorted(touched, cols), -1) for cols in (states, offsets))
            x = self.x[touched]
            hessian = np.zeros((touched.size, touched.size))
            gradient = np.zeros(touched.size)
            self._add_gradient(x, hessian, gradient, folded, local)
            # 0.5 |r + J dx|^2 about x: hessian J'J, and q = J'J x - J'r
            self._h[np.ix_(touched, touched)] += hessian
            self._q[touched] += hessian @ x + gradient
            self._rows = {name: np.ascontiguousarray(array[~fold]) for name, array in rows.items()}
        m = np.concatenate([np.arange(self.column[k], self.column[k] + self._width[k]) for k in leaving])
        keep_mask = np.ones(self.x.size, dtype=bool)
        keep_mask[m] = False
        r = np.flatnonzero(keep_mask)
        # the leaving variables couple to few others (the state after them, the live offsets):
        # the Schur complement changes only their block
        linked = r[np.any(self._h[np.ix_(r, m)] != 0.0, axis=1)]
        h_mm, h_lm = self._h[np.ix_(m, m)], self._h[np.ix_(linked, m)]
        try:
            lower = _cholesky(h_mm)
        except LinAlgError as exc:
            raise IndeterminateSystem(str(exc)) from exc
        solved = _cho_solve(lower, np.column_stack([h_lm.T, self._q[m]]))
        columns = set(linked.tolist())
        self._couple([key for key, c in self.column.items() if c in columns])
        block = np.ix_(linked, linked)
        reduced = self._h[block] - h_lm @ solved[:, :-1]
        self._h[block] = 0.5 * (reduced + reduced.T)
        self._q[linked] -= h_lm @ solved[:, -1]
        # compacted in place: the storage beyond the kept block must be zero for the next variables
        n = self.x.size
        self._capacity[: r.size, : r.size] = self._h[np.ix_(r, r)]
        self._capacity[r.size : n, :n] = 0.0
        self._capacity[:n, r.size : n] = 0.0
        self._h = self._capacity[: r.size, : r.size]
        self._q = self._q[r]
        self.x = self.x[r]
        self._index, self._kind = self._index[r], self._kind[r]
        gone_keys = set(leaving)
        remaining = [key for key in sorted(self.column, key=self.column.__getitem__) if key not in gone_keys]
        self.column, at = {}, 0
        for key in remaining:
            self.column[key] = at
            at += self._width[key]
        for key in leaving:
            rank = self._rank.pop(key)
            del self._width[key], self._stamp[key]
            if rank[1] == "v":
                self._reach.pop(rank[0], None)
        self._lookup = self._order = None
        self._row_columns = self._row_columns_of(self._rows)
        self._factor = None

    def _row_columns_of(self, rows: Mapping[str, NDArray]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        return self._columns(rows["state_keys"]), self._columns(rows["offset_keys"])
