"""Cramer-Rao bounds of the phase measurement model: the physical floor of every estimator.

For reads ``phi_i = (4 pi / lambda_i) |T - P_i| + o_c(i) + noise_i`` with independent Gaussian
noise of standard deviation ``sigma_i``, the Fisher information of the parameters ``theta`` is

    J = sum_i g_i g_i' / sigma_i^2,     g_i = d phi_i / d theta,

and any unbiased estimator has ``cov(theta_hat) >= J^-1``. The unknown offsets ``o_c`` (one per
channel, or per run: a contiguous unwrapped stretch of one channel) and, for the handheld
device, the arc radius are nuisance parameters: the bound on the target is the target block of
the full inverse (their Schur complement), never the inverse of the target block alone.

IMU yaw noise enters as extra per-read phase noise, ``sigma_i^2 = sigma_phi^2 +
(d phi_i / d rot_i)^2 sigma_rot^2`` (first-order propagation of the device-position error).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fg_rfid.signal import wavelength_m


def bound_covariance(jacobian: NDArray[np.float64], sigma: NDArray[np.float64], n_interest: int) -> NDArray[np.float64]:
    """The CRB covariance of the first ``n_interest`` parameters.

    Args:
        jacobian: (n_reads, n_params) derivative of each read's phase w.r.t. the parameters;
            the parameters of interest first, then the nuisance parameters.
        sigma: (n_reads,) noise standard deviation of each read, radians.
        n_interest: how many leading parameters the bound is for.

    Returns:
        (n_interest, n_interest) lower bound of the estimator covariance; infinite when the
        parameters are not identifiable from these reads.
    """
    w = jacobian / np.asarray(sigma, dtype=float)[:, None]
    fisher = w.T @ w
    try:
        cov = np.linalg.inv(fisher)
    except np.linalg.LinAlgError:
        return np.full((n_interest, n_interest), np.inf)
    if not np.all(np.isfinite(cov)) or np.linalg.cond(fisher) > 1e14:
        return np.full((n_interest, n_interest), np.inf)
    return cov[:n_interest, :n_interest]


def _offset_columns(channel: NDArray[np.int64]) -> NDArray[np.float64]:
    _, idx = np.unique(channel, return_inverse=True)
    cols = np.zeros((channel.size, idx.max() + 1))
    cols[np.arange(channel.size), idx] = 1.0
    return cols


def handheld_scan_bound(
    target_xy: NDArray[np.float64],
    rot_rad: NDArray[np.float64],
    radius_m: float,
    frequency_hz: NDArray[np.float64],
    channel: NDArray[np.int64],
    sigma_phase_rad: float,
    sigma_rot_rad: float,
    radius_known: bool = False,
) -> dict[str, float]:
    """CRB of one SCAN in the user's frame (user at the origin facing +y, docs/contract.md).

    The device is at ``P_i = a [-sin rot_i, cos rot_i]`` ([P1] eq. 9). Parameters: target
    (x, y), then the radius ``a`` (unless known) and one offset per channel.

    Returns:
        ``sigma_x_m``, ``sigma_y_m``, ``sigma_position_m`` (root of the trace),
        ``sigma_distance_m`` and ``sigma_bearing_deg`` (through the polar Jacobian at the target).
    """
    t = np.asarray(target_xy, dtype=float)
    rot = np.asarray(rot_rad, dtype=float)
    k = 4.0 * np.pi / wavelength_m(frequency_hz)
    p = radius_m * np.stack([-np.sin(rot), np.cos(rot)], axis=1)
    diff = t[None, :] - p
    dist = np.linalg.norm(diff, axis=1)
    unit = diff / dist[:, None]
    g_target = k[:, None] * unit
    dp_da = np.stack([-np.sin(rot), np.cos(rot)], axis=1)
    g_radius = -k * np.sum(unit * dp_da, axis=1)
    dp_drot = radius_m * np.stack([-np.cos(rot), -np.sin(rot)], axis=1)
    g_rot = -k * np.sum(unit * dp_drot, axis=1)
    sigma = np.sqrt(sigma_phase_rad**2 + (g_rot * sigma_rot_rad) ** 2)
    columns = [g_target]
    if not radius_known:
        columns.append(g_radius[:, None])
    columns.append(_offset_columns(np.asarray(channel)))
    cov = bound_covariance(np.hstack(columns), sigma, 2)
    return polar_summary(t, cov)


def polar_summary(target_xy: NDArray[np.float64], cov: NDArray[np.float64]) -> dict[str, float]:
    """Position, distance and bearing standard deviations of a user-frame target covariance.

    Bearing is measured from +y, counter-clockwise positive: ``atan2(-x, y)``.
    """
    x, y = float(target_xy[0]), float(target_xy[1])
    r = np.hypot(x, y)
    if not np.all(np.isfinite(cov)):
        inf = float("inf")
        return {"sigma_x_m": inf, "sigma_y_m": inf, "sigma_position_m": inf, "sigma_distance_m": inf, "sigma_bearing_deg": inf}
    j_dist = np.array([x / r, y / r])
    j_bear = np.array([-y / r**2, x / r**2])
    return {
        "sigma_x_m": float(np.sqrt(cov[0, 0])),
        "sigma_y_m": float(np.sqrt(cov[1, 1])),
        "sigma_position_m": float(np.sqrt(np.trace(cov))),
        "sigma_distance_m": float(np.sqrt(j_dist @ cov @ j_dist)),
        "sigma_bearing_deg": float(np.degrees(np.sqrt(j_bear @ cov @ j_bear))),
    }


def static_tag_bound(
    target_xyz: NDArray[np.float64],
    antenna_xyz: NDArray[np.float64],
    frequency_hz: NDArray[np.float64],
    channel: NDArray[np.int64],
    sigma_phase_rad: float,
    free_z: bool = False,
) -> NDArray[np.float64]:
    """CRB covariance (2x2, or 3x3 with ``free_z``) of a static tag read from known antenna
    positions (known-trajectory mode, or one instant of a fixed installation), with one unknown
    offset per channel."""
    t = np.asarray(target_xyz, dtype=float)
    a = np.asarray(antenna_xyz, dtype=float)
    k = 4.0 * np.pi / wavelength_m(frequency_hz)
    diff = t[None, :] - a
    unit = diff / np.linalg.norm(diff, axis=1)[:, None]
    n = 3 if free_z else 2
    jac = np.hstack([k[:, None] * unit[:, :n], _offset_columns(np.asarray(channel))])
    return bound_covariance(jac, np.full(a.shape[0], sigma_phase_rad), n)


def fixed_position_bound(
    tag_xyz: NDArray[np.float64],
    antenna_xyz: NDArray[np.float64],
    frequency_hz: float,
    sigma_phase_rad: float,
    reads_per_antenna: float,
) -> NDArray[np.float64]:
    """CRB covariance (2x2) of a tag position from one dwell of reads of calibrated fixed
    antennas (offsets known), ``reads_per_antenna`` reads on each antenna at one instant."""
    t = np.asarray(tag_xyz, dtype=float)
    a = np.asarray(antenna_xyz, dtype=float)
    k = 4.0 * np.pi / float(wavelength_m(frequency_hz))
    diff = t[None, :] - a
    unit = diff / np.linalg.norm(diff, axis=1)[:, None]
    jac = k * unit[:, :2]
    sigma = np.full(a.shape[0], sigma_phase_rad / np.sqrt(max(reads_per_antenna, 1e-9)))
    return bound_covariance(jac, sigma, 2)
