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
from scipy import sparse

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


def fixed_track_bound(
    t_s: NDArray[np.float64],
    antenna_xyz: NDArray[np.float64],
    frequency_hz: NDArray[np.float64],
    tag_xyz: NDArray[np.float64],
    moving: NDArray[np.bool_],
    offset_group: NDArray[np.int64],
    sigma_phase_rad: float,
    state_dt_s: float = 0.1,
    step_sigma_m: float = 0.2,
) -> NDArray[np.float64]:
    """CRB of a moving tag's track from every read of a fixed installation, the phase offsets
    unknown where the reader's calibration is unknown.

    The track is a state (x, y) every ``state_dt_s`` (a read between two states sees their
    linear interpolation); consecutive states are tied by a weak prior, a step of
    ``step_sigma_m`` standard deviation (0.2 m in 0.1 s: a brisk walk), so that a stretch
    without reads has a finite, large bound instead of none; the bound is then a Bayesian one
    (the posterior's floor for an estimator that knows that much of the motion). Reads of
    static tags at known places (``moving`` false: reference tags) inform only the offsets. The
    tag's height is taken as known.

    Args:
        t_s: (n,) read times, seconds.
        antenna_xyz: (n, 3) the reading antenna of each read.
        frequency_hz: (n,) each read's carrier.
        tag_xyz: (n, 3) the true position of the read tag at the read.
        moving: (n,) whether the read is of the tracked tag.
        offset_group: (n,) the unknown offset (an (antenna, carrier) pair) each read carries, or
            -1 for a read whose offset is known (a calibrated reader).
        sigma_phase_rad: read noise.
        state_dt_s: spacing of the track's states.
        step_sigma_m: standard deviation of the step between consecutive states.

    Returns:
        (k,) root of the trace of each state's 2x2 bound, metres, for the states from the first
        read of the tag to its last.
    """
    t = np.asarray(t_s, dtype=float)
    moving = np.asarray(moving, dtype=bool)
    group = np.asarray(offset_group, dtype=np.int64)
    k = 4.0 * np.pi / wavelength_m(np.asarray(frequency_hz, dtype=float))
    diff = np.asarray(tag_xyz, dtype=float) - np.asarray(antenna_xyz, dtype=float)
    grad = k[:, None] * diff[:, :2] / np.linalg.norm(diff, axis=1)[:, None]
    t0 = t[moving].min()
    u = (t - t0) / state_dt_s
    n_states = int(np.floor(u[moving].max())) + 2
    n_offsets = int(group.max()) + 1 if group.size and group.max() >= 0 else 0
    cols = 2 * n_states + n_offsets
    # each read touches at most two states and one offset: a sparse Jacobian, and its normal
    # matrix, small (2 per state plus the offsets), made dense
    rows = np.flatnonzero(moving)
    state = np.minimum(np.floor(u[rows]).astype(np.int64), n_states - 2)
    w = u[rows] - state
    unknown = np.flatnonzero(group >= 0)
    entries = [(rows, 2 * state + d, (1.0 - w) * grad[rows, d]) for d in range(2)]
    entries += [(rows, 2 * (state + 1) + d, w * grad[rows, d]) for d in range(2)]
    entries.append((unknown, 2 * n_states + group[unknown], np.ones(unknown.size)))
    r, c, v = (np.concatenate(parts) for parts in zip(*entries))
    jac = sparse.csr_matrix((v, (r, c)), shape=(t.size, cols))
    fisher = (jac.T @ jac).toarray() / sigma_phase_rad**2
    # the step prior: (p_{j+1} - p_j) / step_sigma, x and y apart
    step = np.arange(n_states - 1)
    prior = 1.0 / step_sigma_m**2
    for d in range(2):
        a, b = 2 * step + d, 2 * (step + 1) + d
        np.add.at(fisher, (a, a), prior)
        np.add.at(fisher, (b, b), prior)
        np.add.at(fisher, (a, b), -prior)
        np.add.at(fisher, (b, a), -prior)
    try:
        cov = np.linalg.inv(fisher)
    except np.linalg.LinAlgError:
        return np.full(n_states, np.inf)
    if not np.all(np.isfinite(cov)) or np.linalg.cond(fisher) > 1e14:  # offsets the reads cannot tell apart
        return np.full(n_states, np.inf)
    diag = np.diag(cov)[: 2 * n_states].reshape(n_states, 2)
    return np.sqrt(np.maximum(diag.sum(axis=1), 0.0))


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
