"""Phase factors of a static tag read from known antenna positions (the known-trajectory estimator).

The residual is the contract's phase model (docs/contract.md section 1), round trip::

    phase_i = k_i * ||p - a_i|| + sum_k c_ik * t_k   (mod 2 pi),   k_i = 4 pi / lambda_i

with ``p`` the tag, ``a_i`` the antenna phase centre at read ``i`` and ``t_k`` scalar phase
terms (the offset of the read's antenna port and carrier frequency, a multipath state, ...)
entering with known coefficients ``c_ik``. For a ``Point2`` tag the tag's height is a fixed
number carried by the data (``PhaseReads.tag_z_m``).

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

from fg_rfid.signal import wrap_to_pi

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

