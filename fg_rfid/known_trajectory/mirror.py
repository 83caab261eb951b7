"""The two sides of a straight pass.

An antenna that moves on a straight line sees only a tag's distance from that line: the tag and
its mirror image across the line explain the phase equally well. What tells them apart is the
beam: the antenna faces one side (its boresight, ``yaw_rad`` on ``/device/pose``), and reads
taken facing the tag are stronger than reads taken facing away from it.

Both places are kept as hypotheses. Each is scored by the factor graph's phase cost at its own
optimum and by how well the beam explains that the reads were heard at all: a reader hears a
tag in proportion to the power its antenna sends it, so each read ``i`` adds

    log P(read i | p) = G(theta_i(p)) ln(10) / 10 + const

with ``G`` the beam's power gain in dB towards ``p`` (a cosine taper of ``beam_half_width_deg``,
floored at ``back_gain_db`` behind the antenna). The probability of the other side is the
logistic of the difference of the two log-likelihoods; where it stays above
``ambiguous_probability`` (an antenna whose back lobe is as strong as its front,
``back_gain_db = 0``, cannot tell the sides apart), the estimate says so, and its covariance is
the two-place mixture's, so its sigma covers both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fg_rfid.known_trajectory.coherence import beam_gain
from fg_rfid.known_trajectory.track import AntennaTrack

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: A pass is straight enough for a mirror image to explain its phase when its antenna
#: positions stray less than this from their line (m); the mirror's own optimum is then found
#: by the solver from the reflected point, so a lane that bends a little still counts.
STRAIGHT_RMS_M = 0.25


@dataclass(frozen=True)
class SideHypothesis:
    """The other side of a straight pass.

    Attributes:
        position: where the other side's optimum lies (the tag's dimension).
        probability: its probability against the reported place.
        log_odds_phase: the phase cost's share of the log-odds for the reported place.
        log_odds_beam: the beam's share.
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


def beam_gain_db(point: FloatArray, track: AntennaTrack, half_width_rad: float, back_gain_db: float) -> FloatArray:
    """Power gain (dB) of each read's antenna towards ``point``, floored at ``back_gain_db``."""
    amplitude = beam_gain(np.cos(track.off_boresight_rad(point)), half_width_rad)
    floor = 10.0 ** (back_gain_db / 20.0)
    return 20.0 * np.log10(np.maximum(amplitude, floor)) if back_gain_db < 0 else np.zeros(track.xyz.shape[0])


def side_log_odds(best: FloatArray, other: FloatArray, track: AntennaTrack, half_width_rad: float, back_gain_db: float) -> float:
    """Log-likelihood ratio of ``best`` over ``other`` from the beam alone (module docstring)."""
    gain = beam_gain_db(best, track, half_width_rad, back_gain_db) - beam_gain_db(other, track, half_width_rad, back_gain_db)
    return float(np.sum(gain) * np.log(10.0) / 10.0)


def mixture_covariance(
    position: FloatArray, covariance: FloatArray, other: FloatArray, other_covariance: FloatArray, probability: float
) -> FloatArray:
    """Covariance of the two-place mixture about ``position`` (the reported, likelier place)."""
    delta = other - position
    return (1.0 - probability) * covariance + probability * (other_covariance + np.outer(delta, delta))
