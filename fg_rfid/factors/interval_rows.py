"""Every row of one interval of the fixed-antenna tracker at once: the factor and its stacking.

The rows are the residuals of :mod:`fg_rfid.factors.interval` (phase, radial velocity, pair
link), computed by one compiled loop; the robust losses are those of
:mod:`fg_rfid.factors.robust`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache, cached_property
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from fg_rfid import _kernels
from fg_rfid.factors.robust import loss_code
from fg_rfid.factors.static_phase import MIN_RANGE_M

FloatArray = NDArray[np.float64]

_ROW_KINDS = np.array([_kernels.READ, _kernels.DWELL, _kernels.LINK], dtype=np.int64)


@dataclass(frozen=True)
class IntervalRows:
    """The constant part of every residual of one interval between two states, stacked: its
    reads' phases (:func:`interval_phase_residual`), its dwells' radial velocities
    (:func:`radial_velocity_residual`) and its pair links (:func:`pair_link_residual`), rows in
    that order. Made once per factor, as the per-row arrays of one compiled loop
    (``fg_rfid._kernels.interval_rows``): a linearisation costs a few microseconds, not the
    fifty array operations of numpy's per-call overhead. The reads' and dwells' rows do not
    depend on the runs (:meth:`of_reads`): made once per interval, they serve every
    factor of it (:meth:`with_runs`).

    Attributes:
        kind: ``READ``, ``DWELL`` or ``LINK`` (``fg_rfid._kernels``) of each row.
        alpha, antenna, plane_sq: a read's or dwell's fraction of the way from state a to
            state b, its antenna in the state's coordinates (rows, D), and
            ``(plane_z - antenna z)^2`` for D = 2 (zeros for D = 3); zeros for links.
        kappa: a read's ``4 pi / lambda``; zero for the other rows.
        measured: a read's phase, a dwell's radial velocity, a link's offset difference.
        offsets: a read's offset and a link's two (their indices among the factor's), -1
            where none.
    """

    dim: int
    n_reads: int
    n_dwells: int
    n_offsets: int
    kind: NDArray[np.int64]
    alpha: FloatArray
    antenna: FloatArray
    plane_sq: FloatArray
    kappa: FloatArray
    measured: FloatArray
    offsets: NDArray[np.int64]  # (rows, 2)
    wrap_rad: float

    @classmethod
    def build(
        cls,
        dim: int,
        alpha: FloatArray,
        antenna_xyz: FloatArray,
        plane_z_m: float,
        kappa: FloatArray,
        phase_rad: FloatArray,
        offset_index: NDArray[np.int64],
        n_offsets: int,
        dwell_alpha: FloatArray,
        dwell_xyz: FloatArray,
        rate_m_s: FloatArray,
        link_a: NDArray[np.int64],
        link_b: NDArray[np.int64],
        link_target_rad: FloatArray,
        wrap_rad: float = 2.0 * np.pi,
    ) -> IntervalRows:
        """The arguments of the three residuals (see them), for states of dimension ``dim``."""
        return cls.of_reads(dim, alpha, antenna_xyz, plane_z_m, kappa, phase_rad, dwell_alpha, dwell_xyz, rate_m_s,
                            wrap_rad).with_runs(offset_index, n_offsets, link_a, link_b, link_target_rad)

    @classmethod
    def of_reads(
        cls,
        dim: int,
        alpha: FloatArray,
        antenna_xyz: FloatArray,
        plane_z_m: float,
        kappa: FloatArray,
        phase_rad: FloatArray,
        dwell_alpha: FloatArray,
        dwell_xyz: FloatArray,
        rate_m_s: FloatArray,
        wrap_rad: float = 2.0 * np.pi,
    ) -> IntervalRows:
        """The rows of an interval's reads and dwells, without their offsets (see
        :meth:`with_runs`)."""
        n, b = alpha.size, dwell_alpha.size
        xyz = np.concatenate([antenna_xyz, dwell_xyz]).reshape(-1, 3)
        return cls(
            dim=dim, n_reads=n, n_dwells=b, n_offsets=0, kind=np.repeat(_ROW_KINDS[:2], (n, b)),
            alpha=np.concatenate([alpha, dwell_alpha]), antenna=np.ascontiguousarray(xyz[:, :dim]),
            plane_sq=(plane_z_m - xyz[:, 2]) ** 2 if dim == 2 else np.zeros(n + b),
            kappa=np.concatenate([kappa, np.zeros(b)]), measured=np.concatenate([phase_rad, rate_m_s], dtype=np.float64),
            offsets=np.full((n + b, 2), -1, dtype=np.int64), wrap_rad=float(wrap_rad),
        )

    def with_runs(self, offset_index: NDArray[np.int64], n_offsets: int, link_a: NDArray[np.int64],
                  link_b: NDArray[np.int64], link_target_rad: FloatArray) -> IntervalRows:
        """These reads' and dwells' rows with the reads' offsets (``offset_index`` among
        ``n_offsets``) and pair links after them."""
        ends, n_links = self.n_reads + self.n_dwells, link_a.size
        if self.size != ends:
            raise ValueError("with_runs needs the rows of reads and dwells alone (IntervalRows.of_reads)")
        offsets = np.full((ends + n_links, 2), -1, dtype=np.int64)
        offsets[: self.n_reads, 0] = offset_index
        kind, alpha, antenna, plane_sq, kappa, measured = (
            self.kind, self.alpha, self.antenna, self.plane_sq, self.kappa, self.measured)
        if n_links:
            offsets[ends:, 0], offsets[ends:, 1] = link_a, link_b
            none = np.zeros(n_links)
            kind = np.concatenate([kind, np.full(n_links, _kernels.LINK)])
            alpha, plane_sq, kappa = (np.concatenate([a, none]) for a in (alpha, plane_sq, kappa))
            antenna = np.concatenate([antenna, np.zeros((n_links, self.dim))])
            measured = np.concatenate([measured, link_target_rad], dtype=np.float64)
        return IntervalRows(self.dim, self.n_reads, self.n_dwells, int(n_offsets), kind, alpha, antenna, plane_sq,
                            kappa, measured, offsets, self.wrap_rad)

    @property
    def size(self) -> int:
        """Rows: reads, dwells, links."""
        return self.kind.size

    @property
    def columns(self) -> int:
        """The variables' dimension: ``p_a``, ``p_b``, ``v_a``, ``v_b`` (with dwells only), the
        offsets: the Jacobian's columns, in this order."""
        return (4 if self.n_dwells else 2) * self.dim + self.n_offsets

    def state_columns(self, p_a: int, p_b: int, v_a: int = -1, v_b: int = -1) -> NDArray[np.int64]:
        """Every row's first columns of ``p_a, p_b, v_a, v_b`` in a vector of variables."""
        out = np.empty((self.size, 4), dtype=np.int64)
        out[:] = (p_a, p_b, v_a, v_b)
        return out

    def offset_columns(self, columns: NDArray[np.int64]) -> NDArray[np.int64]:
        """Every row's offset columns in a vector of variables, ``columns[i]`` that of offset ``i``
        (-1 where the row has none)."""
        return np.where(self.offsets >= 0, np.asarray(columns, dtype=np.int64)[self.offsets], -1)

    @cached_property
    def local_columns(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """:meth:`state_columns` and :meth:`offset_columns` in the order of :attr:`columns`."""
        d = self.dim
        dwells = self.n_dwells > 0
        states = self.state_columns(0, d, 2 * d if dwells else -1, 3 * d if dwells else -1)
        offsets = self.offsets + (4 if dwells else 2) * d
        offsets[self.offsets < 0] = -1
        return states, offsets


_NO_ROWS = np.zeros((0, 0))
_NOTHING = np.zeros(0)

_NO_VELOCITY = {2: np.zeros(2), 3: np.zeros(3)}


def interval_rows_residual(
    rows: IntervalRows,
    p_a: FloatArray,
    p_b: FloatArray,
    offsets_rad: FloatArray,
    v_a: FloatArray | None = None,
    v_b: FloatArray | None = None,
    jacobians: bool = True,
) -> tuple[FloatArray, list[FloatArray | None] | None]:
    """Every residual of an interval: :func:`interval_phase_residual`,
    :func:`radial_velocity_residual` (when it has dwells; they need ``v_a``, ``v_b``) and
    :func:`pair_link_residual`, stacked.

    Returns:
        ``(r, [J_pa, J_pb, J_va, J_vb, J_offsets])``: (rows,), (rows, D) each (``J_va``, ``J_vb``
        are ``None`` without dwells), (rows, m); ``(r, None)`` with ``jacobians=False``.
    """
    parts = [p_a, p_b] + ([v_a, v_b] if rows.n_dwells else []) + [offsets_rad]
    x = np.concatenate([np.asarray(part, dtype=np.float64).ravel() for part in parts])
    jac = np.zeros((rows.size, x.size)) if jacobians else _NO_ROWS
    states, offsets = rows.local_columns
    r = _kernels.interval_rows(x, rows.kind, rows.alpha, rows.antenna, rows.plane_sq, rows.kappa, rows.measured,
                               _NOTHING, states, offsets, rows.wrap_rad, MIN_RANGE_M, _kernels.GAUSSIAN, 1.0, jac,
                               _NO_ROWS, _NOTHING)
    if not jacobians:
        return r, None
    d = rows.dim
    if not rows.n_dwells:
        return r, [jac[:, :d], jac[:, d : 2 * d], None, None, jac[:, 2 * d :]]
    return r, [jac[:, :d], jac[:, d : 2 * d], jac[:, 2 * d : 3 * d], jac[:, 3 * d : 4 * d], jac[:, 4 * d :]]


class IntervalFactor:
    """Every row of one interval (:class:`IntervalRows`) as one factor, whitened by ``sigma``,
    each read and link weighed on its own against multipath (``gtsam.noiseModel.Robust`` on the
    factor would weigh the interval as a whole), the dwells' radial velocities Gaussian: they
    are what recovers a sharp turn.

    The robust kernel enters as ``gtsam.noiseModel.Robust`` applies it, by the IRLS weight
    ``w(e)`` of each standardised residual ``e = r / sigma``: the row ``sqrt(w) e``, with the
    weight held constant in the Jacobian, ``sqrt(w) / sigma dr``. Not :func:`robust_whiten` (the
    exact robust cost): with wrapped phase its flatter curvature for large residuals makes
    Gauss-Newton step past the basin of a quarter wavelength; measured on the simulated paths
    it loses the track several times as often.

    Keys, in the order of the Jacobian's columns (:attr:`IntervalRows.columns`): ``p_a``,
    ``p_b``, ``v_a``, ``v_b`` (only with dwells), then the offsets of the rows.
    :meth:`custom_factor` is the factor for GTSAM; :class:`StackedIntervals` evaluates many
    at once for a dense solver.
    """

    def __init__(self, rows: IntervalRows, keys: Sequence[int], sigma: FloatArray, loss: str = "huber",
                 threshold: float = 2.5):
        if len(keys) != (4 if rows.n_dwells else 2) + rows.n_offsets:
            raise ValueError("an interval factor needs keys p_a, p_b, (v_a, v_b,) and one per offset")
        self.rows = rows
        self.keys = list(keys)
        self.sigma = np.ascontiguousarray(sigma, dtype=np.float64)
        self.loss, self.threshold = loss_code(loss), float(threshold)

    def evaluate(self, x: FloatArray, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        """``(r, J)``: the whitened rows at ``x``, the variables stacked in the keys' order, and,
        with ``jacobian``, their Jacobian (rows, x.size)."""
        rows = self.rows
        jac = np.zeros((rows.size, x.size)) if jacobian else _NO_ROWS
        states, offsets = rows.local_columns
        r = _kernels.interval_rows(x, rows.kind, rows.alpha, rows.antenna, rows.plane_sq, rows.kappa, rows.measured,
                                   self.sigma, states, offsets, rows.wrap_rad, MIN_RANGE_M, self.loss, self.threshold,
                                   jac, _NO_ROWS, _NOTHING)
        return r, jac if jacobian else None

    def read_residuals(self, p_a: FloatArray, p_b: FloatArray, offsets_rad: FloatArray) -> FloatArray:
        """The raw phase residuals of the factor's reads (its first rows) for the states ``p_a``,
        ``p_b`` and the factor's offsets: :func:`interval_phase_residual`'s."""
        rows = self.rows
        velocities = [_NO_VELOCITY[rows.dim]] * 2 if rows.n_dwells else []
        x = np.concatenate([p_a, p_b, *velocities, offsets_rad])
        states, offsets = rows.local_columns
        r = _kernels.interval_rows(x, rows.kind, rows.alpha, rows.antenna, rows.plane_sq, rows.kappa, rows.measured,
                                   _NOTHING, states, offsets, rows.wrap_rad, MIN_RANGE_M, _kernels.GAUSSIAN, 1.0,
                                   _NO_ROWS, _NO_ROWS, _NOTHING)
        return r[: rows.n_reads]

    def custom_factor(self) -> gtsam.CustomFactor:
        """The factor for GTSAM. It remembers its last evaluation: iSAM2 relinearises every
        factor at once now and then (its batch step), most at the point they were last
        linearised at, and Levenberg-Marquardt evaluates the error where it then linearises."""
        rows, keys = self.rows, self.keys
        d, dwells = rows.dim, rows.n_dwells > 0
        blocks = _key_blocks(d, dwells, rows.n_offsets)
        at_position = gtsam.Values.atPoint2 if d == 2 else gtsam.Values.atPoint3
        at_double, at_vector = gtsam.Values.atDouble, gtsam.Values.atVector
        state_keys = keys[:4] if dwells else keys[:2]
        offset_keys = keys[len(state_keys):]
        last: list[Any] = [b"", None, None]  # (inputs, whitened, Jacobian blocks)

        def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> FloatArray:
            states = [at_position(values, keys[0]), at_position(values, keys[1])]
            if dwells:
                states += [at_vector(values, keys[2]), at_vector(values, keys[3])]
            x = np.concatenate([*states, [at_double(values, key) for key in offset_keys]])
            inputs = x.tobytes()
            if inputs == last[0] and (jacobians is None or last[2] is not None):
                whitened, split = last[1], last[2]
            else:
                whitened, jac = self.evaluate(x, jacobians is not None)
                split = None if jac is None else [jac[:, cols] for cols in blocks]
                last[:] = inputs, whitened, split
            if jacobians is not None:
                for i, block in enumerate(split):
                    jacobians[i] = block
            return whitened

        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(rows.size), keys, error)


@cache
def _key_blocks(dim: int, dwells: bool, n_offsets: int) -> list[slice]:
    """The Jacobian columns of each key of an :class:`IntervalFactor`."""
    bounds = np.cumsum([0] + [dim] * (4 if dwells else 2) + [1] * n_offsets)
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


class StackedIntervals:
    """Many :class:`IntervalFactor` on one vector of variables, for a dense solver: their error
    and their normal equations in one compiled loop over all their rows.

    Args:
        factors: the factors (one wrap and one robust kernel); none: no rows.
        column: each key's first column in the vector.
        dim: the states' dimension.
    """

    def __init__(self, factors: Sequence[IntervalFactor], column: Mapping[int, int], dim: int = 2):
        kinds, alpha, antenna, plane_sq, kappa, measured, sigma, states, offsets = (
            [np.zeros(0, dtype=np.int64)], [_NOTHING], [np.zeros((0, dim))], [_NOTHING], [_NOTHING], [_NOTHING],
            [_NOTHING], [np.zeros((0, 4), dtype=np.int64)], [np.zeros((0, 2), dtype=np.int64)])
        for f in factors:
            rows, keys = f.rows, f.keys
            dwells = rows.n_dwells > 0
            cols = [column[key] for key in keys]
            n_states = 4 if dwells else 2
            states.append(rows.state_columns(*cols[:2], *(cols[2:4] if dwells else (-1, -1))))
            offsets.append(rows.offset_columns(np.array(cols[n_states:], dtype=np.int64)))
            kinds.append(rows.kind)
            alpha.append(rows.alpha)
            antenna.append(rows.antenna)
            plane_sq.append(rows.plane_sq)
            kappa.append(rows.kappa)
            measured.append(rows.measured)
            sigma.append(f.sigma)
        first = factors[0] if factors else None
        self.dim = dim
        self.wrap_rad = first.rows.wrap_rad if first else 2.0 * np.pi
        self.loss, self.threshold = (first.loss, first.threshold) if first else (_kernels.GAUSSIAN, 1.0)
        if any((f.rows.wrap_rad, f.loss, f.threshold) != (self.wrap_rad, self.loss, self.threshold) for f in factors):
            raise ValueError("stacked interval factors need one wrap and one robust kernel")
        self.kind = np.concatenate(kinds)
        self.alpha = np.concatenate(alpha)
        self.antenna = np.ascontiguousarray(np.concatenate(antenna))
        self.plane_sq = np.concatenate(plane_sq)
        self.kappa = np.concatenate(kappa)
        self.measured = np.concatenate(measured)
        self.sigma = np.concatenate(sigma)
        self.states = np.ascontiguousarray(np.concatenate(states))
        self.offsets = np.ascontiguousarray(np.concatenate(offsets))

    def residual(self, x: FloatArray, hessian: FloatArray | None = None, gradient: FloatArray | None = None,
                 raw: bool = False) -> FloatArray:
        """The whitened rows at ``x``; with ``hessian`` (n, n) and ``gradient`` (n,), adds the
        rows' ``J'J`` and ``-J'r`` to them. ``raw``: the residuals themselves, unwhitened."""
        sigma, loss = (_NOTHING, _kernels.GAUSSIAN) if raw else (self.sigma, self.loss)
        return _kernels.interval_rows(x, self.kind, self.alpha, self.antenna, self.plane_sq, self.kappa,
                                      self.measured, sigma, self.states, self.offsets, self.wrap_rad,
                                      MIN_RANGE_M, loss, self.threshold, _NO_ROWS,
                                      _NO_ROWS if hessian is None else hessian,
                                      _NOTHING if gradient is None else gradient)
