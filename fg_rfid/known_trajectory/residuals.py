"""The factors of the known-trajectory graph, every look in one evaluation, for the dense solver.

The model is the one of ``fg_rfid.known_trajectory.graph`` (its module docstring): a look is
the cells of one knot, a cell the circular mean of its reads' residuals, and each look is
downweighted as a whole by a robust kernel on its whitened norm. Evaluating the looks one
``gtsam.CustomFactor`` callback at a time cost some 8000 Python callbacks per tag, each of
which copies the graph's values (profiled on the robot drives: half the estimator's time).
Here one vectorised evaluation covers every read, and :func:`fg_rfid.dense_lm.solve` calls it
directly (no callback, no copy); :func:`fg_rfid.dense_lm.custom_factor` wraps the same object
for GTSAM.

Variables: the tag ``T(0)`` (a ``Point2``, or a ``Point3`` with a free height), the channel
offsets as one vector ``O(0)`` (one entry per channel) and, with multipath, the unit
multipath states as one vector ``U(0)`` (one entry per knot).

Robust looks: with ``e`` a look's whitened cell residuals and ``x = |e|``, the factor's
residual is ``f(x) / x * e``, where ``0.5 f(x)^2 = rho(x)`` is the kernel's loss (Huber:
``x^2 / 2`` inside the threshold ``c``, ``c x - c^2 / 2`` beyond; Cauchy:
``c^2 / 2 log(1 + x^2 / c^2)``), so its squared norm is the robust cost itself, as
``gtsam.noiseModel.Robust`` counts it, and its Jacobian is exact (the robust scale's derivative
included), as ``fg_rfid.factors.robust.robust_whiten`` does per residual.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fg_rfid.dense_lm import ValueReader
from fg_rfid.factors.gauss_markov import gauss_markov_residual, gauss_markov_sigmas
from fg_rfid.factors.static_phase import MIN_RANGE_M
from fg_rfid.known_trajectory.looks import Looks
from fg_rfid.known_trajectory.options import RobustKernel
from fg_rfid.signal import wrap_to_pi

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def robust_scale(norm: FloatArray, threshold: FloatArray, kernel: RobustKernel) -> tuple[FloatArray, FloatArray]:
    """``(s, ds/dx)`` of the robust scale ``s(x) = f(x) / x`` at each look's whitened norm ``x``
    (see the module docstring); ``s = 1`` where the loss is quadratic (a look the multipath
    state fits exactly has ``x = 0``)."""
    x = np.asarray(norm, dtype=float)
    c = np.broadcast_to(threshold, x.shape)
    s, ds = np.ones_like(x), np.zeros_like(x)
    if kernel is RobustKernel.NONE:
        return s, ds
    if kernel is RobustKernel.HUBER:
        on = x > c
        f = np.sqrt(2.0 * c[on] * x[on] - c[on] ** 2)
        df = c[on] / f
    else:
        z = (x / c) ** 2
        # Below this, s = sqrt(log1p(z) / z) = 1 - z / 4 + ..., so ds/dx = -x / (2 c^2).
        small = z < 1e-8
        s[small] = 1.0 - 0.25 * z[small]
        ds[small] = -0.5 * x[small] / c[small] ** 2
        on = ~small
        log1p = np.log1p(z[on])
        f = c[on] * np.sqrt(log1p)
        df = x[on] / (c[on] * (1.0 + z[on]) * np.sqrt(log1p))
    s[on] = f / x[on]
    ds[on] = (df - s[on]) / x[on]
    return s, ds


def robust_weight(norm: FloatArray, threshold: FloatArray, kernel: RobustKernel) -> FloatArray:
    """The kernel's IRLS weight ``rho'(x) / x`` at each look's whitened norm (``gtsam``'s
    ``mEstimator.weight``): 1 inside a Huber threshold, ``c / x`` beyond; ``1 / (1 + x^2 / c^2)``
    for Cauchy."""
    if kernel is RobustKernel.NONE:
        return np.ones_like(norm)
    if kernel is RobustKernel.HUBER:
        return np.where(norm > threshold, threshold / np.maximum(norm, 1e-300), 1.0)
    return 1.0 / (1.0 + (norm / threshold) ** 2)


@dataclass
class LookFactor:
    """Every look of one tag as one factor (a :class:`fg_rfid.dense_lm.NativeFactor`).

    Attributes:
        looks: the reads, grouped.
        tag_key, offsets_key, states_key: the variables (``states_key`` unused without multipath).
        dim: the tag's dimension, 2 or 3.
        multipath_rad: the multipath standard deviation ``m(s) = multipath_rad * u(s)``; 0 for none.
        cell_sigma: ``(C,)`` each cell's phase sigma.
        threshold: ``(J,)`` each look's robust threshold, in whitened units.
        kernel: the robust kernel.
    """

    looks: Looks
    tag_key: int
    offsets_key: int
    states_key: int
    dim: int
    multipath_rad: float
    cell_sigma: FloatArray
    threshold: FloatArray
    kernel: RobustKernel
    keys: list[int] = field(init=False)
    dims: list[int] = field(init=False)
    residual_dim: int = field(init=False)

    def __post_init__(self) -> None:
        n_channels = len(self.looks.channels)
        self.keys = [self.tag_key, self.offsets_key]
        self.dims = [self.dim, n_channels]
        if self.multipath_rad > 0:
            self.keys.append(self.states_key)
            self.dims.append(self.looks.n_looks)
        self.residual_dim = self.looks.n_cells

    def cell_residuals(self, values: ValueReader, jacobian: bool = False) -> tuple[FloatArray, FloatArray | None]:
        """``(r, J_tag)``: each cell's unwhitened residual (the circular mean of its reads'
        wrapped residuals) and, with ``jacobian``, its derivative by the tag ``(C, dim)``."""
        lk = self.looks
        p = values.point(self.tag_key, self.dim)
        p3 = p if self.dim == 3 else np.array([p[0], p[1], lk.tag_z_m])
        delta = p3[None, :] - lk.read_antenna_xyz
        distance = np.maximum(np.sqrt(np.einsum("ij,ij->i", delta, delta)), MIN_RANGE_M)
        z = np.exp(1j * (lk.read_phase - lk.read_wavenumber * distance))
        total = np.bincount(lk.read_cell, z.real, lk.n_cells) + 1j * np.bincount(lk.read_cell, z.imag, lk.n_cells)
        # The offset and the multipath state are constant within a cell: they rotate its mean.
        predicted = values.vector(self.offsets_key)[lk.cell_channel]
        if self.multipath_rad > 0:
            predicted = predicted + self.multipath_rad * values.vector(self.states_key)[lk.cell_look]
        r = wrap_to_pi(np.angle(total) - predicted)
        if not jacobian:
            return r, None
        # d angle(S) = sum_i Re(z_i / S) d r_i, with d r_i / d p = -k_i (p - a_i)' / d_i.
        weight = (z / total[lk.read_cell]).real * lk.read_wavenumber / distance
        j_tag = np.column_stack([-np.bincount(lk.read_cell, weight * delta[:, i], lk.n_cells) for i in range(self.dim)])
        return r, j_tag

    def look_norms(self, r: FloatArray) -> FloatArray:
        """``(J,)`` each look's whitened norm for the cell residuals ``r``."""
        e = r / self.cell_sigma
        return np.sqrt(np.bincount(self.looks.cell_look, e * e, self.looks.n_looks))

    def look_weights(self, values: ValueReader) -> FloatArray:
        """``(J,)`` each look's robust weight at ``values``."""
        r, _ = self.cell_residuals(values)
        return robust_weight(self.look_norms(r), self.threshold, self.kernel)

    def evaluate(self, values: ValueReader, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        lk = self.looks
        r, j_tag = self.cell_residuals(values, jacobian)
        e = r / self.cell_sigma
        norms = self.look_norms(r)
        scale, dscale = robust_scale(norms, self.threshold, self.kernel)
        out = scale[lk.cell_look] * e
        if not jacobian:
            return out, None
        assert j_tag is not None
        n_channels = len(lk.channels)
        cells = np.arange(lk.n_cells)
        whitened = np.zeros((lk.n_cells, sum(self.dims)))
        whitened[:, : self.dim] = j_tag / self.cell_sigma[:, None]
        whitened[cells, self.dim + lk.cell_channel] = -1.0 / self.cell_sigma
        if self.multipath_rad > 0:
            whitened[cells, self.dim + n_channels + lk.cell_look] = -self.multipath_rad / self.cell_sigma
        # d (s(x) e) = s de + e s'(x) (e' de) / x, look by look (s' = 0 near x = 0).
        per_norm = np.divide(dscale, norms, out=np.zeros_like(norms), where=norms > 0)
        gradient = np.add.reduceat(e[:, None] * whitened, lk.look_start[:-1], axis=0)
        out_jac = scale[lk.cell_look, None] * whitened
        out_jac += (e * per_norm[lk.cell_look])[:, None] * gradient[lk.cell_look]
        return out, out_jac


@dataclass
class MultipathPrior:
    """The stationary unit Gauss-Markov prior of every antenna port's chain of multipath states
    (``fg_rfid.factors.gauss_markov``) on the vector ``U(0)``; linear, so its whitened
    Jacobian ``A`` (``A'A = K^-1``, the prior's information) is built once."""

    looks: Looks
    states_key: int
    length_m: float
    keys: list[int] = field(init=False)
    dims: list[int] = field(init=False)
    residual_dim: int = field(init=False)
    whitened: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        lk = self.looks
        self.keys, self.dims, self.residual_dim = [self.states_key], [lk.n_looks], lk.n_looks
        self.whitened = np.zeros((lk.n_looks, lk.n_looks))
        row = 0
        for port in np.unique(lk.knot_port):
            knots = np.flatnonzero(lk.knot_port == port)
            knots = knots[np.argsort(lk.knot_s[knots])]
            decay = np.exp(-np.diff(lk.knot_s[knots]) / self.length_m)
            _, columns = gauss_markov_residual(np.zeros(knots.size), decay)
            chain = np.hstack(columns) / gauss_markov_sigmas(decay)[:, None]
            self.whitened[np.ix_(np.arange(row, row + knots.size), knots)] = chain
            row += knots.size

    def evaluate(self, values: ValueReader, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        return self.whitened @ values.vector(self.states_key), self.whitened if jacobian else None
