"""What the graph reports: the hypotheses' mixture as a per-SCAN estimate (distance, bearing
and their sigmas relative to the user at the SCAN) and as the smoothed target.

Sigmas come from each hypothesis's joint covariance of the target and the current pose through
the Jacobian of (distance, bearing), plus the spread between the hypotheses; the facing's own
uncertainty (the IMU yaw the SCAN started with), which the phase cannot see, is added. The
per-SCAN covariance is the sandwich of ``uncertainty`` (the measurements' information taken
from their residuals); the smoothed target's is the model's marginal on the whole graph.
Bearings are counter-clockwise positive, a target to the left positive (docs/conventions.md).
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import ScanEstimate, TargetEstimate
from fg_rfid.handheld.factor_graph.hypotheses import Hypothesis, HypothesisBank
from fg_rfid.handheld.factor_graph.variables import TARGET, ScanRecord, UserPose
from fg_rfid.signal import wrap_deg, wrap_to_pi


def distance_bearing_jacobian(target_xy: NDArray[np.float64], pose: gtsam.Pose2) -> tuple[float, float, NDArray[np.float64]]:
    """``(distance, bearing_rad, J)``: the target's distance and bearing from a user pose and
    their Jacobian (2, 5) with respect to ``[T (2), pose (3, local tangent space)]``."""
    c = np.array([pose.x(), pose.y()])
    r = np.array([[math.cos(pose.theta()), -math.sin(pose.theta())], [math.sin(pose.theta()), math.cos(pose.theta())]])
    v = target_xy[:2] - c
    dist = float(np.hypot(v[0], v[1]))
    bearing = float(wrap_to_pi(math.atan2(v[1], v[0]) - pose.theta()))
    dd = v / max(dist, 1e-9)
    db = np.array([-v[1], v[0]]) / max(dist**2, 1e-12)
    jac = np.zeros((2, 5))
    jac[0, :2], jac[0, 2:4] = dd, -dd @ r
    jac[1, :2], jac[1, 2:4], jac[1, 4] = db, -db @ r, -1.0
    return dist, bearing, jac


def user_frame_jacobian(target_xy: NDArray[np.float64], pose: gtsam.Pose2) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The target in the user's frame (user at the origin facing +y) and its Jacobian (2, 5)
    with respect to ``[T (2), pose (3, local)]``."""
    phi = math.pi / 2 - pose.theta()
    rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    v = target_xy[:2] - np.array([pose.x(), pose.y()])
    p = rot @ v
    jac = np.zeros((2, 5))
    jac[:, :2] = rot
    facing = np.array([[math.cos(pose.theta()), -math.sin(pose.theta())], [math.sin(pose.theta()), math.cos(pose.theta())]])
    jac[:, 2:4] = -rot @ facing
    jac[:, 4] = -np.array([-p[1], p[0]])
    return p, jac


class Readout:
    """The bank's estimates.

    Args:
        bank: the hypotheses.
        report: ``mean`` reports the mixture's mean distance and bearing, ``mode`` the most
            likely hypothesis's (sigmas are the mixture's either way).
    """

    def __init__(self, bank: HypothesisBank, report: str = "mean"):
        self.bank = bank
        self.report = report

    def scan_estimate(self, record: ScanRecord) -> ScanEstimate:
        """The estimate relative to the user at ``record``'s SCAN: the Gaussian mixture's mean
        (or mode) and its spread (each hypothesis's marginal plus the spread between them)."""
        if not len(self.bank):
            raise EstimationError("no SCAN yet: the factor graph has no estimate")
        parts = [self._hypothesis_estimate(h, record) for h in self.bank]
        w = np.array([h.weight for h in self.bank])
        ref_bearing = parts[0][1]
        db = np.array([[d, ref_bearing + float(wrap_to_pi(b - ref_bearing))] for d, b, *_ in parts])
        mean_db = w @ db
        cov_db = sum(wi * (c + np.outer(x - mean_db, x - mean_db)) for wi, x, (_, _, c, _, _) in zip(w, db, parts))
        users = np.array([pu for *_, pu, _ in parts])
        mean_user = w @ users
        cov_user = sum(wi * (c + np.outer(x - mean_user, x - mean_user)) for wi, x, (*_, c) in zip(w, users, parts))
        if self.report == "mode":
            mean_db = db[0]
        return ScanEstimate(
            scan=record.index, t_ns=record.t_end_ns, distance_m=float(mean_db[0]),
            bearing_deg=float(wrap_deg(math.degrees(mean_db[1]))),
            sigma_distance_m=math.sqrt(max(cov_db[0, 0], 0.0)),
            sigma_bearing_deg=math.degrees(math.sqrt(max(cov_db[1, 1], 0.0))), covariance=cov_user,
        )

    def target(self, first_pose: UserPose) -> TargetEstimate:
        """The target in the frame of the user at the first SCAN: the mixture's mean and
        covariance from each hypothesis's marginal on its (smoothed) graph, with the first
        facing's own uncertainty."""
        if not len(self.bank):
            raise EstimationError("no SCAN yet: the factor graph has no estimate")
        w = np.array([h.weight for h in self.bank])
        targets = np.array([self.bank.target(h) for h in self.bank])
        mean = w @ targets
        covs = [self._target_covariance(h) for h in self.bank]
        cov = sum(wi * (c + np.outer(x - mean, x - mean)) for wi, x, c in zip(w, targets, covs))
        tangential = np.array([-mean[1], mean[0]])
        cov[:2, :2] += first_pose.yaw_sigma_rad**2 * np.outer(tangential, tangential)
        return TargetEstimate(
            # The third coordinate is the squared height: z is its size (the sign is not observed).
            x=float(mean[0]), y=float(mean[1]), z=math.sqrt(max(float(mean[2]), 0.0)) if mean.size == 3 else None,
            sigma_x=math.sqrt(cov[0, 0]), sigma_y=math.sqrt(cov[1, 1]), frame="first_scan", covariance=cov[:2, :2],
        )

    def _target_covariance(self, h: Hypothesis) -> NDArray[np.float64]:
        """The target's marginal covariance on the hypothesis's smoothed graph; where GTSAM
        finds that system indeterminate (seen on simulated approach walks that end next to the
        tag, where the smoothed solution of an unlikely hypothesis degenerates), the marginal of the last windowed solve, which the
        per-SCAN estimates report."""
        try:
            return gtsam.Marginals(h.graph, h.values).marginalCovariance(TARGET)
        except RuntimeError:
            n = self.bank.target_dim
            return np.array(h.covariance[:n, :n], dtype=float)

    def _hypothesis_estimate(self, h: Hypothesis, record: ScanRecord
                             ) -> tuple[float, float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(distance, bearing, cov (distance, bearing), target in the user frame, its cov)``
        of one hypothesis relative to the user at ``record``'s SCAN."""
        pose = h.values.atPose2(record.pose.key)
        target = self.bank.target(h)
        dist, bearing, jac = distance_bearing_jacobian(target, pose)
        p_user, jac_user = user_frame_jacobian(target, pose)
        full = h.reported_covariance
        cov = full if self.bank.target_dim == 2 else np.delete(np.delete(full, 2, 0), 2, 1)
        facing_var = record.pose.yaw_sigma_rad**2
        cov_db = jac @ cov @ jac.T + np.diag([0.0, facing_var])
        tangential = np.array([-p_user[1], p_user[0]])
        cov_user = jac_user @ cov @ jac_user.T + facing_var * np.outer(tangential, tangential)
        return dist, bearing, cov_db, p_user, cov_user
