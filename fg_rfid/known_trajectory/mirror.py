"""The two sides of a straight pass.

An antenna that moves on a straight line sees only a tag's distance from that line: the tag and
its mirror image across the line explain the phase equally well. What tells them apart is the
beam: the antenna faces one side (its boresight, ``yaw_rad`` on ``/device/pose``), and reads
taken facing the tag are stronger than reads taken facing away from it.

Both places are kept as hypotheses. Each is scored by the factor graph's phase cost at its own
optimum and by how well the beam explains the reads' RSSI::

    rssi_i = c_port + G(theta_i(p)) - 40 log10 d_i(p) + e_i,    e_i ~ N(0, sigma_rssi^2)

with ``G`` the cosine beam in dB (``back_gain_db`` behind the antenna), ``c_port`` fitted per
port and ``sigma_rssi`` the residual scatter of the better place. The probability of the other
side is the logistic of the two log-likelihoods' difference; where it stays above
``ambiguous_probability`` the estimate says so, and its covariance is the two-place mixture's,
so its sigma covers both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fg_rfid.known_trajectory.coherence import beam_gain
from fg_rfid.known_trajectory.track import AntennaTrack

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: A pass is straight when its antenna positions stray less than this from their line (m).
STRAIGHT_RMS_M = 0.05
#: Floor of the RSSI residual scatter (dB): readers report RSSI in 0.5 dB steps.
MIN_RSSI_SIGMA_DB = 0.5


@dataclass(frozen=True)
class SideHypothesis:
    """The other side of a straight pass.

    Attributes:
        position: where the other side's optimum lies (the tag's dimension).
        probability: its probability against the reported place.
        log_odds_phase: the phase cost's share of the log-odds for the reported place.
        log_odds_beam: the beam's (RSSI) share.
    """

    position: FloatArray
    probability: float
    log_odds_phase: float
    log_odds_beam: float


def straight_line(xy: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """``(point, unit direction, rms distance)`` of the least-squares line through ``xy``."""
    centre = xy.mean(axis=0)
    _, _, vt = np.linalg.svd(xy - centre, full_matrices=False)
    direction = vt[0]
    normal = np.array([-direction[1], direction[0]])
    return centre, direction, float(np.sqrt(np.mean(((xy - centre) @ normal) ** 2)))


def mirror_across(point: FloatArray, centre: FloatArray, direction: FloatArray) -> FloatArray:
    """``point`` (2 or 3 components) reflected across the horizontal line ``centre + t direction``."""
    out = np.array(point, dtype=float)
    normal = np.array([-direction[1], direction[0]])
    out[:2] = point[:2] - 2.0 * float((point[:2] - centre) @ normal) * normal
    return out


def rssi_misfit(
    point: FloatArray, track: AntennaTrack, rssi_dbm: FloatArray, port: IntArray, half_width_rad: float, back_gain_db: float
) -> FloatArray:
    """RSSI residuals of the beam-and-range model at ``point``, ``c_port`` fitted per port."""
    p = np.append(point, track.xyz[:, 2].mean())[:3] if point.size == 2 else point
    d = np.maximum(np.linalg.norm(track.xyz - p[None, :], axis=1), 0.05)
    gain = np.maximum(beam_gain(track.off_boresight_rad(p), half_width_rad), 10.0 ** (back_gain_db / 20.0))
    predicted = 20.0 * np.log10(gain) - 40.0 * np.log10(d)
    residual = rssi_dbm - predicted
    for q in np.unique(port):
        on = port == q
        residual[on] -= residual[on].mean()
    return residual


def side_log_odds(
    best: FloatArray,
    other: FloatArray,
    track: AntennaTrack,
    rssi_dbm: FloatArray,
    port: IntArray,
    half_width_rad: float,
    back_gain_db: float,
) -> float:
    """Log-likelihood ratio of ``best`` over ``other`` from the RSSI alone."""
    ok = np.isfinite(rssi_dbm)
    if not np.any(ok):
        return 0.0
    t = track.select(ok)
    r_best = rssi_misfit(best, t, rssi_dbm[ok], port[ok], half_width_rad, back_gain_db)
    r_other = rssi_misfit(other, t, rssi_dbm[ok], port[ok], half_width_rad, back_gain_db)
    sigma2 = max(float(np.mean(r_best**2)), MIN_RSSI_SIGMA_DB**2)
    return float(np.sum(r_other**2 - r_best**2) / (2.0 * sigma2))


def mixture_covariance(
    position: FloatArray, covariance: FloatArray, other: FloatArray, other_covariance: FloatArray, probability: float
) -> FloatArray:
    """Covariance of the two-place mixture about ``position`` (the reported, likelier place)."""
    delta = other - position
    return (1.0 - probability) * covariance + probability * (other_covariance + np.outer(delta, delta))
