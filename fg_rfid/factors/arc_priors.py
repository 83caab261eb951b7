"""Priors of the handheld graph: a range hypothesis, soft bounds and the RSSI range of a SCAN,
each a :class:`fg_rfid.dense_lm.NativeFactor`."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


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
    ``range = sqrt((|T - c| - a)^2 + u)`` from it (``u = z^2`` the squared height of a Point3
    target, ``fg_rfid.factors.arc_phase``); ``P0``
    the unknown level at 1 m (tag, reader, cable). Jacobians are with respect to the pose (local
    tangent space), the radius, the target and ``P0``; the horizontal part of the range is held
    at ``closest_m`` or more (a tag inside the arc would be touched).
    """
    # Scalar arithmetic: this runs for every SCAN at every linearisation.
    dx, dy = float(target[0]) - float(pose[0]), float(target[1]) - float(pose[1])
    height2 = float(target[2]) if target.size == 3 else 0.0
    centre_range = max(math.hypot(dx, dy), 1e-9)
    ux, uy = dx / centre_range, dy / centre_range
    ahead = centre_range - radius_m
    active = ahead > closest_m
    ahead = max(ahead, closest_m)
    rng = math.sqrt(max(ahead * ahead + height2, closest_m * closest_m))
    active_height = ahead * ahead + height2 > closest_m * closest_m
    active = active and active_height
    r = np.array([(rssi_dbm - reference_dbm + BACKSCATTER_DB_PER_DECADE * math.log10(rng)) / sigma_db])
    # d r / d range, and d range / d ahead = ahead / range, d range / d u = 1 / (2 range).
    slope = BACKSCATTER_DB_PER_DECADE / (math.log(10.0) * rng * sigma_db)
    along = slope * ahead / rng if active else 0.0
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    h_pose = np.array([[-along * (ux * c + uy * s), -along * (uy * c - ux * s), 0.0]])
    h_radius = np.array([[-along]])
    h_target = np.array([[along * ux, along * uy] + ([0.5 * slope / rng if active_height else 0.0] if target.size == 3 else [])])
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

