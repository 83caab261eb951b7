"""The session's factors, shared by every hypothesis, and what each segment adds to them.

- Reads of a SCAN, TURN or MOVE: one ``fg_rfid.factors.ArcPhase`` vector factor per segment;
  the device at ``c + a [cos psi, sin psi]``, ``psi = theta + rot_i`` + heading error, ``rot_i``
  from the smoothed IMU yaw ([P1] eq. 19), the centre walking from pose to pose during a MOVE
  ([P1] eq. 30 generalised to every read, on a smooth start-stop profile). Per-read sigma: the
  reader's phase noise, multipath (shared by the reads within a quarter wavelength of path) and
  the yaw noise through ``(d phi / d rot)^2 sigma_rot^2``; a robust loss per read.
- TURN, pauses and MOVE: ``BetweenFactorPose2`` with the IMU's heading change (its slow wander
  grows with the time between the poses); a TURN or a pause barely moves the user, a MOVE goes
  forward (large sigma along the facing from a walking-speed prior, small lateral).
- RSSI: per SCAN, the level of the reads pointing at the tag against the radar equation (40 dB
  a decade from the unknown ``p0``), which tells how much closer the user got when the walk,
  straight at the tag, leaves the phase blind to the distance.
- Priors: the first SCAN's pose at the origin facing +y (the gauge), every radius about 0.45 m
  (soft bounds of an arm) with a slow random walk between SCANs, the nuisances' priors, a weak
  prior keeping the target within reading range.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import N, P
from numpy.typing import NDArray

from fg_rfid import dense_lm
from fg_rfid.factors import (
    ArcPhase,
    ArcReads,
    Bounds,
    RssiRange,
    arc_device_positions,
    arc_phase_residual,
    rssi_range_residual,
)
from fg_rfid.handheld.factor_graph.hypotheses import Hypothesis, HypothesisBank
from fg_rfid.handheld.factor_graph.imu import HeadingWander
from fg_rfid.handheld.factor_graph.options import HandheldGraphOptions
from fg_rfid.handheld.factor_graph.reads import SegmentReads, reads_within
from fg_rfid.handheld.factor_graph.spline import BSPLINE_MEAN_SQUARE
from fg_rfid.handheld.factor_graph.variables import TARGET, UserPose, pose_vector, target_of
from fg_rfid.handheld.session import Scan
from fg_rfid.signal import circular_mean, wrap_to_pi

#: Prior sigma of a phase offset: free (any offset is possible), yet keeps the prior proper.
_FREE_SIGMA = 1e4


class SessionGraph:
    """Every factor of the session, in the order they were added.

    Args:
        options: the noise model.
        phase_wrap_rad: the reader's phase wrap (pi or 2 pi).
        target_dim: 2 (Point2 target) or 3 (Point3, with height).
        wander: the IMU's heading wander (the heading sigma of the pose links).
    """

    def __init__(self, options: HandheldGraphOptions, phase_wrap_rad: float, target_dim: int, wander: HeadingWander):
        self.options = options
        self.phase_wrap_rad = float(phase_wrap_rad)
        self.target_dim = target_dim
        self.wander = wander
        self.factors = gtsam.NonlinearFactorGraph()
        #: For every factor, the native factor it wraps (``fg_rfid.dense_lm``), or None.
        self.natives: list[Any] = []
        #: The reads of every phase factor, in the order the factors were added.
        self.phase_reads: list[ArcReads] = []
        self._rssi_started = False

    def size(self) -> int:
        """The number of factors."""
        return int(self.factors.size())

    def add(self, factor: gtsam.NonlinearFactor | Any) -> None:
        """Adds a GTSAM factor, or a native one (``fg_rfid.dense_lm.NativeFactor``) wrapped."""
        if isinstance(factor, gtsam.NonlinearFactor):
            self.factors.add(factor)
            self.natives.append(None)
        else:
            self.factors.add(dense_lm.custom_factor(factor))
            self.natives.append(factor)

    def add_gauge(self, pose: UserPose) -> None:
        """The first SCAN's pose at the origin facing +y, and the weak prior on the target."""
        p = self.options
        self.add(gtsam.PriorFactorPose2(pose.key, gtsam.Pose2(0.0, 0.0, math.pi / 2),
                                        gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
        if self.target_dim == 2:
            self.add(gtsam.PriorFactorPoint2(TARGET, np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, p.target_range_m)))
        else:
            # The third coordinate is the squared height (fg_rfid.factors.arc_phase), its prior
            # about the device's own height.
            mean, sigma = p.height_squared_prior_m2
            self.add(gtsam.PriorFactorPoint3(TARGET, np.array([0.0, 0.0, mean]), gtsam.noiseModel.Diagonal.Sigmas(
                np.array([p.target_range_m, p.target_range_m, sigma]))))

    def add_radius(self, radius_key: int, previous_key: int | None) -> None:
        """A SCAN's radius: its prior, the arm's soft bounds, and the random walk from the
        previous SCAN's radius."""
        p = self.options
        self.add(gtsam.PriorFactorVector(radius_key, np.array([p.radius_prior_m[0]]),
                                         gtsam.noiseModel.Isotropic.Sigma(1, p.radius_prior_m[1])))
        self.add(Bounds(radius_key, *p.radius_bounds_m, sigma=0.02))
        if previous_key is not None:
            self.add(gtsam.BetweenFactorVector(previous_key, radius_key, np.zeros(1),
                                               gtsam.noiseModel.Isotropic.Sigma(1, p.radius_walk_m)))

    def link(self, prev: UserPose, new: UserPose, forward_m: float, sigma_forward: float, sigma_lateral: float) -> None:
        """BetweenFactorPose2 prev -> new: ``forward_m`` along the facing, the IMU's heading change."""
        p = self.options
        dt = abs(new.t_ns - prev.t_ns) * 1e-9
        sigma_heading = math.sqrt(prev.yaw_sigma_rad**2 + new.yaw_sigma_rad**2 + self.wander.variance(dt)
                                  + math.radians(p.heading_drift_deg_per_sqrt_s) ** 2 * dt)
        measured = gtsam.Pose2(forward_m, 0.0, new.yaw_rad - prev.yaw_rad)
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_forward, sigma_lateral, sigma_heading]))
        self.add(gtsam.BetweenFactorPose2(prev.key, new.key, measured, noise))

    def add_phase(self, unwrapped: tuple[ArcReads, NDArray[np.float64]], seg: SegmentReads, anchor: UserPose,
                  radius_key: int, wobble_sigma_m: float, end: UserPose | None, bank: HypothesisBank) -> None:
        """Adds the segment's phase factor and its nuisance vector (the runs' offsets, free,
        the range wobble's and the heading error's coefficients, under their priors), and
        initialises the nuisances in every hypothesis.

        Per-read sigmas come from the bank's reference hypothesis's geometry: the rotation
        noise's effect depends on the bearing, which every hypothesis shares.
        """
        reads, rot_sigma = unwrapped
        p = self.options
        nuisance_key = N(len(self.phase_reads))
        v = bank.reference.values
        pose_a = pose_vector(v.atPose2(anchor.key))
        pose_b = pose_vector(v.atPose2(end.key)) if end is not None else None
        radius = float(v.atVector(radius_key)[0])
        _, jac = arc_phase_residual(pose_a, radius, target_of(v, self.target_dim), np.zeros(reads.n_runs), reads,
                                    pose_b=pose_b)
        sharing = reads_within(arc_device_positions(pose_a, radius, reads, pose_b), p.multipath_length_m)
        # Per-read variance: reader noise, multipath (shared by reads close along the path) and
        # the IMU's rotation error through d phi / d rot.
        sigma = np.sqrt(p.phase_sigma_rad**2 + sharing * p.multipath_rad**2 + (jac.pose_a[:, 2] * rot_sigma) ** 2)
        reads = replace(reads, sigma_rad=sigma)
        self.phase_reads.append(reads)
        self.add(ArcPhase(
            reads, anchor.key, radius_key, TARGET, nuisance_key, pose_b_key=None if end is None else end.key,
            target_dim=self.target_dim, loss=p.robust_loss, threshold=p.robust_threshold,
            wrap_rad=self.phase_wrap_rad if p.wrap_residuals else None,
        ))
        m, k, n_heading = reads.n_runs, reads.basis.shape[1], seg.heading_sigma.size
        coef_sigma = wobble_sigma_m / math.sqrt(BSPLINE_MEAN_SQUARE)
        sigmas = np.concatenate([np.full(m, _FREE_SIGMA), np.full(k, coef_sigma), seg.heading_sigma])
        self.add(gtsam.PriorFactorVector(nuisance_key, np.zeros(sigmas.size), gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
        for h in bank:
            self._initial_nuisance(h, nuisance_key, reads, anchor, radius_key, end, k + n_heading)

    def _initial_nuisance(self, h: Hypothesis, nuisance_key: int, reads: ArcReads, anchor: UserPose, radius_key: int,
                          end: UserPose | None, n_splines: int) -> None:
        """A hypothesis's initial nuisance: each run's offset the circular mean of its residuals
        (near their plain mean, so the unwrapped offsets stay), the splines at zero."""
        hv = h.values
        m = reads.n_runs
        pb = pose_vector(hv.atPose2(end.key)) if end is not None else None
        r, _ = arc_phase_residual(pose_vector(hv.atPose2(anchor.key)), float(hv.atVector(radius_key)[0]),
                                  target_of(hv, self.target_dim), np.zeros(m), reads, pose_b=pb)
        offsets = []
        for j in range(m):
            residual = r[reads.run == j]
            offsets.append(circular_mean(residual, self.phase_wrap_rad, near=float(np.mean(residual))))
        hv.insert(nuisance_key, np.concatenate([offsets, np.zeros(n_splines)]))

    def add_rssi(self, scan: Scan, seg: SegmentReads, pose: UserPose, radius_key: int, bank: HypothesisBank) -> None:
        """Adds the SCAN's RSSI against the radar equation (:func:`rssi_range_residual`): the
        median RSSI of the reads taken with the device pointing at the tag. One SCAN says little
        (the level at 1 m is unknown); across SCANs it measures how much closer the user got,
        which the phase of a walk straight at the tag cannot."""
        p = self.options
        rssi = np.asarray(scan.reads.rssi_dbm, dtype=float)
        if p.rssi_sigma_db is None or not np.isfinite(rssi).any():
            return
        v = bank.reference.values
        centre = v.atPose2(pose.key)
        target = target_of(v, self.target_dim)
        positions = ArcReads(seg.reported_rad, seg.wavenumber, seg.rot_rad, seg.run, np.ones(seg.t_s.size))
        device = arc_device_positions(pose_vector(centre), float(v.atVector(radius_key)[0]), positions)
        heading = centre.theta() + seg.rot_rad
        off = wrap_to_pi(np.arctan2(target[1] - device[:, 1], target[0] - device[:, 0]) - heading)
        pointing = (np.abs(off) < math.radians(p.rssi_beam_deg)) & np.isfinite(rssi)
        if pointing.sum() < 5:
            return
        level = float(np.median(rssi[pointing]))
        # The level's sigma: the reads' own scatter (fading, reader noise) over the independent
        # fades the device passed (about one per multipath length of its path), and a floor for
        # what scatter cannot show (the tag's orientation, the user's body).
        path = device[pointing]
        independent = max(1.0, float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))) / p.multipath_length_m)
        independent = min(independent, float(pointing.sum()))
        scatter = 1.4826 * float(np.median(np.abs(rssi[pointing] - level)))
        # A median's variance is pi/2 times a mean's.
        sigma_db = math.sqrt(0.5 * math.pi * scatter**2 / independent + p.rssi_sigma_db**2)
        self.add(RssiRange(pose.key, radius_key, TARGET, P(0), level, sigma_db, self.target_dim))
        for h in bank:
            if not h.values.exists(P(0)):
                r, _ = rssi_range_residual(pose_vector(h.values.atPose2(pose.key)), float(h.values.atVector(radius_key)[0]),
                                           target_of(h.values, self.target_dim), 0.0, level, 1.0)
                h.values.insert(P(0), np.array([float(r[0])]))
        if not self._rssi_started:
            self._rssi_started = True
            mean, spread = p.rssi_level_prior_dbm
            self.add(gtsam.PriorFactorVector(P(0), np.array([mean]), gtsam.noiseModel.Isotropic.Sigma(1, spread)))
