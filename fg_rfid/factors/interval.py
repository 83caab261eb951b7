"""Residuals of a moving tag read by fixed antennas between two states of its track ([P2]).

Used by ``fg_rfid.fixed.factor_graph``. States ``p_a``, ``p_b`` (Point2 in the tag's plane
``z = plane_z``, or Point3) at times ``t_a``, ``t_b``; a read at ``t`` sees the track linearly
interpolated, ``p(t) = (1 - alpha) p_a + alpha p_b`` with ``alpha = (t - t_a) / (t_b - t_a)``.
Its phase ([P2] eq. 1 and 3) is

    phi = kappa d + c_s   (mod wrap),   d = || p(t) - a ||,   kappa = 4 pi / lambda

with ``c_s`` the unknown constant offset of the read's *run* (one antenna, one carrier, one
contiguous stretch of reads): its antenna's offset plus whole wraps. Within a run the residuals carry the
change of phase over time, the tag's displacement; the pair links carry the hyperbolas. With
``u = (p(t) - a) / d`` restricted to the state's coordinates:

    r = wrap(phi - kappa d - c_s),   dr/dp_a = -(1 - alpha) kappa u,   dr/dp_b = -alpha kappa u,
    dr/dc_s = -1.

``wrap`` is the reader's: 2 pi, or pi for pi-ambiguous readers.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fg_rfid.factors.static_phase import MIN_RANGE_M
from fg_rfid.signal import wrap_centred

FloatArray = NDArray[np.float64]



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
        offsets_rad: the offsets of the runs the reads belong to, (m,).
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
    """``dr/dc = -1`` of each read's run offset."""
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
    """Pair links ``wrap(target - (c_a - c_b))`` of overlapping runs of an antenna pair.

    Two runs of the antennas ``a``, ``b`` of a pair on one carrier have offsets equal to
    their antennas' calibrated offsets up to whole wraps, so ``c_a - c_b`` is
    ``target = o_a - o_b`` modulo the wrap: this makes the pair's phase difference a hyperbola
    ([P2] eq. 9-10).

    Args:
        offsets_rad: run offsets, (m,).
        index_a, index_b: the two runs of each link, (L,).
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

