"""The bank of range hypotheses: one SCAN barely observes a far target's distance, so a small
bank spans it (a range-parameterised bank: each hypothesis adds a log-normal prior on the first
SCAN's distance), weighted by its Laplace evidence. Hypotheses merge when they converge
together and are dropped when the data rule them out; each holds its own solution of the
shared graph."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from fg_rfid import dense_lm
from fg_rfid.errors import EstimationError
from fg_rfid.factors import ArcReads, LogRangePrior, arc_phase_residual
from fg_rfid.handheld.factor_graph.options import HandheldGraphOptions
from fg_rfid.handheld.factor_graph.reads import SegmentReads
from fg_rfid.handheld.factor_graph.variables import TARGET, UserPose, pose_vector, target_of
from fg_rfid.handheld.scan_ls import fit_scan


@dataclass
class Hypothesis:
    """One member of the bank: a range hypothesis for the first SCAN (its anchor prior) and its
    own solution of the shared graph, with its evidence weight and joint covariance of the
    target and the latest SCAN's pose."""

    values: gtsam.Values
    anchor: LogRangePrior
    range_m: float
    prior_cost: float = 0.0
    #: The active graph: the window's factors, the summary of older ones, the anchor.
    graph: gtsam.NonlinearFactorGraph = field(default_factory=gtsam.NonlinearFactorGraph)
    #: For every factor of ``graph``, its native factor or None (see ``SessionGraph.natives``).
    natives: list[Any] = field(default_factory=list)
    n_factors: int = 0
    summary: list[Any] = field(default_factory=list)
    summary_error: float = 0.0
    window_start: int = 0
    error: float = 0.0
    log_weight: float = 0.0
    weight: float = 1.0
    covariance: NDArray[np.float64] = field(default_factory=lambda: np.zeros((5, 5)))
    #: The same joint covariance with the phase factors' information taken from their
    #: residuals (``uncertainty.sandwich_covariance``): what the estimates report. The weights,
    #: merging and the window's summaries stay on the model's ``covariance``.
    reported_covariance: NDArray[np.float64] = field(default_factory=lambda: np.zeros((5, 5)))
    #: The measurements' shares of the last sandwich (``uncertainty.Blocks``), at ``values``:
    #: a summary of the window's older factors reuses them.
    sandwich_blocks: dict[int, Any] = field(default_factory=dict)


class HypothesisBank:
    """The hypotheses, their initial values for every new variable, and their weights.

    Args:
        options: the graph's options (the bank's range grid, pruning and merging).
        target_dim: 2 (Point2 target) or 3 (Point3, with height).
    """

    def __init__(self, options: HandheldGraphOptions, target_dim: int):
        self.options = options
        self.target_dim = target_dim
        self.members: list[Hypothesis] = []
        #: Initial values of the poses and radii added before the bank started (a first SCAN
        #: too weak to fit), dead-reckoned from the gauge; every hypothesis starts from them.
        self.pending = gtsam.Values()

    @property
    def started(self) -> bool:
        """A SCAN has been fitted and the hypotheses exist."""
        return bool(self.members)

    def __iter__(self) -> Iterator[Hypothesis]:
        return iter(self.members)

    def __len__(self) -> int:
        return len(self.members)

    @property
    def reference(self) -> Hypothesis:
        """The first hypothesis: the most likely once the bank has been weighed (it is kept
        sorted by weight)."""
        return self.members[0]

    def target(self, h: Hypothesis) -> NDArray[np.float64]:
        """The hypothesis's target."""
        return target_of(h.values, self.target_dim)

    # -- the first SCAN -------------------------------------------------------------------

    def place_gauge(self, pose: UserPose, radius_key: int) -> None:
        """The first SCAN's pose (the gauge: the origin, facing +y) and radius, before any
        hypothesis exists."""
        self.pending.insert(pose.key, gtsam.Pose2(0.0, 0.0, math.pi / 2))
        self.pending.insert(radius_key, np.array([self.options.radius_prior_m[0]]))

    def start(self, pose: UserPose, reads: ArcReads) -> None:
        """The hypotheses at the first SCAN that has reads to fit (normally the first SCAN):
        the single-scan fit's bearing at every distance of ``range_hypotheses_m`` from that
        SCAN's pose, each held there by a log-normal range prior.

        A weak first SCAN without a usable run does not start the bank: its reads cannot say
        where the tag is, and a bank spread over bearings would lose all but
        ``max_hypotheses`` of its members to the cap at the first pruning, on no evidence. The
        bank starts at the first SCAN it can fit instead, from the poses dead-reckoned until
        then (``pending``), and the earlier SCANs report no estimate.
        """
        p = self.options
        try:
            fit = fit_scan(reads.phase_rad, reads.rot_rad, 4.0 * np.pi / reads.wavenumber,
                           radius_m=p.radius_prior_m[0], run=reads.run)
            bearing = math.radians(fit.bearing_deg)
        except EstimationError:
            bearing = 0.0
        at = self.pending.atPose2(pose.key)
        centre_xy = np.array([at.x(), at.y()])
        # From the user frame (facing +y) to the pose's; the identity at the gauge.
        turn = at.theta() - math.pi / 2
        to_world = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
        for d in p.range_hypotheses_m:
            values = gtsam.Values(self.pending)
            xy = centre_xy + to_world @ np.array([-d * math.sin(bearing), d * math.cos(bearing)])
            values.insert(TARGET, xy if self.target_dim == 2 else np.array([xy[0], xy[1], p.height_squared_prior_m2[0]]))
            # Each hypothesis is a proper prior on the target's position: log-normal in range and
            # uniform in bearing, p(T) = N(log r; log d, s) / (2 pi r^2). Its -log is
            # 0.5 ((log r - log d + 2 s^2) / s)^2 + 2 log d + const: a log-normal factor centred
            # at d exp(-2 s^2), plus a constant that enters the hypothesis's weight. The range is
            # from the starting SCAN's dead-reckoned centre (the origin when it is the first).
            centre = d * math.exp(-2.0 * p.range_sigma_log**2)
            anchor = LogRangePrior(TARGET, centre_xy, centre, p.range_sigma_log, self.target_dim)
            hypothesis = Hypothesis(values, anchor, d, prior_cost=2.0 * math.log(d))
            hypothesis.graph.add(dense_lm.custom_factor(anchor))
            hypothesis.natives.append(anchor)
            self.members.append(hypothesis)

    # -- initial values of new variables --------------------------------------------------

    def _initial_values(self) -> list[gtsam.Values]:
        """Where new variables' initial values go: every hypothesis's values, or the pending
        ones before the bank has started."""
        return [h.values for h in self.members] if self.members else [self.pending]

    def extend_pose(self, prev: UserPose, pose: UserPose, forward_m: float = 0.0) -> None:
        """Every hypothesis's new pose: ``forward_m`` ahead of the previous one, turned by the
        IMU's heading change."""
        step = gtsam.Pose2(forward_m, 0.0, pose.yaw_rad - prev.yaw_rad)
        for values in self._initial_values():
            values.insert(pose.key, values.atPose2(prev.key).compose(step))

    def extend_radius(self, prev_key: int, key: int) -> None:
        """Every hypothesis's new SCAN radius: the previous SCAN's."""
        for values in self._initial_values():
            values.insert(key, np.array([float(values.atVector(prev_key)[0])]))

    def predicted_phases(self, seg: SegmentReads, anchor: UserPose, radius_key: int,
                         end: UserPose | None) -> list[NDArray[np.float64]]:
        """The phase every hypothesis (that knows the anchor pose) predicts at the segment's
        reads, offsets aside."""
        n = seg.t_s.size
        arc = ArcReads(phase_rad=seg.reported_rad, wavenumber=seg.wavenumber, rot_rad=seg.rot_rad,
                       run=np.zeros(n, dtype=np.int64), sigma_rad=np.ones(n), fraction=seg.fraction, basis=seg.basis,
                       heading_basis=seg.heading_basis)
        predictions = []
        for h in self.members:
            v = h.values
            if not v.exists(anchor.key):
                continue
            pose_b = pose_vector(v.atPose2(end.key)) if end is not None else None
            r, _ = arc_phase_residual(pose_vector(v.atPose2(anchor.key)), float(v.atVector(radius_key)[0]),
                                      self.target(h), np.zeros(1), arc, pose_b=pose_b)
            predictions.append(seg.reported_rad - r)
        return predictions

    def refine_step(self, prev: UserPose, end: UserPose, radius_key: int, reads: ArcReads, step_prior: float) -> None:
        """Every hypothesis's MOVE end pose, at the step length that best explains the MOVE's
        unwrapped phase (:meth:`_step_search`)."""
        for h in self.members:
            step = self._step_search(h, prev, radius_key, reads, step_prior)
            h.values.update(end.key, h.values.atPose2(prev.key).compose(
                gtsam.Pose2(step, 0.0, end.yaw_rad - prev.yaw_rad)))

    def _step_search(self, h: Hypothesis, prev: UserPose, radius_key: int, reads: ArcReads,
                     step_prior: float) -> float:
        """Initial step length for a hypothesis: the one that best explains the MOVE's
        unwrapped phase within each run ([P1] eq. 30, with every read of the step), on a grid."""
        pose_a = h.values.atPose2(prev.key)
        radius = float(h.values.atVector(radius_key)[0])
        target = self.target(h)
        steps = np.linspace(0.0, max(2.5 * step_prior, 1.5), 76)
        facing = np.array([math.cos(pose_a.theta()), math.sin(pose_a.theta())])
        heading = pose_a.theta() + reads.rot_rad
        device = (np.array([pose_a.x(), pose_a.y()]) + radius * np.stack([np.cos(heading), np.sin(heading)], axis=1))
        # (steps, reads, 2): the centre walks along the facing by step * fraction.
        assert reads.fraction is not None
        walked = device[None, :, :] + (steps[:, None, None] * reads.fraction[None, :, None]) * facing
        d = np.linalg.norm(target[:2] - walked, axis=2)
        r = reads.phase_rad[None, :] - reads.wavenumber[None, :] * d
        counts = np.bincount(reads.run).astype(float)
        onehot = np.zeros((reads.run.size, counts.size))
        onehot[np.arange(reads.run.size), reads.run] = 1.0
        centred = r - ((r @ onehot) / counts) @ onehot.T
        return float(steps[int(np.argmin(np.sum(centred**2, axis=1)))])

    # -- weights ----------------------------------------------------------------------------

    def weigh(self, h: Hypothesis) -> None:
        """The hypothesis's log weight from its solution (``error``, ``covariance``): the Laplace
        evidence, exp(-error) sqrt(det Sigma), with the full covariance's determinant
        approximated by the target's (the rest of the graph is alike in every hypothesis)."""
        sign, logdet = np.linalg.slogdet(h.covariance[: self.target_dim, : self.target_dim])
        h.log_weight = -(h.error + h.summary_error) - h.prior_cost + 0.5 * logdet if sign > 0 else -math.inf

    def prune_and_merge(self) -> None:
        """Drops the ruled-out hypotheses (failed, or ``prune_log_weight`` below the best) and
        those that coincide with a likelier one; sorts the rest by weight and normalises.

        Raises:
            EstimationError: no hypothesis is left.
        """
        p = self.options
        alive = [h for h in self.members if math.isfinite(h.log_weight)]
        if not alive:
            raise EstimationError("the factor graph did not converge for any hypothesis")
        alive.sort(key=lambda h: -h.log_weight)
        best = alive[0].log_weight
        kept: list[Hypothesis] = []
        for h in alive:
            if h.log_weight < best - p.prune_log_weight:
                continue
            t = self.target(h)[:2]
            if any(self._same_mode(t, h.covariance[:2, :2], self.target(k)[:2], k.covariance[:2, :2]) for k in kept):
                continue
            kept.append(h)
        self.members = kept[: p.max_hypotheses]
        total = np.logaddexp.reduce([h.log_weight for h in self.members])
        for h in self.members:
            h.weight = float(math.exp(h.log_weight - total))

    def settled(self, h: Hypothesis) -> bool:
        """The hypothesis knows its target well enough (to ``linear_fraction`` of its distance)
        for old factors' linearisation to hold, so they may be summarised."""
        spread = math.sqrt(max(np.linalg.eigvalsh(h.covariance[:2, :2])[-1], 0.0))
        return spread < self.options.linear_fraction * max(float(np.linalg.norm(self.target(h)[:2])), 0.5)

    def _same_mode(self, a: NDArray[np.float64], cov_a: NDArray[np.float64], b: NDArray[np.float64],
                   cov_b: NDArray[np.float64]) -> bool:
        """Two hypotheses found the same solution: each target lies within the other's sigma."""
        limit = self.options.merge_mahalanobis**2
        return _mahalanobis2(a - b, cov_a) < limit and _mahalanobis2(a - b, cov_b) < limit


def _mahalanobis2(delta: NDArray[np.float64], cov: NDArray[np.float64]) -> float:
    try:
        return float(delta @ np.linalg.solve(cov, delta))
    except np.linalg.LinAlgError:
        return math.inf
