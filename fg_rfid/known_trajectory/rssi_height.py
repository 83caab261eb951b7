"""The tag's height from what antennas at several heights hear: RSSI, beside the phase.

Why the phase alone places the height poorly: each antenna port has its own phase offset, so
the height shows only through each antenna's slant range (from the curvature of its own phase
history) and their differences over the antennas' span of heights; on the robot drives the
phase height errors are 1.7 times the horizontal ones (comparisons/results/known_trajectory_robot).
RSSI carries the height without any phase offset: antennas at three heights see a tag on a
shelf at different elevation angles and distances, so they hear it at different strengths.

Model, for read ``i`` of antenna port ``a`` near its boresight (the reads whose horizontal
angle off boresight is within ``window_deg``, where the azimuth pattern is nearly the same for
every port: they stand at one place in plan and face one way)::

    rssi_i = P_tag + G_a - c (e_i - tilt)^2 - 40 log10 d_i + noise         [dB]

- ``P_tag``: the tag's own level (its chip, its orientation, what it is stuck on), shared by
  the ports; it is eliminated by centring each tag's per-port residuals over the ports.
- ``G_a``: the port's gain (reader, cable, antenna) relative to the lowest port: a constant of
  the platform.
- ``c (e - tilt)^2``: the antenna's two-way power pattern in elevation ``e`` (the angle above
  the antenna's horizontal plane), quadratic in dB near its peak (a Gaussian beam).
- ``40 log10 d``: the two-way spreading of a backscatter link (the tag re-radiates what it
  receives, so power falls as ``d^-4``).

A port's mean residual over its reads averages the fading of single reads; what is left
(``sigma_db``, per port mean) is mostly each tag's multipath and its placement. The platform's
constants (``G_a``, ``c``, ``tilt``, ``sigma_db``) are calibrated by :func:`calibrate` on
tags of known position, on another drive of the same platform
(``comparisons/known_trajectory_robot.py`` does so leave one drive out).

Fusion (:func:`fuse_height`): a one-dimensional profile over the height. The phase solution is
a Gaussian ``N(p_hat, Sigma)`` (its marginal covariance with the systematic error added); along
z, its horizontal part follows the conditional mean ``h(z) = h_hat + Sigma_hz / Sigma_zz (z - z_hat)``;
the RSSI's log-likelihood at ``(h(z), z)`` times the phase's Gaussian in z gives the height's
posterior on a grid, whose mean and variance are reported (the RSSI's own information on the
horizontal position is left out: the phase is far sharper there).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from fg_rfid.errors import EstimationError
from fg_rfid.known_trajectory.track import AntennaTrack
from fg_rfid.recording import TagReads

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Step of the height profile (m): far below the spread of the height's posterior.
PROFILE_STEP_M = 0.01
#: The profile spans the antennas' heights widened by this (m) each way, and the phase's
#: height this many of its sigmas each way.
PROFILE_MARGIN_M = 0.5
PROFILE_SPAN_SIGMAS = 6.0
#: At most this many heights (a coarser step where the phase's sigma is metres).
PROFILE_MAX_POINTS = 4000
#: Starting curvature of the elevation pattern (dB per rad^2): a two-way pattern 6 dB down at
#: 45 degrees, about a patch antenna's.
INITIAL_CURVATURE_DB = 10.0
#: Two-way spreading of a backscatter link, dB per decade of distance.
SPREADING_DB_PER_DECADE = 40.0


@dataclass(frozen=True)
class RssiHeightModel:
    """A platform's RSSI against the tag's elevation (see the module docstring).

    Attributes:
        port_gain_db: ``((port, G_a), ...)``, the lowest port's 0.
        elevation_curvature_db: ``c``, dB per squared radian of elevation off the pattern's peak.
        tilt_rad: the elevation of the pattern's peak.
        sigma_db: standard deviation of a port's mean residual.
        window_deg: reads farther off boresight, in the horizontal plane, are not used.
    """

    port_gain_db: tuple[tuple[int, float], ...]
    elevation_curvature_db: float
    tilt_rad: float
    sigma_db: float
    window_deg: float = 30.0

    @property
    def ports(self) -> list[int]:
        return [p for p, _ in self.port_gain_db]


@dataclass(frozen=True)
class _PortReads:
    """The reads one tag's RSSI height uses: near boresight, with RSSI, on a modelled port."""

    rssi_db: FloatArray
    xyz: FloatArray
    port_index: IntArray  # index into the model's ports
    n_ports: int


def _port_reads(ports: Sequence[int], window_deg: float, reads: TagReads, track: AntennaTrack,
                position: FloatArray) -> _PortReads:
    index = {p: i for i, p in enumerate(ports)}
    keep = np.isfinite(reads.rssi_dbm) & np.isin(reads.antenna, list(ports))
    keep &= track.off_boresight_rad(position) <= np.radians(window_deg)
    port_index = np.array([index[int(p)] for p in reads.antenna[keep]], dtype=np.int64)
    return _PortReads(reads.rssi_dbm[keep], track.xyz[keep], port_index, len(ports))


def _centred_residuals(curvature_db: float, tilt_rad: float, gain_db: FloatArray, reads: _PortReads,
                       points: FloatArray) -> FloatArray:
    """``(M, ports)``: each port's mean residual for a tag at each of ``points`` ``(M, 3)``,
    centred over the ports that have reads (the tag's own level eliminated); NaN for a port
    without reads."""
    delta = points[:, None, :] - reads.xyz[None, :, :]
    horizontal = np.hypot(delta[..., 0], delta[..., 1])
    distance = np.maximum(np.sqrt(horizontal**2 + delta[..., 2] ** 2), 1e-3)
    elevation = np.arctan2(delta[..., 2], horizontal)
    predicted = -curvature_db * (elevation - tilt_rad) ** 2 - SPREADING_DB_PER_DECADE * np.log10(distance)
    residual = reads.rssi_db[None, :] - predicted - gain_db[reads.port_index][None, :]
    one_hot = (reads.port_index[:, None] == np.arange(reads.n_ports)[None, :]).astype(float)
    count = one_hot.sum(axis=0)
    means = np.where(count > 0, (residual @ one_hot) / np.maximum(count, 1.0), np.nan)
    return means - np.nanmean(means, axis=1, keepdims=True)


def calibrate(tags: Sequence[tuple[TagReads, AntennaTrack, FloatArray]], window_deg: float = 30.0) -> RssiHeightModel:
    """The platform's :class:`RssiHeightModel` from tags of known position (least squares).

    Args:
        tags: ``(reads, track, position (3,))`` of each tag, every read with a known antenna
            (``fg_rfid.known_trajectory.looks.usable_reads``, no RSSI cut: a cut would bias the
            weaker ports' means up).
        window_deg: see :class:`RssiHeightModel`.

    Raises:
        EstimationError: fewer than two ports with reads near boresight, or too few tags.
    """
    ports = sorted({int(p) for reads, _, _ in tags for p in np.unique(reads.antenna[np.isfinite(reads.rssi_dbm)])})
    prepared = [(_port_reads(ports, window_deg, reads, track, p), np.asarray(p, dtype=float)[None, :]) for reads, track, p in tags]
    prepared = [(pr, p) for pr, p in prepared if np.count_nonzero(np.bincount(pr.port_index, minlength=len(ports))) >= 2]
    n_params = len(ports) + 1  # curvature, tilt and every port's gain but the first
    if len(ports) < 2 or len(prepared) <= n_params:
        raise EstimationError(
            f"calibrating the RSSI height model needs tags read near boresight by at least two antenna ports "
            f"(got {len(prepared)} tags on ports {ports})"
        )

    def residuals(theta: FloatArray) -> FloatArray:
        gain = np.concatenate([[0.0], theta[2:]])
        r = np.concatenate([_centred_residuals(theta[0], theta[1], gain, pr, p).ravel() for pr, p in prepared])
        return r[np.isfinite(r)]

    # Started from a broad beam on boresight; the tilt bounded to the antenna's front half-space
    # (from a flat start the tilt has no gradient and wanders off to a far, meaningless minimum).
    start = np.concatenate([[INITIAL_CURVATURE_DB], np.zeros(n_params - 1)])
    lower = np.concatenate([[0.0, -np.pi / 2], np.full(n_params - 2, -np.inf)])
    upper = np.concatenate([[np.inf, np.pi / 2], np.full(n_params - 2, np.inf)])
    solution = least_squares(residuals, start, bounds=(lower, upper))
    r = solution.fun
    # Each tag's centring takes one degree of freedom, the model its parameters.
    dof = r.size - len(prepared) - n_params
    theta = solution.x
    return RssiHeightModel(
        port_gain_db=tuple((p, float(g)) for p, g in zip(ports, np.concatenate([[0.0], theta[2:]]))),
        elevation_curvature_db=float(theta[0]),
        tilt_rad=float(theta[1]),
        sigma_db=float(np.sqrt(np.sum(r**2) / max(dof, 1))),
        window_deg=window_deg,
    )


def _ports_heard(reads: _PortReads) -> int:
    return int(np.count_nonzero(np.bincount(reads.port_index, minlength=reads.n_ports)))


def height_log_likelihood(model: RssiHeightModel, reads: TagReads, track: AntennaTrack, points: FloatArray,
                          window_centre: FloatArray) -> FloatArray:
    """``(M,)``: the RSSI's log-likelihood (up to a constant) of a tag at each of ``points``,
    from the reads within ``window_deg`` of boresight towards ``window_centre``; 0 everywhere
    when fewer than two ports have such reads (no height information)."""
    return _log_likelihood(model, _port_reads(model.ports, model.window_deg, reads, track, window_centre), points)


def _log_likelihood(model: RssiHeightModel, port_reads: _PortReads, points: FloatArray) -> FloatArray:
    if _ports_heard(port_reads) < 2:
        return np.zeros(points.shape[0])
    gain = np.array([g for _, g in model.port_gain_db])
    r = _centred_residuals(model.elevation_curvature_db, model.tilt_rad, gain, port_reads, points)
    return -0.5 * np.nansum(r**2, axis=1) / model.sigma_db**2


def fuse_height(model: RssiHeightModel, reads: TagReads, track: AntennaTrack, position: FloatArray,
                covariance: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The phase solution ``N(position, covariance)`` (3-D) combined with the RSSI's height.

    Returns:
        ``(position (3,), covariance (3, 3))`` of the posterior: the height's mean and
        variance on the profile's grid, the horizontal position moved along its conditional
        mean, its covariance the conditional one plus the height's spread carried through;
        the phase solution itself where fewer than two ports read the tag near boresight.
    """
    port_reads = _port_reads(model.ports, model.window_deg, reads, track, position)
    if _ports_heard(port_reads) < 2:
        return position, covariance
    var_z = float(covariance[2, 2])
    # The grid covers the antennas' heights and the phase's own spread, so neither truncates.
    spread = PROFILE_SPAN_SIGMAS * np.sqrt(var_z)
    low = min(float(np.min(track.xyz[:, 2])) - PROFILE_MARGIN_M, float(position[2]) - spread)
    high = max(float(np.max(track.xyz[:, 2])) + PROFILE_MARGIN_M, float(position[2]) + spread)
    z = np.linspace(low, high, min(int(np.ceil((high - low) / PROFILE_STEP_M)) + 1, PROFILE_MAX_POINTS))
    step = float(z[1] - z[0])
    gain = covariance[:2, 2] / var_z  # the horizontal position's regression on the height
    points = np.column_stack([position[None, :2] + np.outer(z - position[2], gain), z])
    log_posterior = _log_likelihood(model, port_reads, points) - 0.5 * (z - position[2]) ** 2 / var_z
    weight = np.exp(log_posterior - np.max(log_posterior))
    weight /= np.sum(weight)
    mean = float(np.sum(weight * z))
    # The grid's own resolution bounds the variance from below (a posterior narrower than a step).
    variance = max(float(np.sum(weight * (z - mean) ** 2)), step**2 / 12.0)
    fused = np.array([*(position[:2] + gain * (mean - position[2])), mean])
    conditional = covariance[:2, :2] - np.outer(covariance[:2, 2], covariance[2, :2]) / var_z
    out = np.empty((3, 3))
    out[:2, :2] = conditional + variance * np.outer(gain, gain)
    out[:2, 2] = out[2, :2] = variance * gain
    out[2, 2] = variance
    return fused, out
