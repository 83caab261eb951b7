"""``HandheldGraph``, the streaming estimator: segments in, an estimate after every SCAN.

It holds its collaborators and feeds them: the IMU (:class:`YawTrack`, :class:`HeadingWander`),
the segments' reads (:func:`segment_reads`, :func:`unwrap_segment`), the shared factors
(:class:`SessionGraph`), the hypothesis bank (:class:`HypothesisBank`), the per-hypothesis
solver (:class:`HypothesisSmoother`) and the readout (:class:`Readout`).
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np
from gtsam.symbol_shorthand import A, X

from fg_rfid.errors import EstimationError, SessionError
from fg_rfid.estimate import LocateResult, ScanEstimate, TargetEstimate
from fg_rfid.factors import ArcReads
from fg_rfid.handheld.factor_graph.graph import SessionGraph
from fg_rfid.handheld.factor_graph.hypotheses import HypothesisBank
from fg_rfid.handheld.factor_graph.imu import HeadingWander, YawTrack
from fg_rfid.handheld.factor_graph.options import HandheldGraphOptions
from fg_rfid.handheld.factor_graph.readout import Readout
from fg_rfid.handheld.factor_graph.reads import SegmentReads, segment_reads
from fg_rfid.handheld.factor_graph.smoother import HypothesisSmoother
from fg_rfid.handheld.factor_graph.uncertainty import sandwich_covariance
from fg_rfid.handheld.factor_graph.unwrap import bearing_grid_predictions, unwrap_segment
from fg_rfid.handheld.factor_graph.variables import TARGET, ScanRecord, UserPose
from fg_rfid.handheld.session import Move, Scan, Session, Turn, session_from_recording
from fg_rfid.options import with_overrides
from fg_rfid.recording.types import YawSamples
from fg_rfid.signal import TWO_PI


class HandheldGraph:
    """The streaming estimator: feed segments in time order, read the estimate after a SCAN.

    ``add_scan`` returns the estimate available once the SCAN ended (the device's display);
    ``target()`` is the smoothed target in the first SCAN's frame. TURN and MOVE segments need
    the session's IMU yaw (``Session.yaw``, given once here or with each segment) to turn
    reads into device headings.

    Args:
        options: the noise model and solver settings.
        phase_wrap_rad: the reader's phase wrap (pi or 2 pi).
        yaw: the session's unwrapped IMU yaw; a streaming caller passes it, grown, with each
            segment instead.

    Example::

        graph = HandheldGraph()
        for it in session:
            estimate = graph.add_scan(it.scan, session.yaw)
            if it.turn: graph.add_turn(it.turn, session.yaw)
            if it.move: graph.add_move(it.move, session.yaw)
        target = graph.target()
    """

    def __init__(self, options: HandheldGraphOptions | None = None, phase_wrap_rad: float = TWO_PI,
                 yaw: YawSamples | None = None):
        self.options = options or HandheldGraphOptions()
        self.phase_wrap_rad = float(phase_wrap_rad)
        p = self.options
        target_dim = 3 if p.estimate_height else 2
        self.wander = HeadingWander(p.imu_wander_deg, p.imu_wander_time_s, p.imu_wander_knot_s)
        self.graph = SessionGraph(p, self.phase_wrap_rad, target_dim, self.wander)
        self.bank = HypothesisBank(p, target_dim)
        self.smoother = HypothesisSmoother(self.graph, p)
        self.readout = Readout(self.bank, p.report)
        self.scans: list[ScanRecord] = []
        self.estimates: list[ScanEstimate] = []
        self.update_times_s: list[float] = []
        self._poses: list[UserPose] = []
        self._last_end_ns: int | None = None
        self._yaw: YawTrack | None = None
        self._smoothed_at = -1
        self._yaw_track(yaw)

    # -- inputs ---------------------------------------------------------------------------

    def _yaw_track(self, yaw: YawSamples | None) -> YawTrack | None:
        if yaw is not None and (self._yaw is None or len(yaw) != self._yaw.yaw.size):
            noise = None if self.options.imu_noise_deg is None else math.radians(self.options.imu_noise_deg)
            self._yaw = YawTrack(yaw, self.options.yaw_bandwidth_s, noise)
        return self._yaw

    def _new_pose(self, t_ns: int, yaw_rad: float, yaw_sigma: float) -> UserPose:
        pose = UserPose(X(len(self._poses)), int(t_ns), float(yaw_rad), float(yaw_sigma))
        self._poses.append(pose)
        return pose

    def _anchor(self) -> UserPose:
        if not self._poses:
            raise SessionError("a TURN or MOVE came before the first SCAN: a session starts with a SCAN")
        return self._poses[-1]

    def _reads(self, seg: Scan | Turn | Move, anchor: UserPose, yaw: YawTrack | None,
               rot_rad: np.ndarray | None, moving: bool) -> SegmentReads | None:
        return segment_reads(seg, anchor, yaw, rot_rad, moving, self.options.wobble_knot_s, self.wander)

    def _unwrap(self, seg: SegmentReads, anchor: UserPose, radius_key: int,
                end: UserPose | None) -> tuple[ArcReads, np.ndarray] | None:
        if self.bank.started:
            predictions = self.bank.predicted_phases(seg, anchor, radius_key, end)
        else:
            p = self.options
            predictions = bearing_grid_predictions(seg, p.radius_prior_m[0], p.range_hypotheses_m)
        return unwrap_segment(seg, predictions, self.phase_wrap_rad, self.options.min_run_reads)

    # -- segments -----------------------------------------------------------------------------

    def add_scan(self, scan: Scan, yaw: YawSamples | None = None) -> ScanEstimate:
        """Adds a SCAN, solves, and returns the estimate relative to the user at this SCAN.

        A SCAN without a run of ``min_run_reads`` reads (a weak one, or one with no read at
        all) adds only its pose, linked to the previous one, and its radius; its estimate is
        the graph's at that pose, with the graph's own uncertainty, flagged weak (so is any
        ``Scan.weak`` SCAN's). Until a SCAN can be fitted the bank has not started
        (:meth:`HypothesisBank.start`) and the estimate's distance and bearing are null.

        Args:
            scan: the SCAN (``session.py``).
            yaw: the session's unwrapped IMU yaw; without it the SCAN's own ``rot_rad`` is used
                (unsmoothed, 2 deg per read assumed).

        Raises:
            EstimationError: the solver fails.
        """
        start = time.perf_counter()
        p = self.options
        first_factor = self.graph.size()
        track = self._yaw_track(yaw)
        facing, facing_sigma = scan.yaw_start_rad, math.radians(2.0)
        if track is not None:
            lo = self._last_end_ns if self._last_end_ns is not None else scan.t_start_ns - int(1e9)
            still = track.still(lo, scan.t_start_ns)
            if still is None:
                fitted, sig = track.fit(np.array([scan.t_start_ns]), scan.t_start_ns, scan.t_end_ns)
                still = (float(fitted[0]), float(sig[0]))
            facing, facing_sigma = still
        prev = self._poses[-1] if self._poses else None
        pose = self._new_pose(scan.t_start_ns, facing, facing_sigma)
        radius_key = A(len(self.scans))
        previous_radius = self.scans[-1].radius_key if self.scans else None
        if prev is None:
            self.graph.add_gauge(pose)
            self.bank.place_gauge(pose, radius_key)
        else:
            self.graph.link(prev, pose, 0.0, p.turn_shift_m, p.turn_shift_m)
            self.bank.extend_pose(prev, pose)
            self.bank.extend_radius(previous_radius, radius_key)
        self.graph.add_radius(radius_key, previous_radius)
        seg = self._reads(scan, pose, track, scan.rot_rad, moving=False)
        unwrapped = None if seg is None else self._unwrap(seg, pose, radius_key, None)
        if unwrapped is not None and not self.bank.started:
            self.bank.start(pose, unwrapped[0])
        self.scans.append(ScanRecord(scan.index, int(scan.t_end_ns), pose, radius_key, first_factor))
        if unwrapped is not None:
            self.graph.add_phase(unwrapped, seg, pose, radius_key, p.wobble_m, None, self.bank)
        if seg is not None and self.bank.started:
            self.graph.add_rssi(scan, seg, pose, radius_key, self.bank)
        self._last_end_ns = int(scan.t_end_ns)
        if self.bank.started:
            self._solve()
        estimate = self.estimate()
        estimate.weak = scan.weak or unwrapped is None
        self.estimates.append(estimate)
        self.update_times_s.append(time.perf_counter() - start)
        return estimate

    def add_turn(self, turn: Turn, yaw: YawSamples | None = None) -> None:
        """Adds a TURN: the IMU's heading change, and its reads (the device swings with the body).

        Args:
            turn: the TURN (``session.py``).
            yaw: the session's unwrapped IMU yaw (or the one given before); without any, the
                TURN's angle links the poses and its reads, whose headings are unknown, are left out.
        """
        p = self.options
        track = self._yaw_track(yaw)
        prev = self._anchor()
        if track is not None:
            end_yaw, end_sigma = track.fit(np.array([turn.t_end_ns]), turn.t_start_ns, turn.t_end_ns)
            pose = self._new_pose(turn.t_end_ns, float(end_yaw[0]), float(end_sigma[0]))
        else:
            pose = self._new_pose(turn.t_end_ns, prev.yaw_rad + turn.turn_rad, math.radians(p.imu_wander_deg))
        self.graph.link(prev, pose, 0.0, p.turn_shift_m, p.turn_shift_m)
        self.bank.extend_pose(prev, pose)
        radius_key = self.scans[-1].radius_key
        # Before the bank has started there is no hypothesis to unwrap the reads around and
        # to initialise their offsets from: they are left out.
        seg = self._reads(turn, prev, track, None, moving=False) if track is not None and self.bank.started else None
        unwrapped = None if seg is None else self._unwrap(seg, prev, radius_key, None)
        if unwrapped is not None:
            self.graph.add_phase(unwrapped, seg, prev, radius_key, p.wobble_m, None, self.bank)
        self._last_end_ns = int(turn.t_end_ns)

    def add_move(self, move: Move, yaw: YawSamples | None = None) -> None:
        """Adds a MOVE: a forward step of unknown length, measured by the phase of its reads.

        Args:
            move: the MOVE (``session.py``).
            yaw: the session's unwrapped IMU yaw (or the one given before); without any, the
                device is taken as held straight ahead and the step's heading change as measured.
        """
        p = self.options
        track = self._yaw_track(yaw)
        prev = self._anchor()
        if track is not None:
            end_yaw, end_sigma = track.fit(np.array([move.t_end_ns]), move.t_start_ns, move.t_end_ns)
            pose = self._new_pose(move.t_end_ns, float(end_yaw[0]), float(end_sigma[0]))
        else:
            pose = self._new_pose(move.t_end_ns, prev.yaw_rad + move.heading_change_rad, math.radians(p.imu_wander_deg))
        step_prior = p.walk_speed_m_s[0] * move.duration_s
        sigma_step = p.walk_speed_m_s[1] * move.duration_s + 0.1
        self.graph.link(prev, pose, step_prior, sigma_step, p.walk_lateral_frac * step_prior + p.turn_shift_m)
        self.bank.extend_pose(prev, pose, step_prior)
        radius_key = self.scans[-1].radius_key
        # Before the bank has started, the step's reads are left out (see add_turn).
        seg = self._reads(move, prev, track, None, moving=True) if self.bank.started else None
        unwrapped = None if seg is None else self._unwrap(seg, prev, radius_key, pose)
        if unwrapped is not None:
            self.bank.refine_step(prev, pose, radius_key, unwrapped[0], step_prior)
            wobble = math.hypot(p.walk_wobble_m, p.walk_wobble_frac * step_prior)
            self.graph.add_phase(unwrapped, seg, prev, radius_key, wobble, pose, self.bank)
        self._last_end_ns = int(move.t_end_ns)

    # -- inference ------------------------------------------------------------------------------

    def _solve(self) -> None:
        """Brings every hypothesis up to date with the new factors, weighs the hypotheses by
        their evidence, drops the ruled-out and merges the coinciding; once the bank has
        settled, summarises the factors older than the last ``window_scans`` iterations."""
        p = self.options
        keys = [TARGET, self.scans[-1].pose.key]
        solutions = {}
        for h in self.bank:
            try:
                solutions[id(h)] = solution = self.smoother.update(h)
                h.covariance = solution.covariance(keys)
                self.bank.weigh(h)
            except RuntimeError:
                # An indeterminate system or a failed solve rules the hypothesis out.
                h.log_weight = -math.inf
        self.bank.prune_and_merge()
        # The reported covariance only of the hypotheses kept: the weights, pruning and merging
        # use the model's, and the sandwich costs as much as a solve.
        for h in (h for h in self.bank if id(h) in solutions):
            try:
                h.sandwich_blocks = {}
                h.reported_covariance = sandwich_covariance(h.graph, h.natives, solutions[id(h)], keys,
                                                            p.residual_correlation_m, h.sandwich_blocks)
            except RuntimeError:
                h.log_weight = -math.inf
        if any(h.log_weight == -math.inf for h in self.bank):
            self.bank.prune_and_merge()
        if p.window_scans is not None and len(self.scans) > p.window_scans:
            for h in self.bank:
                if self.bank.settled(h):
                    self.smoother.marginalize(h, self.scans[-p.window_scans].first_factor)

    def smooth(self) -> None:
        """Re-solves every hypothesis on the whole graph (every read of the session), from its
        current estimate: the smoothed solution that ``target()`` reports."""
        if self._smoothed_at == self.graph.size():
            return
        for h in self.bank:
            self.smoother.smooth(h)
        self._smoothed_at = self.graph.size()

    def estimate(self) -> ScanEstimate:
        """The current estimate relative to the user at the latest SCAN, with its sigmas.

        The hypotheses form a Gaussian mixture; the estimate is the mixture's mean and its
        sigmas the mixture's spread (each hypothesis's marginal plus the spread between them).
        ``sigma_bearing_deg`` includes the uncertainty of the facing itself (the IMU yaw the
        SCAN started with), which the phase data cannot see. Before any SCAN could be fitted
        the bank has not started: the distance and bearing are null, the estimate weak.
        """
        if not self.scans:
            raise EstimationError("no SCAN yet: the factor graph has no estimate")
        record = self.scans[-1]
        if not self.bank.started:
            return ScanEstimate(scan=record.index, t_ns=record.t_end_ns, distance_m=None, bearing_deg=None, weak=True)
        return self.readout.scan_estimate(record)

    def target(self) -> TargetEstimate:
        """The smoothed target in the frame of the user at the first SCAN (the mixture's mean
        and covariance; the first facing's own uncertainty included)."""
        if not self.bank.started:
            raise EstimationError("no SCAN could be fitted yet: the factor graph has no estimate")
        self.smooth()
        return self.readout.target(self._poses[0])


def run_session(session: Session, options: HandheldGraphOptions | None = None) -> HandheldGraph:
    """Runs the factor graph over a whole session; returns the graph with its estimates."""
    if not session.iterations:
        raise SessionError("the session has no SCAN: a handheld session starts with a SCAN")
    graph = HandheldGraph(options, session.phase_wrap_rad)
    for it in session.iterations:
        graph.add_scan(it.scan, session.yaw)
        if it.turn is not None:
            graph.add_turn(it.turn, session.yaw)
        if it.move is not None:
            graph.add_move(it.move, session.yaw)
    return graph


def graph_options(overrides: dict[str, Any]) -> HandheldGraphOptions:
    """:class:`HandheldGraphOptions` from keyword options: ``params=HandheldGraphOptions(...)``
    to start from, and field names to override.

    Raises:
        EstimationError: an option names no field.
    """
    overrides = dict(overrides)
    base = overrides.pop("params", None)
    return with_overrides(HandheldGraphOptions, base, overrides, "factor-graph", EstimationError)


def locate_factor_graph(recording: Any, epc: str | None = None, **options: Any) -> LocateResult:
    """Method ``fg`` of ``fg-rfid locate`` on a handheld recording.

    Args:
        recording: a :class:`Session`, an open ``Recording`` or a path to one.
        epc: the target (default: the setup's ``target_epc`` or the only EPC read).
        **options: :class:`HandheldGraphOptions` fields, or ``params=HandheldGraphOptions(...)``.

    Returns:
        ``LocateResult`` (method ``fg``, mode ``handheld``): one estimate per SCAN, each the
        estimate available once that SCAN ended, and the smoothed target in the
        ``first_scan`` frame (``None`` when no SCAN could be fitted); ``runtime_s`` is the
        estimator's own time.

    Raises:
        RecordingError, SessionError: the recording cannot be split into segments.
        EstimationError: an unknown option, or the solver fails.
    """
    graph_opts = graph_options(options)
    if isinstance(recording, Session):
        session = recording
    else:
        if isinstance(recording, (str, os.PathLike)):
            from fg_rfid.recording import open_recording

            recording = open_recording(recording)
        session = session_from_recording(recording, epc)
    start = time.perf_counter()
    graph = run_session(session, graph_opts)
    # A walk whose every SCAN was too weak to fit has per-SCAN estimates (null) and no target.
    target = graph.target() if graph.bank.started else None
    runtime = time.perf_counter() - start
    return LocateResult(method="fg", mode="handheld", epc=session.epc, runtime_s=runtime,
                        estimates=list(graph.estimates), target=target)
