"""Custom factors of fg_rfid: pure residual functions with their Jacobians, and GTSAM wrappers.

Conventions (written once, for every factor here):

- A residual function is pure: ``residual(x_1, ..., x_K, data) -> (r, [J_1, ..., J_K])`` with
  ``r`` of shape ``(m,)`` and ``J_k = d r / d x_k`` of shape ``(m, dim_k)``, always 2-D, even
  when ``dim_k`` is 1. ``m`` is the number of measurements the factor batches: GTSAM calls a
  Python factor once per linearisation, so one factor holds many reads and returns them as one
  vector (see the note on speed below).
- Variables: a tag position is a ``gtsam.Point2`` or ``gtsam.Point3`` (plain vectors: the
  tangent space is the ambient one, so ``J`` is the ordinary derivative); every scalar (a phase
  offset, a multipath phase state) is a ``double`` in ``gtsam.Values`` (``insert(key, 0.5)``,
  ``atDouble(key)``), of dimension 1.
- A residual is ``measured - predicted``. Phase residuals are wrapped into ``[-pi, pi)``
  (:func:`fg_rfid.signal.wrap_to_pi`), so reads never need unwrapping; wrapping adds a
  multiple of ``2 pi`` that is locally constant, so its Jacobian is the unwrapped one, and it
  is exact everywhere except on the seam at ``+-pi``, where a robust noise model keeps the
  jump harmless.
- The phase model is the one of CONTRACT.md section 1, round trip::

      phase_i = k_i * ||p - a_i|| + sum_k c_ik * t_k   (mod 2 pi),   k_i = 4 pi / lambda_i

  with ``p`` the tag, ``a_i`` the antenna phase centre at read ``i`` and ``t_k`` scalar phase
  terms (the offset of the read's antenna port and carrier frequency, a multipath state, ...)
  entering with known coefficients ``c_ik``. For a ``Point2`` tag the tag's height is a fixed
  number carried by the data (``PhaseReads.tag_z_m``).

Speed: a ``gtsam.CustomFactor`` calls back into Python, and each call costs tens of
microseconds whatever its size, so residuals are vectorised over a batch of reads (a few
hundred factors per problem, not one per read). Every callback fills each ``H[i]`` it is given
with a 2-D ``(m, dim_i)`` array and returns a 1-D array: anything else crashes GTSAM.

Robustness: ``gtsam.noiseModel.Robust`` applies its m-estimator to the *whole* whitened
vector of a factor (one weight per factor, the "block" reweighting), not to each entry. A
factor therefore batches reads that should be accepted or rejected together: the known-trajectory
estimator's factor is a *look*, the reads one antenna port took at one place along the path,
on every channel, which share one multipath error.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from fg_rfid.signal import wrap_centred, wrap_to_pi

FloatArray = NDArray[np.float64]

#: Distances below this (metres) are treated as this, so the range Jacobian stays finite when
#: an antenna passes through the tag estimate.
MIN_RANGE_M = 1e-6


@dataclass(frozen=True)
class PhaseReads:
    """A batch of phase reads taken from known antenna positions.

    Attributes:
        phase_rad: measured phase of each read, any wrap (only ``exp(j phase)`` matters).
        wavenumber_rad_m: round-trip wavenumber ``4 pi / lambda`` of each read's carrier.
        antenna_xyz: antenna phase centre ``(n, 3)`` at each read's time.
        tag_z_m: height of the tag, used when the tag variable is a ``Point2``.
    """

    phase_rad: FloatArray
    wavenumber_rad_m: FloatArray
    antenna_xyz: FloatArray
    tag_z_m: float = 0.0

    def __post_init__(self) -> None:
        n = np.shape(self.phase_rad)[0]
        if np.shape(self.wavenumber_rad_m) != (n,) or np.shape(self.antenna_xyz) != (n, 3):
            raise ValueError("PhaseReads needs phase (n,), wavenumber (n,) and antenna_xyz (n, 3)")

    def __len__(self) -> int:
        return int(np.shape(self.phase_rad)[0])


def _tag_xyz(tag: ArrayLike, reads: PhaseReads) -> tuple[FloatArray, int]:
    p = np.asarray(tag, dtype=float).ravel()
    if p.size == 2:
        return np.array([p[0], p[1], reads.tag_z_m]), 2
    if p.size == 3:
        return p, 3
    raise ValueError(f"a tag is a Point2 or a Point3, not a vector of {p.size}")


def phase_residual(
    tag: ArrayLike,
    phase_terms: Sequence[float],
    coefficients: Sequence[ArrayLike],
    reads: PhaseReads,
) -> tuple[FloatArray, list[FloatArray]]:
    """Wrapped phase residual ``wrap(phase - k ||p - a|| - sum_k c_k t_k)`` of a batch of reads.

    Args:
        tag: tag position, ``(2,)`` (height ``reads.tag_z_m``) or ``(3,)``.
        phase_terms: the scalar phase terms ``t_k`` (offsets, multipath states) in radians.
        coefficients: for each term, its coefficient ``c_k``: a number, or one per read.
        reads: the batch.

    Returns:
        ``(r, [J_tag, J_t1, ...])``: ``r`` ``(n,)``; ``J_tag`` ``(n, 2|3)``; ``J_tk`` ``(n, 1)``.
    """
    p, dim = _tag_xyz(tag, reads)
    n = len(reads)
    if len(coefficients) != len(phase_terms):
        raise ValueError("phase_residual needs one coefficient per phase term")
    delta = p - reads.antenna_xyz  # (n, 3)
    distance = np.maximum(np.sqrt((delta * delta).sum(axis=1)), MIN_RANGE_M)
    predicted = reads.wavenumber_rad_m * distance
    term_jacobians = []
    for ck, tk in zip(coefficients, phase_terms):
        ck = np.asarray(ck, dtype=float)
        predicted = predicted + ck * float(tk)
        term_jacobians.append(-ck.reshape(n, 1) if ck.ndim else np.full((n, 1), -float(ck)))
    r = wrap_to_pi(reads.phase_rad - predicted)
    # d||p - a|| / dp = (p - a)^T / ||p - a||, and r = phase - k ||p - a|| - ...
    j_tag = -(reads.wavenumber_rad_m / distance)[:, None] * delta[:, :dim]
    return r, [j_tag, *term_jacobians]


def cell_phase_residual(
    tag: ArrayLike,
    phase_terms: Sequence[float],
    coefficients: Sequence[ArrayLike],
    reads: PhaseReads,
    cell: NDArray[np.int64],
) -> tuple[FloatArray, list[FloatArray]]:
    """Circular mean, over each cell of reads, of the read residuals of :func:`phase_residual`.

    Reads that repeat one measurement (one channel, one place) form a cell; the cell's residual
    ``angle(sum_i exp(j r_i))`` uses every read against its own antenna position, stays right
    when the reads' residuals straddle the wrap seam, and weighs as one measurement. Its exact
    derivative is ``sum_i Re(exp(j r_i) / S) dr_i`` with ``S = sum_i exp(j r_i)``.

    Args:
        tag, phase_terms, coefficients, reads: as :func:`phase_residual`.
        cell: cell index ``0 .. C-1`` of each read; every cell must hold a read.

    Returns:
        ``(r, [J_tag, J_t1, ...])`` with ``r`` ``(C,)`` and each ``J`` ``(C, dim)``.
    """
    r, jacobians = phase_residual(tag, phase_terms, coefficients, reads)
    n_cells = int(cell.max()) + 1
    z = np.exp(1j * r)
    total = np.bincount(cell, z.real, n_cells) + 1j * np.bincount(cell, z.imag, n_cells)
    averaging = np.zeros((n_cells, r.size))
    averaging[cell, np.arange(r.size)] = (z / total[cell]).real
    stacked = averaging @ np.hstack(jacobians)
    split = np.cumsum([jac.shape[1] for jac in jacobians])[:-1]
    return np.angle(total), np.hsplit(stacked, split)


def gauss_markov_residual(states: ArrayLike, decay: ArrayLike) -> tuple[FloatArray, list[FloatArray]]:
    """Residual of a unit-variance first-order Gauss-Markov chain (a sampled Ornstein-Uhlenbeck).

    ``r_0 = u_0`` and ``r_j = u_j - a_j u_{j-1}``; with noise sigmas ``1`` and
    ``sqrt(1 - a_j^2)`` this is the stationary prior ``cov(u_i, u_j) = exp(-|s_i - s_j| / l)``
    for ``a_j = exp(-(s_j - s_{j-1}) / l)``.

    Args:
        states: ``u_0 .. u_{J-1}``.
        decay: ``a_1 .. a_{J-1}`` in ``[0, 1)``.

    Returns:
        ``(r, [J_0, ..., J_{J-1}])``: ``r`` ``(J,)`` and one ``(J, 1)`` Jacobian per state.
    """
    u = np.asarray(states, dtype=float).ravel()
    a = np.asarray(decay, dtype=float).ravel()
    if a.size != u.size - 1:
        raise ValueError("a Gauss-Markov chain of J states needs J - 1 decay factors")
    r = u.copy()
    r[1:] -= a * u[:-1]
    jacobians = []
    for j in range(u.size):
        column = np.zeros((u.size, 1))
        column[j, 0] = 1.0
        if j + 1 < u.size:
            column[j + 1, 0] = -a[j]
        jacobians.append(column)
    return r, jacobians


def gauss_markov_sigmas(decay: ArrayLike) -> FloatArray:
    """Noise sigmas that make :func:`gauss_markov_residual` the stationary unit-variance prior."""
    a = np.asarray(decay, dtype=float).ravel()
    return np.concatenate([[1.0], np.sqrt(np.maximum(1.0 - a * a, 1e-12))])


# -- GTSAM wrappers -----------------------------------------------------------------------------


def _read_tag(values: gtsam.Values, key: int, dim: int) -> FloatArray:
    return values.atPoint2(key) if dim == 2 else values.atPoint3(key)


def make_phase_factor(
    tag_key: int,
    term_keys: Sequence[int],
    reads: PhaseReads,
    noise: gtsam.noiseModel.Base,
    coefficients: Sequence[ArrayLike] | None = None,
    tag_dim: int = 2,
    cell: ArrayLike | None = None,
) -> gtsam.CustomFactor:
    """A factor on ``[tag_key, *term_keys]`` whose error is :func:`phase_residual`, or
    :func:`cell_phase_residual` when ``cell`` is given.

    Args:
        tag_key: key of the tag's ``Point2`` (``tag_dim=2``) or ``Point3`` (``tag_dim=3``).
        term_keys: keys of the scalar phase terms (``double``), in the order of ``coefficients``.
        reads: the batch of reads.
        noise: a noise model of dimension ``len(reads)``, or the number of cells (typically
            ``Robust`` over a ``Diagonal``).
        coefficients: one coefficient (number or per read) for each term; all 1 when omitted.
        tag_dim: 2 or 3.
        cell: cell index of each read, to average the reads of each cell.
    """
    if tag_dim not in (2, 3):
        raise ValueError("tag_dim must be 2 or 3")
    coeffs = [1.0] * len(term_keys) if coefficients is None else list(coefficients)
    keys = [tag_key, *term_keys]
    cells = None if cell is None else np.asarray(cell, dtype=np.int64)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        tag = _read_tag(values, keys[0], tag_dim)
        terms = [values.atDouble(k) for k in keys[1:]]
        if cells is None:
            r, jacobians = phase_residual(tag, terms, coeffs, reads)
        else:
            r, jacobians = cell_phase_residual(tag, terms, coeffs, reads, cells)
        if H is not None:
            for i, jac in enumerate(jacobians):
                H[i] = jac
        return r

    return gtsam.CustomFactor(noise, keys, error)


def make_gauss_markov_factor(
    state_keys: Sequence[int], decay: ArrayLike, sigma: float = 1.0
) -> gtsam.CustomFactor:
    """The stationary Gauss-Markov prior of :func:`gauss_markov_residual` on ``state_keys``.

    ``sigma`` scales the process (its stationary standard deviation, in the states' unit).
    """
    keys = list(state_keys)
    a = np.asarray(decay, dtype=float).ravel()
    noise = gtsam.noiseModel.Diagonal.Sigmas(sigma * gauss_markov_sigmas(a))

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        r, jacobians = gauss_markov_residual([values.atDouble(k) for k in keys], a)
        if H is not None:
            for i, jac in enumerate(jacobians):
                H[i] = jac
        return r

    return gtsam.CustomFactor(noise, keys, error)


# -- Handheld reader: reads taken on an arc around the user ------------------------------------
#
# Conventions of the handheld residuals below, in addition to the module's. A user pose is a
# gtsam.Pose2 X = (c, theta): c the centre of the arc the device sweeps (the user's position),
# theta the facing direction from +x, counter-clockwise. Jacobians with respect to a Pose2 are
# in GTSAM's local (right-multiplied) tangent space,
#
#     X (+) xi = X * Expmap(xi),   xi = (dx, dy, dtheta),
#
# so to first order c' = c + R(theta) [dx, dy]^T and theta' = theta + dtheta; a Pose2 Jacobian
# is (n, 3) with columns d r / d xi. Scalars (the arc radius, the RSSI level) and a segment's
# nuisance terms (phase offsets, wobble, heading error) are gtsam vectors (Vector1, VectorK).
#
# Read i of a SCAN, TURN or MOVE puts the device at
#
#     P_i = c_i + a [cos psi_i, sin psi_i],   psi_i = theta_a + rot_i + V(t_i) v   (paper eq. 19)
#
# with rot_i the IMU yaw at the read minus the yaw at which pose a's facing was taken, and
# V(t_i) v the IMU's slow heading error since then (a spline with coefficients v). In a SCAN or
# TURN c_i = c_a; in a MOVE the centre walks from pose a to pose b, c_i = (1 - f_i) c_a + f_i c_b,
# f_i the part of the step done at the read (eq. 30 generalised to every read). The residual
# is the contract's phase model,
#
#     r_i = phi_i - k_i (|T - P_i| + B(t_i) w) - o_run(i),   k_i = 4 pi / lambda_i,
#
# with |T - P_i| in 3-D for a Point3 target (its height relative to the device's plane), o the
# offset of the read's unwrapped run (one channel, no gap that unwrapping cannot bridge) and
# B(t_i) w a smooth perturbation of the range (the hand's wobble, a walk that is not the assumed
# smooth start and stop), a spline under a zero-mean prior. Unlike make_phase_factor's block
# reweighting, these factors apply the robust loss to every read (robust_whiten): one factor
# holds a whole SCAN, whose reads must be accepted or rejected one by one.

import math  # noqa: E402  (appended section: the module's head belongs to another part)
from functools import cached_property  # noqa: E402
from typing import Any  # noqa: E402

from fg_rfid import _kernels  # noqa: E402
from fg_rfid.dense_lm import custom_factor  # noqa: E402


@dataclass(frozen=True)
class ArcReads:
    """Reads that one handheld phase factor explains, as flat arrays (n,).

    Attributes:
        phase_rad: unwrapped phase, comparable within one run.
        wavenumber: ``4 pi / lambda`` of each read's carrier, rad/m.
        rot_rad: device heading relative to the anchor pose's facing.
        run: index of each read's offset among the factor's offset keys (0 .. m-1).
        sigma_rad: one-sigma noise of each phase residual (phase noise, IMU noise, multipath).
        fraction: for a MOVE, the part of the step done at each read (0 at pose a, 1 at pose b);
            ``None`` for a SCAN or TURN (the centre stays at pose a).
        basis: (n, K) basis of the human wobble of the device's range, ``delta d_i = basis_i . w``
            with ``w`` a K-vector variable; ``None`` when the factor models no wobble.
        heading_basis: (n, L) basis of the IMU's slow heading error during the segment,
            ``delta psi_i = heading_basis_i . v``; ``None`` when it is not modelled.
    """

    phase_rad: np.ndarray
    wavenumber: np.ndarray
    rot_rad: np.ndarray
    run: np.ndarray
    sigma_rad: np.ndarray
    fraction: np.ndarray | None = None
    basis: np.ndarray | None = None
    heading_basis: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.phase_rad.size)

    @property
    def n_runs(self) -> int:
        return int(self.run.max()) + 1 if self.run.size else 0

    @cached_property
    def offset_jacobian(self) -> np.ndarray:
        """``d r / d o`` (n, runs): -1 where a read belongs to a run; constant, so kept."""
        jac = np.zeros((len(self), self.n_runs))
        jac[np.arange(len(self)), self.run] = -1.0
        return jac

    @cached_property
    def wobble_jacobian(self) -> np.ndarray | None:
        """``d r / d w = -k_i B_i`` (n, K); constant, so kept."""
        return None if self.basis is None else -self.wavenumber[:, None] * self.basis


@dataclass
class ArcPhaseJacobians:
    """Jacobians of :func:`arc_phase_residual`, each (n, variable dimension)."""

    pose_a: np.ndarray
    pose_b: np.ndarray | None
    radius: np.ndarray
    target: np.ndarray
    offsets: np.ndarray
    wobble: np.ndarray | None = None
    heading_wobble: np.ndarray | None = None


def arc_device_positions(pose_a: np.ndarray, radius_m: float, reads: ArcReads,
                         pose_b: np.ndarray | None = None, heading_wobble: np.ndarray | None = None) -> np.ndarray:
    """Device positions ``P_i`` (n, 2) of the reads (eq. 19, moving centre for a MOVE)."""
    psi = pose_a[2] + reads.rot_rad
    if reads.heading_basis is not None and heading_wobble is not None:
        psi = psi + reads.heading_basis @ heading_wobble
    px = pose_a[0] + radius_m * np.cos(psi)
    py = pose_a[1] + radius_m * np.sin(psi)
    if pose_b is not None and reads.fraction is not None:
        px = px + reads.fraction * (pose_b[0] - pose_a[0])
        py = py + reads.fraction * (pose_b[1] - pose_a[1])
    return np.column_stack([px, py])


def arc_phase_residual(pose_a: np.ndarray, radius_m: float, target: np.ndarray, offsets: np.ndarray,
                       reads: ArcReads, pose_b: np.ndarray | None = None, wobble: np.ndarray | None = None,
                       heading_wobble: np.ndarray | None = None, wrap_rad: float | None = None,
                       jacobians: bool = True) -> tuple[np.ndarray, ArcPhaseJacobians | None]:
    """Phase residuals ``r_i = phi_i - k_i (|T - P_i| + B_i w) - o_run(i)`` of handheld reads.

    Args:
        pose_a: ``(x, y, theta)`` of the pose the reads are anchored to.
        radius_m: the arc radius ``a``.
        target: ``(x, y)`` or ``(x, y, z)``, z the tag's height above the device's plane.
        offsets: the offsets of the factor's runs (m,).
        reads: the reads.
        pose_b: for a MOVE, ``(x, y, theta)`` of the pose at the end of the step.
        wobble: the wobble coefficients ``w`` (K,) when ``reads.basis`` is given.
        heading_wobble: the heading-error coefficients ``v`` (L,) when ``reads.heading_basis`` is.
        wrap_rad: wrap residuals into ``[-wrap/2, wrap/2)`` (unwrapping not trusted); ``None``
            keeps them unwrapped.
        jacobians: compute the Jacobians too.

    Returns:
        ``(r, jacobians)``; Pose2 Jacobians in the local tangent space (see above).
    """
    target = np.asarray(target, dtype=float)
    moving = pose_b is not None and reads.fraction is not None
    layout = _ArcLayout(reads, moving, target.size, wobble is not None, heading_wobble is not None)
    jac = np.zeros((len(reads), layout.width)) if jacobians else None
    r = _arc_phase(pose_a, radius_m, target, offsets, reads, pose_b if moving else None,
                   wobble, heading_wobble, wrap_rad, layout, jac, sigma=np.ones(len(reads)))
    if jac is None:
        return r, None
    blocks = layout.split(jac)
    return r, ArcPhaseJacobians(blocks["pose_a"], blocks.get("pose_b"), blocks["radius"], blocks["target"],
                                blocks["offsets"], blocks.get("wobble"), blocks.get("heading"))


@dataclass(frozen=True)
class _ArcLayout:
    """Column layout of an arc phase factor's Jacobian, in its key order: pose a, pose b (a
    MOVE), radius, target, then the nuisance vector (offsets, wobble, heading error)."""

    reads: ArcReads
    moving: bool
    target_dim: int
    wobbly: bool
    turning: bool

    @cached_property
    def columns(self) -> dict[str, slice]:
        reads = self.reads
        sizes = [("pose_a", 3)] + ([("pose_b", 3)] if self.moving else []) + [("radius", 1), ("target", self.target_dim),
                                                                              ("offsets", reads.n_runs)]
        if self.wobbly and reads.basis is not None:
            sizes.append(("wobble", reads.basis.shape[1]))
        if self.turning and reads.heading_basis is not None:
            sizes.append(("heading", reads.heading_basis.shape[1]))
        out, at = {}, 0
        for name, size in sizes:
            out[name] = slice(at, at + size)
            at += size
        return out

    @property
    def width(self) -> int:
        return max(s.stop for s in self.columns.values())

    def split(self, jac: np.ndarray) -> dict[str, np.ndarray]:
        return {name: jac[:, cols] for name, cols in self.columns.items()}

    @cached_property
    def basis(self) -> np.ndarray:
        return np.ascontiguousarray(self.reads.basis, dtype=float)

    @cached_property
    def heading_basis(self) -> np.ndarray:
        return np.ascontiguousarray(self.reads.heading_basis, dtype=float)

    @cached_property
    def no_basis(self) -> np.ndarray:
        return np.zeros((len(self.reads), 0))


_EMPTY = np.zeros(0)
_NO_POSE = np.zeros(3)
_LOSS_CODES = {"gaussian": _kernels.GAUSSIAN, "huber": _kernels.HUBER, "cauchy": _kernels.CAUCHY}


def _arc_phase(pose_a: np.ndarray, radius_m: float, target: np.ndarray, offsets: np.ndarray, reads: ArcReads,
               pose_b: np.ndarray | None, wobble: np.ndarray | None, heading_wobble: np.ndarray | None,
               wrap_rad: float | None, layout: _ArcLayout, jac: np.ndarray | None, sigma: np.ndarray | None = None,
               loss: str = "gaussian", threshold: float = 1.0) -> np.ndarray:
    """The residual of :func:`arc_phase_residual`, whitened by ``sigma`` with the robust
    ``loss`` (:func:`robust_whiten`; none by default); with ``jac`` (n, layout.width) of zeros
    given, writes the Jacobian (of the whitened residual) into it. One compiled loop over the
    reads (``fg_rfid._kernels.arc_phase``)."""
    wobbly = layout.wobbly and wobble is not None
    turning = layout.turning and heading_wobble is not None
    return _kernels.arc_phase(
        np.asarray(pose_a, dtype=float), _NO_POSE if pose_b is None else np.asarray(pose_b, dtype=float),
        pose_b is not None, float(radius_m), np.asarray(target, dtype=float), np.asarray(offsets, dtype=float),
        wobble if wobbly else _EMPTY, heading_wobble if turning else _EMPTY,
        reads.phase_rad, reads.wavenumber, reads.rot_rad, reads.run,
        reads.fraction if pose_b is not None else _EMPTY,
        layout.basis if wobbly else layout.no_basis, layout.heading_basis if turning else layout.no_basis,
        np.ones(len(reads)) if sigma is None else sigma, -1.0 if wrap_rad is None else float(wrap_rad),
        _LOSS_CODES["gaussian" if sigma is None else loss], float(threshold),
        jac if jac is not None else _NO_JACOBIAN,
    )


_NO_JACOBIAN = np.zeros((0, 0))


def robust_whiten(residual: np.ndarray, sigma: np.ndarray, loss: str = "huber",
                  threshold: float = 1.345) -> tuple[np.ndarray, np.ndarray]:
    """Per-component robust whitening: ``(rho_tilde, scale)`` with ``0.5 rho_tilde^2 = rho(r / sigma)``.

    GTSAM's ``noiseModel.Robust`` weighs a factor's whole residual vector by its norm; a
    vectorised phase factor needs every read weighed on its own, so the robust cost is applied
    here. ``rho_tilde_i = sign(e_i) sqrt(2 rho(e_i))``, ``e_i = r_i / sigma_i``, makes the factor's
    squared error the robust cost itself (Huber or Cauchy with ``threshold`` in sigmas), and
    ``scale_i = d rho_tilde_i / d r_i`` turns the residual's Jacobian into the factor's.
    ``loss="gaussian"`` is plain whitening.
    """
    e = residual / sigma
    a = np.abs(e)
    c = threshold
    if loss == "gaussian":
        return e, 1.0 / sigma
    if loss == "huber":
        outer = np.flatnonzero(a > c)
        if outer.size == 0:
            return e, 1.0 / sigma
        # Only the reads beyond the threshold change: 0.5 rho_tilde^2 = c |e| - c^2 / 2.
        out, de = e.copy(), np.ones_like(e)
        rho = np.sqrt(2.0 * c * a[outer] - c * c)
        out[outer] = np.sign(e[outer]) * rho
        de[outer] = c / rho
        return out, de / sigma
    if loss == "cauchy":
        z = (e / c) ** 2
        log1p = np.log1p(z)
        out = np.sign(e) * c * np.sqrt(log1p)
        # d/de [c sqrt(log(1 + e^2/c^2))] = (|e| / c) / ((1 + z) sqrt(log1p)), which tends to 1 at 0.
        small = z < 1e-8
        de = np.where(small, 1.0 - 0.75 * z, (a / c) / ((1.0 + z) * np.sqrt(np.where(small, 1.0, log1p))))
        return out, de / sigma
    raise ValueError(f"unknown robust loss {loss!r}: use huber, cauchy or gaussian")


class ArcPhase:
    """All the reads of a SCAN, TURN or MOVE as one factor (a vector residual): a
    :class:`fg_rfid.dense_lm.NativeFactor`, which :func:`arc_phase_factor` wraps for GTSAM.

    Keys, in order: pose a, pose b (MOVE only), radius (Vector1), target (Point2 or Point3) and
    the segment's nuisance vector: its runs' offsets, its wobble coefficients (when
    ``reads.basis`` is given), then its heading-error coefficients (when
    ``reads.heading_basis`` is). The residual is :func:`arc_phase_residual`, robustly whitened
    per read (:func:`robust_whiten`), so the factor's error is the robust cost itself.

    It is evaluated for every linearisation and every trial step: one compiled loop computes
    the whitened residuals and the whole Jacobian in one array.
    """

    def __init__(self, reads: ArcReads, pose_a_key: int, radius_key: int, target_key: int, nuisance_key: int,
                 pose_b_key: int | None = None, target_dim: int = 2, loss: str = "huber",
                 threshold: float = 1.345, wrap_rad: float | None = None):
        self.reads = reads
        self.moving = pose_b_key is not None
        if self.moving and reads.fraction is None:
            raise ValueError("a MOVE's reads need their fraction of the step")
        if loss not in _LOSS_CODES:
            raise ValueError(f"unknown robust loss {loss!r}: use huber, cauchy or gaussian")
        self.keys = [pose_a_key] + ([pose_b_key] if self.moving else []) + [radius_key, target_key, nuisance_key]
        self.target_dim = target_dim
        self.loss, self.threshold, self.wrap_rad = loss, threshold, wrap_rad
        self.m = reads.n_runs
        self.k = 0 if reads.basis is None else reads.basis.shape[1]
        self.wobbly, self.turning = reads.basis is not None, reads.heading_basis is not None
        self.layout = _ArcLayout(reads, self.moving, target_dim, self.wobbly, self.turning)
        n_heading = reads.heading_basis.shape[1] if self.turning else 0
        self.dims = [3] + ([3] if self.moving else []) + [1, target_dim, self.m + self.k + n_heading]
        self.residual_dim = len(reads)

    def evaluate(self, values: Any, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        keys, n_pose = self.keys, 2 if self.moving else 1
        m, k = self.m, self.k
        pose_a = values.pose2(keys[0])
        pose_b = values.pose2(keys[1]) if self.moving else None
        radius = float(values.vector(keys[n_pose])[0])
        target = values.point(keys[n_pose + 1], self.target_dim)
        nuisance = values.vector(keys[n_pose + 2])
        wobble = nuisance[m : m + k] if self.wobbly else None
        heading = nuisance[m + k :] if self.turning else None
        jac = np.zeros((len(self.reads), self.layout.width)) if jacobian else None
        out = _arc_phase(pose_a, radius, target, nuisance[:m], self.reads, pose_b, wobble, heading, self.wrap_rad,
                         self.layout, jac, sigma=self.reads.sigma_rad, loss=self.loss, threshold=self.threshold)
        return out, jac


def arc_phase_factor(reads: ArcReads, pose_a_key: int, radius_key: int, target_key: int, nuisance_key: int,
                     pose_b_key: int | None = None, target_dim: int = 2, loss: str = "huber",
                     threshold: float = 1.345, wrap_rad: float | None = None) -> gtsam.CustomFactor:
    """:class:`ArcPhase` as a GTSAM factor."""
    return custom_factor(ArcPhase(reads, pose_a_key, radius_key, target_key, nuisance_key, pose_b_key, target_dim,
                                  loss, threshold, wrap_rad))


def log_range_residual(target: np.ndarray, centre: np.ndarray, distance_m: float,
                       sigma_log: float) -> tuple[np.ndarray, np.ndarray]:
    """``((log |T - c| - log D) / sigma, d r / d T)`` for a range hypothesis ``D`` about ``c``.

    A bank of such priors, geometrically spaced in ``D``, spans a far target's distance, which
    one SCAN barely observes (a range-parameterised filter bank); only the horizontal range
    counts for a Point3 target.
    """
    delta = np.asarray(target[:2], dtype=float) - centre
    range2 = max(float(delta @ delta), 1e-12)
    r = np.array([(0.5 * math.log(range2) - math.log(distance_m)) / sigma_log])
    jac = np.zeros((1, target.size))
    jac[0, :2] = delta / (range2 * sigma_log)
    return r, jac


class LogRangePrior:
    """A prior that the target is about ``distance_m`` from ``centre`` (log-normal, ``sigma_log``):
    :func:`log_range_residual` as a :class:`fg_rfid.dense_lm.NativeFactor`."""

    residual_dim = 1

    def __init__(self, target_key: int, centre: np.ndarray, distance_m: float, sigma_log: float, target_dim: int = 2):
        self.keys, self.dims = [target_key], [target_dim]
        self.centre = np.asarray(centre, dtype=float)
        self.distance_m, self.sigma_log, self.target_dim = distance_m, sigma_log, target_dim

    def evaluate(self, values: Any, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        r, jac = log_range_residual(values.point(self.keys[0], self.target_dim), self.centre, self.distance_m,
                                    self.sigma_log)
        return r, jac if jacobian else None


def bounds_residual(value: float, lower: float, upper: float, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided soft bounds: 0 inside ``[lower, upper]``, ``distance outside / sigma`` beyond."""
    if value < lower:
        return np.array([(lower - value) / sigma]), np.array([[-1.0 / sigma]])
    if value > upper:
        return np.array([(value - upper) / sigma]), np.array([[1.0 / sigma]])
    return np.zeros(1), np.zeros((1, 1))


class Bounds:
    """Soft bounds on a Vector1 variable (e.g. an arm's sweep radius): :func:`bounds_residual`
    as a :class:`fg_rfid.dense_lm.NativeFactor`."""

    residual_dim = 1

    def __init__(self, key: int, lower: float, upper: float, sigma: float):
        self.keys, self.dims = [key], [1]
        self.lower, self.upper, self.sigma = lower, upper, sigma

    def evaluate(self, values: Any, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        r, jac = bounds_residual(float(values.vector(self.keys[0])[0]), self.lower, self.upper, self.sigma)
        return r, jac if jacobian else None


#: Round-trip free-space path loss: backscattered power falls as distance^-4, 40 dB a decade.
BACKSCATTER_DB_PER_DECADE = 40.0


def rssi_range_residual(pose: np.ndarray, radius_m: float, target: np.ndarray, reference_dbm: float,
                        rssi_dbm: float, sigma_db: float, closest_m: float = 0.1) -> tuple[np.ndarray, list[np.ndarray]]:
    """RSSI of a SCAN against the radar equation: ``(L - P0 + 40 log10(range)) / sigma``.

    ``L`` is the SCAN's RSSI with the device pointing at the tag, where it is
    ``range = sqrt((|T - c| - a)^2 + z^2)`` from it (``z`` the height of a Point3 target); ``P0``
    the unknown level at 1 m (tag, reader, cable). Jacobians are with respect to the pose (local
    tangent space), the radius, the target and ``P0``; the horizontal part of the range is held
    at ``closest_m`` or more (a tag inside the arc would be touched).
    """
    # Scalar arithmetic: this runs for every SCAN at every linearisation.
    dx, dy = float(target[0]) - float(pose[0]), float(target[1]) - float(pose[1])
    height = float(target[2]) if target.size == 3 else 0.0
    centre_range = max(math.hypot(dx, dy), 1e-9)
    ux, uy = dx / centre_range, dy / centre_range
    ahead = centre_range - radius_m
    active = ahead > closest_m
    ahead = max(ahead, closest_m)
    rng = math.hypot(ahead, height)
    r = np.array([(rssi_dbm - reference_dbm + BACKSCATTER_DB_PER_DECADE * math.log10(rng)) / sigma_db])
    # d r / d range, and d range / d ahead = ahead / range, d range / d z = z / range.
    slope = BACKSCATTER_DB_PER_DECADE / (math.log(10.0) * rng * sigma_db)
    along = slope * ahead / rng if active else 0.0
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    h_pose = np.array([[-along * (ux * c + uy * s), -along * (uy * c - ux * s), 0.0]])
    h_radius = np.array([[-along]])
    h_target = np.array([[along * ux, along * uy] + ([slope * height / rng] if target.size == 3 else [])])
    h_reference = np.array([[-1.0 / sigma_db]])
    return r, [h_pose, h_radius, h_target, h_reference]


class RssiRange:
    """:func:`rssi_range_residual` as a :class:`fg_rfid.dense_lm.NativeFactor` (keys: pose,
    radius, target, P0)."""

    residual_dim = 1

    def __init__(self, pose_key: int, radius_key: int, target_key: int, reference_key: int, rssi_dbm: float,
                 sigma_db: float, target_dim: int = 2):
        self.keys = [pose_key, radius_key, target_key, reference_key]
        self.dims = [3, 1, target_dim, 1]
        self.rssi_dbm, self.sigma_db, self.target_dim = rssi_dbm, sigma_db, target_dim

    def evaluate(self, values: Any, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        pose_key, radius_key, target_key, reference_key = self.keys
        r, jac = rssi_range_residual(values.pose2(pose_key), float(values.vector(radius_key)[0]),
                                     values.point(target_key, self.target_dim), float(values.vector(reference_key)[0]),
                                     self.rssi_dbm, self.sigma_db)
        return r, np.hstack(jac) if jacobian else None


# -- Fixed antennas: a moving tag's reads between two states -----------------------------------
#
# Used by ``fg_rfid.fixed.factor_graph``. States ``p_a``, ``p_b`` (Point2 in the tag's plane
# ``z = plane_z``, or Point3) at times ``t_a``, ``t_b``; a read at ``t`` sees the track linearly
# interpolated, ``p(t) = (1 - alpha) p_a + alpha p_b`` with ``alpha = (t - t_a) / (t_b - t_a)``.
# Its phase (paper 2, eq. 1 and 3) is
#
#     phi = kappa d + c_s   (mod wrap),   d = || p(t) - a ||,   kappa = 4 pi / lambda
#
# with ``c_s`` the unknown constant offset of the read's *segment* (one antenna, one carrier, one
# run of reads): its antenna's offset plus whole wraps. Within a segment the residuals carry the
# change of phase over time, the tag's displacement; the pair links carry the hyperbolas. With
# ``u = (p(t) - a) / d`` restricted to the state's coordinates:
#
#     r = wrap(phi - kappa d - c_s),   dr/dp_a = -(1 - alpha) kappa u,   dr/dp_b = -alpha kappa u,
#     dr/dc_s = -1.
#
# ``wrap`` is the reader's: 2 pi, or pi for pi-ambiguous readers.


def _interpolated_range(p_a: FloatArray, p_b: FloatArray, alpha: FloatArray, antenna_xyz: FloatArray,
                        plane_z_m: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``p(t) - a`` in the state's coordinates, ``d``, and ``alpha[:, None]``, for reads at ``alpha``."""
    dim = p_a.shape[0]
    w = alpha[:, None]
    diff = (1.0 - w) * p_a[None, :] + w * p_b[None, :] - antenna_xyz[:, :dim]
    sq = np.einsum("ij,ij->i", diff, diff)
    if dim == 2:
        sq = sq + (plane_z_m - antenna_xyz[:, 2]) ** 2
    return diff, np.maximum(np.sqrt(sq), MIN_RANGE_M), w


def interval_phase_residual(
    p_a: FloatArray,
    p_b: FloatArray,
    offsets_rad: FloatArray,
    alpha: FloatArray,
    antenna_xyz: FloatArray,
    plane_z_m: float,
    kappa: FloatArray,
    phase_rad: FloatArray,
    offset_index: NDArray[np.int64],
    wrap_rad: float = 2.0 * np.pi,
) -> tuple[FloatArray, list[FloatArray]]:
    """Wrapped phase residuals of the reads between two states of a track.

    Args:
        p_a, p_b: the tag at the two states, (D,), D = 2 (in the plane ``z = plane_z_m``) or 3.
        offsets_rad: the offsets of the segments the reads belong to, (m,).
        alpha: each read's fraction of the way from state a to state b, (n,).
        antenna_xyz: each read's antenna, (n, 3).
        plane_z_m: the tag's plane (for D = 2).
        kappa: round-trip wavenumber ``4 pi / lambda`` of each read, (n,).
        phase_rad: the reported phases, (n,).
        offset_index: which of ``offsets_rad`` each read has, (n,).
        wrap_rad: the reader's phase wrap.

    Returns:
        ``(r, [J_pa, J_pb, J_offsets])``: (n,), (n, D), (n, D), (n, m).
    """
    diff, d, w = _interpolated_range(p_a, p_b, alpha, antenna_xyz, plane_z_m)
    r = _phase_rows(d, kappa, phase_rad, offsets_rad[offset_index], wrap_rad)
    grad = _phase_gradient(diff, d, kappa)
    return r, [(1.0 - w) * grad, w * grad, _offset_jacobian(offset_index, offsets_rad.size)]


def _phase_rows(d: FloatArray, kappa: FloatArray, phase_rad: FloatArray, read_offsets_rad: FloatArray,
                wrap_rad: float) -> FloatArray:
    return wrap_centred(phase_rad - kappa * d - read_offsets_rad, wrap_rad)


def _phase_gradient(diff: FloatArray, d: FloatArray, kappa: FloatArray) -> FloatArray:
    """The phase residuals' gradient along the interpolated ``p(t)``: ``-kappa u``."""
    return -(kappa / d)[:, None] * diff


def _offset_jacobian(offset_index: NDArray[np.int64], n_offsets: int) -> FloatArray:
    """``dr/dc = -1`` of each read's segment offset."""
    jac = np.zeros((offset_index.size, n_offsets))
    jac[np.arange(offset_index.size), offset_index] = -1.0
    return jac


def pair_link_residual(
    offsets_rad: FloatArray,
    index_a: NDArray[np.int64],
    index_b: NDArray[np.int64],
    target_rad: FloatArray,
    wrap_rad: float = 2.0 * np.pi,
) -> tuple[FloatArray, list[FloatArray]]:
    """Pair links ``wrap(target - (c_a - c_b))`` of overlapping segments of an antenna pair.

    Two segments of the antennas ``a``, ``b`` of a pair on one carrier have offsets equal to
    their antennas' calibrated offsets up to whole wraps, so ``c_a - c_b`` is
    ``target = o_a - o_b`` modulo the wrap: this makes the pair's phase difference a hyperbola
    (paper 2, eq. 9-10).

    Args:
        offsets_rad: segment offsets, (m,).
        index_a, index_b: the two segments of each link, (L,).
        target_rad: each link's calibrated offset difference, (L,).
        wrap_rad: the reader's phase wrap.

    Returns:
        ``(r, [J_offsets])``: (L,), (L, m).
    """
    r = _link_rows(offsets_rad, index_a, index_b, target_rad, wrap_rad)
    return r, [_link_jacobian(index_a, index_b, offsets_rad.size)]


def _link_rows(offsets_rad: FloatArray, index_a: NDArray[np.int64], index_b: NDArray[np.int64],
               target_rad: FloatArray, wrap_rad: float) -> FloatArray:
    return wrap_centred(target_rad - offsets_rad[index_a] + offsets_rad[index_b], wrap_rad)


def _link_jacobian(index_a: NDArray[np.int64], index_b: NDArray[np.int64], n_offsets: int) -> FloatArray:
    rows = np.arange(index_a.size)
    jac = np.zeros((index_a.size, n_offsets))
    jac[rows, index_a] -= 1.0
    jac[rows, index_b] += 1.0
    return jac


def radial_velocity_residual(
    p_a: FloatArray,
    p_b: FloatArray,
    v_a: FloatArray,
    v_b: FloatArray,
    alpha: FloatArray,
    antenna_xyz: FloatArray,
    plane_z_m: float,
    rate_m_s: FloatArray,
) -> tuple[FloatArray, list[FloatArray]]:
    """Radial velocities measured within reader dwells against the interpolated track.

    Within one dwell on an antenna (a few reads over tens of milliseconds) the phase unwraps
    safely and its slope is ``kappa`` times the radial velocity, unambiguously. With ``p`` and
    ``v = (1 - alpha) v_a + alpha v_b`` at the dwell's time and ``u`` as above:
    ``r = rate - u . v``; ``dr/dp = -(v - (u . v) u) / d``, ``dr/dv = -u``.

    Returns:
        ``(r, [J_pa, J_pb, J_va, J_vb])``: (n,) and (n, D) each.
    """
    diff, d, w = _interpolated_range(p_a, p_b, alpha, antenna_xyz, plane_z_m)
    v = (1.0 - w) * v_a[None, :] + w * v_b[None, :]
    u = diff / d[:, None]
    radial = np.einsum("ij,ij->i", u, v)
    grad_p = _radial_gradient(u, v, radial, d)
    return rate_m_s - radial, [(1.0 - w) * grad_p, w * grad_p, -(1.0 - w) * u, -w * u]


def _radial_gradient(u: FloatArray, v: FloatArray, radial: FloatArray, d: FloatArray) -> FloatArray:
    """The radial-velocity residuals' gradient along ``p(t)``: ``-(v - (u . v) u) / d``."""
    return -(v - radial[:, None] * u) / d[:, None]


# -- Fixed antennas: every row of one interval at once -----------------------------------------

from collections.abc import Mapping  # noqa: E402
from functools import cache  # noqa: E402

_ROW_KINDS = np.array([_kernels.READ, _kernels.DWELL, _kernels.LINK], dtype=np.int64)


@dataclass(frozen=True)
class IntervalRows:
    """The constant part of every residual of one interval between two states, stacked: its
    reads' phases (:func:`interval_phase_residual`), its dwells' radial velocities
    (:func:`radial_velocity_residual`) and its pair links (:func:`pair_link_residual`), rows in
    that order. Made once per factor, as the per-row arrays of one compiled loop
    (``fg_rfid._kernels.interval_rows``): a linearisation costs a few microseconds, not the
    fifty array operations of numpy's per-call overhead. The reads' and dwells' rows do not
    depend on the segments (:meth:`of_reads`): made once per interval, they serve every
    factor of it (:meth:`with_segments`).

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
    n_bursts: int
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
        burst_alpha: FloatArray,
        burst_xyz: FloatArray,
        rate_m_s: FloatArray,
        link_a: NDArray[np.int64],
        link_b: NDArray[np.int64],
        link_target_rad: FloatArray,
        wrap_rad: float = 2.0 * np.pi,
    ) -> IntervalRows:
        """The arguments of the three residuals (see them), for states of dimension ``dim``."""
        return cls.of_reads(dim, alpha, antenna_xyz, plane_z_m, kappa, phase_rad, burst_alpha, burst_xyz, rate_m_s,
                            wrap_rad).with_segments(offset_index, n_offsets, link_a, link_b, link_target_rad)

    @classmethod
    def of_reads(
        cls,
        dim: int,
        alpha: FloatArray,
        antenna_xyz: FloatArray,
        plane_z_m: float,
        kappa: FloatArray,
        phase_rad: FloatArray,
        burst_alpha: FloatArray,
        burst_xyz: FloatArray,
        rate_m_s: FloatArray,
        wrap_rad: float = 2.0 * np.pi,
    ) -> IntervalRows:
        """The rows of an interval's reads and dwells, without their offsets (see
        :meth:`with_segments`)."""
        n, b = alpha.size, burst_alpha.size
        xyz = np.concatenate([antenna_xyz, burst_xyz]).reshape(-1, 3)
        return cls(
            dim=dim, n_reads=n, n_bursts=b, n_offsets=0, kind=np.repeat(_ROW_KINDS[:2], (n, b)),
            alpha=np.concatenate([alpha, burst_alpha]), antenna=np.ascontiguousarray(xyz[:, :dim]),
            plane_sq=(plane_z_m - xyz[:, 2]) ** 2 if dim == 2 else np.zeros(n + b),
            kappa=np.concatenate([kappa, np.zeros(b)]), measured=np.concatenate([phase_rad, rate_m_s], dtype=np.float64),
            offsets=np.full((n + b, 2), -1, dtype=np.int64), wrap_rad=float(wrap_rad),
        )

    def with_segments(self, offset_index: NDArray[np.int64], n_offsets: int, link_a: NDArray[np.int64],
                      link_b: NDArray[np.int64], link_target_rad: FloatArray) -> IntervalRows:
        """These reads' and dwells' rows with the reads' offsets (``offset_index`` among
        ``n_offsets``) and pair links after them."""
        ends, n_links = self.n_reads + self.n_bursts, link_a.size
        if self.size != ends:
            raise ValueError("with_segments needs the rows of reads and dwells alone (IntervalRows.of_reads)")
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
        return IntervalRows(self.dim, self.n_reads, self.n_bursts, int(n_offsets), kind, alpha, antenna, plane_sq,
                            kappa, measured, offsets, self.wrap_rad)

    @property
    def size(self) -> int:
        """Rows: reads, dwells, links."""
        return self.kind.size

    @property
    def columns(self) -> int:
        """The variables' dimension: ``p_a``, ``p_b``, ``v_a``, ``v_b`` (with dwells only), the
        offsets: the Jacobian's columns, in this order."""
        return (4 if self.n_bursts else 2) * self.dim + self.n_offsets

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
        dwells = self.n_bursts > 0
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
    parts = [p_a, p_b] + ([v_a, v_b] if rows.n_bursts else []) + [offsets_rad]
    x = np.concatenate([np.asarray(part, dtype=np.float64).ravel() for part in parts])
    jac = np.zeros((rows.size, x.size)) if jacobians else _NO_ROWS
    states, offsets = rows.local_columns
    r = _kernels.interval_rows(x, rows.kind, rows.alpha, rows.antenna, rows.plane_sq, rows.kappa, rows.measured,
                               _NOTHING, states, offsets, rows.wrap_rad, MIN_RANGE_M, _kernels.GAUSSIAN, 1.0, jac,
                               _NO_ROWS, _NOTHING)
    if not jacobians:
        return r, None
    d = rows.dim
    if not rows.n_bursts:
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
                 width: float = 2.5):
        if loss not in _LOSS_CODES:
            raise ValueError(f"unknown robust loss {loss!r}: use huber, cauchy or gaussian")
        if len(keys) != (4 if rows.n_bursts else 2) + rows.n_offsets:
            raise ValueError("an interval factor needs keys p_a, p_b, (v_a, v_b,) and one per offset")
        self.rows = rows
        self.keys = list(keys)
        self.sigma = np.ascontiguousarray(sigma, dtype=np.float64)
        self.loss, self.width = _LOSS_CODES[loss], float(width)

    def evaluate(self, x: FloatArray, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        """``(r, J)``: the whitened rows at ``x``, the variables stacked in the keys' order, and,
        with ``jacobian``, their Jacobian (rows, x.size)."""
        rows = self.rows
        jac = np.zeros((rows.size, x.size)) if jacobian else _NO_ROWS
        states, offsets = rows.local_columns
        r = _kernels.interval_rows(x, rows.kind, rows.alpha, rows.antenna, rows.plane_sq, rows.kappa, rows.measured,
                                   self.sigma, states, offsets, rows.wrap_rad, MIN_RANGE_M, self.loss, self.width,
                                   jac, _NO_ROWS, _NOTHING)
        return r, jac if jacobian else None

    def read_residuals(self, p_a: FloatArray, p_b: FloatArray, offsets_rad: FloatArray) -> FloatArray:
        """The raw phase residuals of the factor's reads (its first rows) for the states ``p_a``,
        ``p_b`` and the factor's offsets: :func:`interval_phase_residual`'s."""
        rows = self.rows
        velocities = [_NO_VELOCITY[rows.dim]] * 2 if rows.n_bursts else []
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
        d, dwells = rows.dim, rows.n_bursts > 0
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
            dwells = rows.n_bursts > 0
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
        self.loss, self.width = (first.loss, first.width) if first else (_kernels.GAUSSIAN, 1.0)
        if any((f.rows.wrap_rad, f.loss, f.width) != (self.wrap_rad, self.loss, self.width) for f in factors):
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
                                      MIN_RANGE_M, loss, self.width, _NO_ROWS,
                                      _NO_ROWS if hessian is None else hessian,
                                      _NOTHING if gradient is None else gradient)
