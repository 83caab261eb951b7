"""Phase factors of a handheld reader: the reads of one SCAN, TURN or MOVE, taken on an arc
around the user ([P1] eq. 19 and 30).

Conventions, in addition to the package's (``fg_rfid.factors``). A user pose is a
``gtsam.Pose2`` X = (c, theta): c the centre of the arc the device sweeps (the user's position),
theta the facing direction from +x, counter-clockwise. Jacobians with respect to a Pose2 are
in GTSAM's local (right-multiplied) tangent space,

    X (+) xi = X * Expmap(xi),   xi = (dx, dy, dtheta),

so to first order c' = c + R(theta) [dx, dy]^T and theta' = theta + dtheta; a Pose2 Jacobian
is (n, 3) with columns d r / d xi. Scalars (the arc radius, the RSSI level) and a segment's
nuisance terms (phase offsets, wobble, heading error) are gtsam vectors (Vector1, VectorK).

Read i of a SCAN, TURN or MOVE puts the device at

    P_i = c_i + a [cos psi_i, sin psi_i],   psi_i = theta_a + rot_i + V(t_i) v   ([P1] eq. 19)

with rot_i the IMU yaw at the read minus the yaw at which pose a's facing was taken, and
V(t_i) v the IMU's slow heading error since then (a spline with coefficients v). In a SCAN or
TURN c_i = c_a; in a MOVE the centre walks from pose a to pose b, c_i = (1 - f_i) c_a + f_i c_b,
f_i the part of the step done at the read ([P1] eq. 30 generalised to every read). The residual
is the contract's phase model,

    r_i = phi_i - k_i (|T - P_i| + B(t_i) w) - o_run(i),   k_i = 4 pi / lambda_i,

with |T - P_i| in 3-D for a Point3 target, o the
offset of the read's unwrapped run (one channel, no gap that unwrapping cannot bridge) and
B(t_i) w a smooth perturbation of the range (the hand's wobble, a walk that is not the assumed
smooth start and stop), a spline under a zero-mean prior. Unlike ``make_phase_factor``'s block
reweighting, these factors apply the robust loss to every read (:func:`robust_whiten` of
:mod:`fg_rfid.factors.robust`): one factor holds a whole SCAN, whose reads must be accepted or
rejected one by one.

A Point3 target is ``(x, y, u)`` with ``u = z^2`` the squared height of the tag above (or below)
the device's plane: ``|T - P_i|^2 = (x - P_x)^2 + (y - P_y)^2 + u``. The range is linear in
``u`` and its derivative is ``k / (2 |T - P_i|)`` at any height, where in ``z`` it is flat at
``z = 0`` (the sign of ``z`` is not observable, only its square): a prior centred on the
device's own height is then a proper prior, and Gauss-Newton steps in ``u`` are not stalled
at zero. ``u`` is not bounded at zero: for a tag at the device's height the noise puts it
either side, and a bound there (measured: soft bounds of 0.01 m^2) pulled the height cells'
estimates back towards the plane model's, 0.09 -> 0.13 m median error with the tag 0.4 m below
(stress cells, seeds 1-20). The range is floored just above zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any

import gtsam
import numpy as np

from fg_rfid import _kernels
from fg_rfid.dense_lm import custom_factor, key_columns
from fg_rfid.factors.robust import LOSS_CODES, loss_code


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
        target: ``(x, y)`` or ``(x, y, u)``, ``u = z^2`` the squared height of the tag above
            the device's plane (see the module's docstring).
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
_NO_JACOBIAN = np.zeros((0, 0))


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
        LOSS_CODES["gaussian" if sigma is None else loss], float(threshold),
        jac if jac is not None else _NO_JACOBIAN,
    )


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
        loss_code(loss)  # an unknown loss fails here, not at the first linearisation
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

    @classmethod
    def batch(cls, factors: list[ArcPhase], index: dict[int, tuple[int, int]]) -> ArcPhaseBatch:
        """The factors of a dense problem evaluated together (``fg_rfid.dense_lm.NativeBatch``)."""
        return ArcPhaseBatch(factors, index)


class ArcPhaseBatch:
    """Every :class:`ArcPhase` of a dense problem (``fg_rfid.dense_lm``) as one compiled call,
    ``fg_rfid._kernels.arc_phase_batch``: a window holds a dozen phase factors, evaluated ten
    times per solve, and one Python call per factor cost more than its arithmetic.

    Args:
        factors: the phase factors.
        index: each key's first column and dimension in the dense system.
    """

    def __init__(self, factors: list[ArcPhase], index: dict[int, tuple[int, int]]):
        self.reads = _packed_reads(tuple(factors))
        self.key_start = np.array([[index[f.keys[0]][0], index[f.keys[1]][0] if f.moving else -1]
                                   + [index[key][0] for key in f.keys[-3:]] for f in factors], dtype=np.int64)
        self.columns = key_columns(index, [k for f in factors for k in f.keys])
        self.column_start = np.concatenate([[0], np.cumsum([sum(f.dims) for f in factors])]).astype(np.int64)

    def _call(self, x: np.ndarray, hessian: np.ndarray, gradient: np.ndarray) -> float:
        p = self.reads
        return float(_kernels.arc_phase_batch(
            x, self.key_start, p.moving, p.target_dim, p.read_start, p.phase, p.wavenumber, p.rot, p.run, p.fraction,
            p.sigma, p.n_runs, p.basis, p.basis_start, p.n_wobble, p.heading_basis, p.heading_start, p.n_heading,
            p.wrap, p.loss, p.threshold, self.columns, self.column_start, hessian, gradient))

    def normal_equations(self, x: np.ndarray, hessian: np.ndarray, gradient: np.ndarray) -> float:
        return self._call(x, hessian, gradient)

    def error(self, x: np.ndarray) -> float:
        return self._call(x, _NO_JACOBIAN, _EMPTY)


class _PackedReads:
    """The reads and settings of several :class:`ArcPhase`, concatenated for
    ``fg_rfid._kernels.arc_phase_batch`` (the spline bases flattened row by row)."""

    def __init__(self, factors: tuple[ArcPhase, ...]):
        def concatenated(parts: list[np.ndarray], dtype: type = float) -> np.ndarray:
            return np.ascontiguousarray(np.concatenate(parts), dtype=dtype) if parts else np.zeros(0, dtype=dtype)

        self.moving = np.array([f.moving for f in factors])
        self.target_dim = np.array([f.target_dim for f in factors], dtype=np.int64)
        reads = [f.reads for f in factors]
        self.read_start = np.concatenate([[0], np.cumsum([len(r) for r in reads])]).astype(np.int64)
        self.phase = concatenated([r.phase_rad for r in reads])
        self.wavenumber = concatenated([r.wavenumber for r in reads])
        self.rot = concatenated([r.rot_rad for r in reads])
        self.run = concatenated([r.run for r in reads], np.int64)
        self.fraction = concatenated([r.fraction if f.moving else np.zeros(len(r)) for f, r in zip(factors, reads)])
        self.sigma = concatenated([r.sigma_rad for r in reads])
        self.n_runs = np.array([f.m for f in factors], dtype=np.int64)
        wobble = [f.layout.basis if f.wobbly else f.layout.no_basis for f in factors]
        heading = [f.layout.heading_basis if f.turning else f.layout.no_basis for f in factors]
        self.n_wobble = np.array([b.shape[1] for b in wobble], dtype=np.int64)
        self.n_heading = np.array([b.shape[1] for b in heading], dtype=np.int64)
        self.basis = concatenated([b.ravel() for b in wobble])
        self.heading_basis = concatenated([b.ravel() for b in heading])
        self.basis_start = np.concatenate([[0], np.cumsum([b.size for b in wobble])[:-1]]).astype(np.int64)
        self.heading_start = np.concatenate([[0], np.cumsum([b.size for b in heading])[:-1]]).astype(np.int64)
        self.wrap = np.array([-1.0 if f.wrap_rad is None else float(f.wrap_rad) for f in factors])
        self.loss = np.array([LOSS_CODES[f.loss] for f in factors], dtype=np.int64)
        self.threshold = np.array([float(f.threshold) for f in factors])


@lru_cache(maxsize=16)
def _packed_reads(factors: tuple[ArcPhase, ...]) -> _PackedReads:
    """Packed once per window: every hypothesis solves the same factors."""
    return _PackedReads(factors)


def arc_phase_factor(reads: ArcReads, pose_a_key: int, radius_key: int, target_key: int, nuisance_key: int,
                     pose_b_key: int | None = None, target_dim: int = 2, loss: str = "huber",
                     threshold: float = 1.345, wrap_rad: float | None = None) -> gtsam.CustomFactor:
    """:class:`ArcPhase` as a GTSAM factor."""
    return custom_factor(ArcPhase(reads, pose_a_key, radius_key, target_key, nuisance_key, pose_b_key, target_dim,
                                  loss, threshold, wrap_rad))

