"""Priors of the handheld graph: a range hypothesis, soft bounds and the RSSI range of a SCAN,
each a :class:`fg_rfid.dense_lm.NativeFactor`."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fg_rfid import _kernels
from fg_rfid.dense_lm import RowScatter, key_columns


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
    r, slope = _bounds_rows(np.array([value]), np.array([lower]), np.array([upper]), np.array([sigma]))
    return r, slope[:, None]


def _bounds_rows(value: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`bounds_residual` of several bounded values at once: residuals and slopes (F,)."""
    below, above = value < lower, value > upper
    r = np.where(below, (lower - value) / sigma, np.where(above, (value - upper) / sigma, 0.0))
    return r, np.where(below, -1.0 / sigma, np.where(above, 1.0 / sigma, 0.0))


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

    @classmethod
    def batch(cls, factors: list[Bounds], index: dict[int, tuple[int, int]]) -> BoundsBatch:
        """The factors of a dense problem evaluated together (``fg_rfid.dense_lm.NativeBatch``)."""
        return BoundsBatch(factors, index)


class BoundsBatch:
    """Every :class:`Bounds` of a dense problem, vectorised: a ``fg_rfid.dense_lm.NativeBatch``."""

    def __init__(self, factors: list[Bounds], index: dict[int, tuple[int, int]]):
        self.columns = np.array([[index[f.keys[0]][0]] for f in factors], dtype=np.int64)
        self.scatter = RowScatter(self.columns)
        self.lower = np.array([f.lower for f in factors])
        self.upper = np.array([f.upper for f in factors])
        self.sigma = np.array([f.sigma for f in factors])

    def normal_equations(self, x: np.ndarray, hessian: np.ndarray, gradient: np.ndarray) -> float:
        r, slope = _bounds_rows(x[self.columns[:, 0]], self.lower, self.upper, self.sigma)
        self.scatter.add(hessian, gradient, r, slope[:, None])
        return 0.5 * float(r @ r)

    def error(self, x: np.ndarray) -> float:
        r, _ = _bounds_rows(x[self.columns[:, 0]], self.lower, self.upper, self.sigma)
        return 0.5 * float(r @ r)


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
    target = np.asarray(target, dtype=float)
    r, jac = _rssi_rows(np.asarray(pose, dtype=float)[None, :], np.array([float(radius_m)]), target[None, :],
                        np.array([float(reference_dbm)]), np.array([float(rssi_dbm)]), np.array([float(sigma_db)]),
                        closest_m)
    tdim = target.size
    return r, [jac[:, :3], jac[:, 3:4], jac[:, 4 : 4 + tdim], jac[:, 4 + tdim :]]


def _rssi_rows(pose: np.ndarray, radius_m: np.ndarray, target: np.ndarray, reference_dbm: np.ndarray,
               rssi_dbm: np.ndarray, sigma_db: np.ndarray, closest_m: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rssi_range_residual` of several SCANs at once (pose (F, 3), target (F, dim), the
    rest (F,)): residuals (F,) and Jacobians (F, 3 + 1 + dim + 1), columns pose, radius,
    target, ``P0``; one compiled loop (``fg_rfid._kernels.rssi_range_rows``)."""
    return _kernels.rssi_range_rows(np.ascontiguousarray(pose, dtype=float), np.ascontiguousarray(radius_m, dtype=float),
                                    np.ascontiguousarray(target, dtype=float),
                                    np.ascontiguousarray(reference_dbm, dtype=float),
                                    np.ascontiguousarray(rssi_dbm, dtype=float), np.ascontiguousarray(sigma_db, dtype=float),
                                    float(closest_m), BACKSCATTER_DB_PER_DECADE)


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

    @classmethod
    def batch(cls, factors: list[RssiRange], index: dict[int, tuple[int, int]]) -> RssiRangeBatch:
        """The factors of a dense problem evaluated together (``fg_rfid.dense_lm.NativeBatch``)."""
        return RssiRangeBatch(factors, index)


class RssiRangeBatch:
    """Every :class:`RssiRange` of a dense problem (one per SCAN of the window), vectorised: a
    ``fg_rfid.dense_lm.NativeBatch``."""

    def __init__(self, factors: list[RssiRange], index: dict[int, tuple[int, int]]):
        dims = {f.target_dim for f in factors}
        if len(dims) != 1:
            raise ValueError("the RSSI factors of one problem must share their target's dimension")
        self.target_dim = dims.pop()
        self.columns = key_columns(index, [k for f in factors for k in f.keys]).reshape(len(factors), -1)
        self.scatter = RowScatter(self.columns)
        self.rssi = np.array([f.rssi_dbm for f in factors])
        self.sigma = np.array([f.sigma_db for f in factors])

    def _rows(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        at = x[self.columns]
        t = 4 + self.target_dim
        return _rssi_rows(at[:, :3], at[:, 3], at[:, 4:t], at[:, t], self.rssi, self.sigma, 0.1)

    def normal_equations(self, x: np.ndarray, hessian: np.ndarray, gradient: np.ndarray) -> float:
        r, jac = self._rows(x)
        self.scatter.add(hessian, gradient, r, jac)
        return 0.5 * float(r @ r)

    def error(self, x: np.ndarray) -> float:
        r, _ = self._rows(x)
        return 0.5 * float(r @ r)

