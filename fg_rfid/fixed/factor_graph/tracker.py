"""The streaming tracker: push reads, read the estimate."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import TrackPoint
from fg_rfid.factors import IntervalFactor
from fg_rfid.fixed.factor_graph.acquisition import Acquisition
from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.fixed.factor_graph.intervals import Interval, IntervalReads, StateClock
from fg_rfid.fixed.factor_graph.options import (
    LOST_MARGIN_M,
    MISFIT_MIN_READS,
    MISFIT_SIGMAS,
    UPDATE_TIMES_KEPT,
    SHORT_TRACK_S,
    WITHDRAW_STATES,
    TrackerOptions,
    tracker_options,
)
from fg_rfid.fixed.factor_graph.mirrors import (
    CHECK_EVERY_S,
    MAX_MOVES,
    MIRROR_MARGIN,
    SignalStrength,
    distinct_places,
    mirror_candidates,
)
from fg_rfid.fixed.factor_graph.runs import ChannelRuns, ReadPattern, coarse_intervals
from fg_rfid.fixed.factor_graph.seeding import ExactHyperbolaSolver, hypothesis_centres, turned_velocity
from fg_rfid.fixed.factor_graph.smoother import Smoother
from fg_rfid.fixed.factor_graph.track_factors import (
    StatePlane,
    TrackFactors,
    offset_key,
    position_key,
    velocity_key,
)
from fg_rfid.fixed.factor_graph.turns import TurnWatcher
from fg_rfid.fixed.factor_graph.windows import Batch, StartPrior, Windows, optimize
from fg_rfid.fixed.inputs import HyperbolaMap
from fg_rfid.recording.setup import Setup
from fg_rfid.recording.types import TagReads
from fg_rfid.geometry import geometry_from_setup


class FactorGraphTracker:
    """Streaming tracker of one tag from fixed antennas: push reads, read the estimate.

    Args:
        setup: the recording's setup (``Setup`` or its metadata dict) with ``antennas``,
            ``antenna_pairs``, ``area`` and optionally ``tag_height_m``, ``reference_tags``.
        epc: the tracked tag; reads of other EPCs are ignored, except reference tags'.
        model: the hyperbola map seeding each acquisition (``nn_init`` ``HyperbolaModel`` or
            anything with ``predict_distance_differences``); ``None`` uses the exact solver.
        options: tuning; keyword ``overrides`` replace single fields.

    Raises:
        GeometryError: the setup does not describe a fixed installation.
        EstimationError: an option is out of range.
    """

    def __init__(
        self,
        setup: Setup | Mapping[str, str],
        epc: str,
        model: HyperbolaMap | None = None,
        options: TrackerOptions | None = None,
        **overrides: Any,
    ):
        if isinstance(setup, Setup):
            parsed, meta = setup, setup.to_metadata()
        else:
            meta = dict(setup)
            parsed = Setup.from_metadata({"format_version": "1", "mode": "fixed", **meta})
        self.geometry = geometry_from_setup(meta)
        self.options = tracker_options(options, **overrides) if overrides else (options or TrackerOptions())
        o = self.options
        self.epc = epc.lower()
        self.wrap_rad = float(parsed.phase_wrap_rad)
        self.model: HyperbolaMap = model if model is not None else ExactHyperbolaSolver(self.geometry)
        self.calibration = PhaseOffsetCalibration(parsed.reference_tags, self.geometry.antennas, self.wrap_rad)
        antennas = {p: self.geometry.antenna_position(p) for p in self.geometry.antennas}
        self.clock = StateClock(o.state_rate_hz)
        self.plane = StatePlane(o.state_dim, float(self.geometry.tag_height_m))
        self.reads = IntervalReads(self.clock, antennas, self.wrap_rad, o.phase_sigma_rad)
        #: How densely the tag is read (measured): decides how the reads are cut into runs.
        self.pattern = ReadPattern()
        self.runs = ChannelRuns(self.geometry.pairs, self.calibration, o.run_gap_s, o.max_run_s, self.pattern)
        self.factors = TrackFactors(self.plane, self.clock, o, self.wrap_rad, self.pattern)
        self.windows = Windows(self.factors)
        #: The tag's latest RSSI: tells the pairs' hyperbolas from their mirror images.
        self.signal = SignalStrength(self.geometry)
        self.smoother = Smoother(self.clock, o.state_dim, o, self.geometry, len(parsed.reference_tags or []))
        self.acquisition = Acquisition(self.epc, self.geometry, self.calibration, self.model, self.windows,
                                       self.clock, self.plane, o, self.wrap_rad, self.pattern, self.signal)
        self.turns = TurnWatcher(self.clock, self.plane, self.smoother, self.windows, self.geometry.pairs,
                                 self.calibration, o.run_gap_s, self.pattern)
        self._ports = list(antennas)

        self._pending_k = 0
        self._pending: list[Interval] = []  # parts of the open interval
        self._last_read_ns: int | None = None
        self._track = 0  # current track; 0 before the first
        self._tracking = False
        self._k: int | None = None  # newest state of the current track
        #: the current track's first state, the newest of its acquisition window and the
        #: acquired track's number (a re-seeded track continues its predecessor's)
        self._acquired = (0, 0, 0)
        self._streak = 0  # consecutive intervals that misfit the track
        self._ahead: Interval | None = None  # the newest interval, held back one interval
        self._mirror_checked_ns: int | None = None  # the latest mirror check of the track
        #: Wall time of the latest updates (one per state, and one per track start), seconds.
        self.update_times_s: deque[float] = deque(maxlen=UPDATE_TIMES_KEPT)
        #: Counters: intervals that misfit their track, tracks lost, re-seeds at sharp turns,
        #: tracks started (all causes), tracks moved off a mirror image.
        self.misfits = 0
        self.reseeds = 0
        self.mirrors = 0
        self.losses = 0
        self.tracks = 0

    # -- public streaming API ----------------------------------------------------------

    def push(self, reads: TagReads) -> list[TrackPoint]:
        """Feeds reads (any EPCs, in time order) and returns the estimates of the states they closed.

        A state's estimate is returned when the state enters the graph: the filtered estimate
        of a tracked state, or the batch estimate of each state of an acquisition window. When
        the tracker re-seeds a track, the states of the re-seeded window come again, with
        earlier times than the last estimate returned.

        Raises:
            EstimationError: the reads are older than reads already pushed.
        """
        if len(reads) == 0:
            return []
        if self.calibration.enabled:
            self.calibration.add(reads)
        mine = (np.char.lower(reads.epc.astype(str)) == self.epc) & np.isin(reads.antenna, self._ports)
        if not np.any(mine):
            return []
        target = reads.select(mine)
        if np.any(np.diff(target.t_ns) < 0):
            target = target.select(np.argsort(target.t_ns, kind="stable"))
        self.signal.add(target)
        self.clock.start(int(target.t_ns[0]))
        step = self.clock.steps(target.t_ns)
        if step[0] < self._pending_k:
            raise EstimationError(
                f"reads pushed out of time order: t_ns={int(target.t_ns[0])} is older than reads already processed"
            )
        out: list[TrackPoint] = []
        columns = self.reads.columns(target, step)
        bounds = np.flatnonzero(np.diff(step)) + 1
        for lo, hi in zip(np.r_[0, bounds].tolist(), np.r_[bounds, step.size].tolist()):
            k = int(step[lo])
            while self._pending_k < k:
                out.extend(self._close_interval())
            self._pending.append(columns.part(k, lo, hi))
        return out

    def advance(self, t_ns: int) -> list[TrackPoint]:
        """Declares that no read older than ``t_ns`` is still to come; closes the intervals due."""
        out: list[TrackPoint] = []
        if not self.clock.started:
            return out
        while self.clock.t(self._pending_k + 1) <= t_ns:
            out.extend(self._close_interval())
        return out

    def flush(self) -> list[TrackPoint]:
        """Ends the stream: closes the open interval and settles a pending acquisition."""
        out: list[TrackPoint] = []
        if not self.clock.started:
            return out
        if self._pending:
            out.extend(self._close_interval())
        out.extend(self._settle_ahead(None))
        if self._tracking:
            turn_ns = self.turns.pending()
            if turn_ns is not None:
                out.extend(self._check_turn(turn_ns))
        if not self._tracking and self.acquisition.buffer:
            out.extend(self._try_acquire(force=True))
        return out

    def estimate(self) -> TrackPoint | None:
        """The current estimate of the newest state, with its covariance; ``None`` between tracks."""
        if not self._tracking:
            return None
        return self.smoother.point(self._track, self._k, covariance=True)

    def smoothed(self) -> list[TrackPoint]:
        """The smoothed track in time order: every state's estimate given all data so far (full
        iSAM2), or, with ``lag_s``, the fixed-lag estimate each state had when it left the window."""
        return self.smoother.smoothed()

    @property
    def num_variables(self) -> int:
        """Variables the incremental solver currently holds."""
        return self.smoother.num_variables

    @property
    def tracking(self) -> bool:
        """Whether a track is running (else the tracker waits for, or acquires, one)."""
        return self._tracking

    # -- intervals ---------------------------------------------------------------------

    def _close_interval(self) -> list[TrackPoint]:
        k = self._pending_k
        parts, self._pending = self._pending, []
        self._pending_k = k + 1
        if not parts and (
            self._last_read_ns is None or self.clock.t(k + 1) - self._last_read_ns > self.options.track_gap_s * 1e9
        ):
            out = self._settle_ahead(None)
            self._end_track()
            return out
        if parts:
            interval = Interval.join(k, parts)
            self.reads.measure_dwells(interval)
            self.pattern.observe(interval)
            self._last_read_ns = interval.last_read_ns
        else:
            interval = self.reads.interval(k, None)
        out: list[TrackPoint] = []
        if self._tracking:
            # the interval before enters the graph now, its new state's velocity seeded by
            # this interval's dwells too
            out = self._settle_ahead(interval)
        if self._tracking:
            self.runs.assign(interval)
            self._ahead = interval
            return out
        if not self.acquisition.buffer and interval.n_reads == 0:
            return out
        self.runs.assign(interval)
        self.acquisition.add(interval)
        return out + self._try_acquire()

    def _settle_ahead(self, following: Interval | None) -> list[TrackPoint]:
        """Adds the interval held back for look-ahead to the graph."""
        if self._ahead is None or not self._tracking:
            return []
        interval, self._ahead = self._ahead, None
        return self._extend(interval, following)

    # -- tracks ------------------------------------------------------------------------

    def _try_acquire(self, force: bool = False) -> list[TrackPoint]:
        decision = self.acquisition.attempt(self._track + 1, force)
        if decision.give_up:
            self._end_track()
        if decision.start is None:
            return []
        acquired = decision.start
        self._acquired = (acquired.intervals[0].k, acquired.intervals[-1].k + 1, self._track + 1)
        return self._start_track(self._track + 1, acquired.intervals, acquired.batch, acquired.solution)

    def _inside(self, k: int) -> bool:
        p = self.smoother.position(position_key(self._track, k))
        return bool(self.geometry.area.contains(float(p[0]), float(p[1]), margin_m=LOST_MARGIN_M))

    def _lose_track(self) -> None:
        """Ends a track whose reads stopped fitting it, or that left the area; the states since
        the misfit began (at least the last ``WITHDRAW_STATES``: a track runs off before its
        reads misfit), and those outside the area, are withdrawn from the smoothed track (all
        its states, for a track lost within ``SHORT_TRACK_S`` of its acquisition), and the next reads
        re-acquire."""
        if not self._withdraw_short_track(self._track):
            since = self._k - max(self._streak, WITHDRAW_STATES)
            self.smoother.withdraw(self._track, since, self.geometry.area, self.options.area_margin_m)
        self.losses += 1
        self._end_track()

    def _withdraw_short_track(self, last_track: int) -> bool:
        """Within ``SHORT_TRACK_S`` of its acquisition, a track lost or re-seeded elsewhere was
        never the tag's: every state of the acquired track and of the re-seeds that followed it
        (up to ``last_track``) is withdrawn. Returns whether it was that short."""
        first_k, acquired_k, acquired_track = self._acquired
        if self.clock.t(self._k) - self.clock.t(acquired_k) >= SHORT_TRACK_S * 1e9:
            return False
        for track in range(acquired_track, last_track + 1):
            self.smoother.withdraw(track, first_k - 1, self.geometry.area, self.options.area_margin_m)
        return True

    def _end_track(self) -> None:
        if self._tracking or self.acquisition.buffer:
            self._tracking = False
            self._streak = 0
            self._ahead = None
            self.acquisition.clear()
            self.turns.clear()
            self.runs.reset()

    def _misfit(self, interval: Interval, factor: IntervalFactor) -> bool | None:
        """Whether the interval's reads misfit the updated track: more than half of its phase
        residuals beyond ``MISFIT_SIGMAS``. A track whose intervals keep misfitting has lost
        the tag (a wrong basin of the wrapped phase) and is re-acquired.

        An interval of sparse reads (fewer than ``MISFIT_MIN_READS``) is judged by the reads of
        the pair couples it closes (the runs its links join): a read alone in its run fits any
        track (its offset takes it up), but the two reads of a couple share the misfit of the
        pair's phase difference. ``None``: the interval says nothing (no couple).
        """
        track, k, smoother = self._track, interval.k, self.smoother
        if interval.n_reads < MISFIT_MIN_READS:
            coupled = {run for link in interval.links for run in link[:2]}
            judged = np.isin(interval.run, list(coupled))
            if not judged.any():
                return None
        else:
            judged = np.ones(interval.n_reads, dtype=bool)
        offsets = np.array([smoother.offset(key) for key in factor.keys[-factor.rows.n_offsets :]])
        r = factor.read_residuals(smoother.position(position_key(track, k)),
                                  smoother.position(position_key(track, k + 1)), offsets)[judged]
        return np.count_nonzero(np.abs(r) > MISFIT_SIGMAS * self.options.phase_sigma_rad) > 0.5 * r.size

    def _check_turn(self, turn_ns: int) -> list[TrackPoint]:
        reseed = self.turns.check(self._track, turn_ns)
        if reseed is None:
            return []
        return self._reseed(reseed.intervals, reseed.positions, reseed.velocities, reseed.start)

    def _withdraw_strays(self) -> None:
        """Withdraws the states that have left the area from the tracks since the acquisition:
        a re-seed leaves the old track's earlier states tied to its tail only, which the reads
        no longer hold, and iSAM2 can carry them far off before they leave the window."""
        _, _, acquired_track = self._acquired
        for track in range(acquired_track, self._track):
            self.smoother.withdraw(track, self._k, self.geometry.area, self.options.area_margin_m)

    def _check_mirror(self) -> list[TrackPoint]:
        """Every ``CHECK_EVERY_S`` of a track: whether it follows a mirror image of the pairs'
        hyperbolas (:mod:`.mirrors`) or another wrap's hyperbolas; if so, the track is re-seeded
        where the tag is.

        The recent window's track is moved rigidly onto each of :meth:`_other_places` (the
        mirrors of its newest state, the window's whole-wrap readings, the RSSI's likely
        places); the ``MAX_MOVES`` best of those whose RSSI misfit is
        ``MIRROR_MARGIN`` below the track's are solved as batch windows, as is the track as it
        is, and the best is taken if its cost plus its RSSI misfit leads by ``MIRROR_MARGIN`` (a mirror
        fits the phase of a tag standing still as well: the signal strength decides; a track
        that walks away from the truth fits the phase worse too).
        """
        t_now = self.clock.t(self._k)
        if self._mirror_checked_ns is not None and t_now - self._mirror_checked_ns < CHECK_EVERY_S * 1e9:
            return []
        self._mirror_checked_ns = t_now
        self._withdraw_strays()
        window = self.turns.recent
        if len(window) < 2:
            return []
        track, smoother, plane_z = self._track, self.smoother, self.plane.plane_z
        ks = [iv.k for iv in window] + [window[-1].k + 1]
        positions = np.array([smoother.position(position_key(track, k)) for k in ks])
        velocities = np.array([smoother.velocity(velocity_key(track, k)) for k in ks])
        times = np.array([self.clock.t(k) for k in ks], dtype=float)
        now = self.signal.misfit(times, positions, plane_z)
        if now is None or now < MIRROR_MARGIN:
            return []
        moves = []
        for place in self._other_places(window, times, positions):
            shift = place - positions[-1, :2]
            there = self.signal.misfit(times, positions, plane_z, shift)
            if there is not None and now - there >= MIRROR_MARGIN:
                moves.append((there, shift))
        if not moves:
            return []
        trial = self.windows.window(track, coarse_intervals(window, self.geometry.pairs, self.calibration,
                                                            self.options.run_gap_s, self.pattern))
        stay, _, _ = self.windows.solve(trial, positions, velocities)
        # several places near each other fit the signal strength alike: the phase picks one
        best = None
        for there, shift in sorted(moves, key=lambda m: m[0])[:MAX_MOVES]:
            moved_here = positions.copy()
            moved_here[:, :2] += shift
            move, _, _ = self.windows.solve(trial, moved_here, velocities)
            if best is None or move + there < best[0]:
                best = (move + there, moved_here)
        total, moved = best
        if total > stay + now - MIRROR_MARGIN:
            return []
        self.mirrors += 1
        # re-seeded this soon, the acquisition took the wrong place, as for a track lost this soon
        self._withdraw_short_track(track)
        # the new track's first state as sure as the old one's, where the mirror puts it
        start = (moved[0], smoother.marginal(position_key(track, ks[0])), velocities[0],
                 smoother.marginal(velocity_key(track, ks[0])))
        return self._reseed(window, moved, velocities, start)

    def _other_places(self, window: Sequence[Interval], times: NDArray, positions: NDArray
                      ) -> list[NDArray[np.float64]]:
        """Where else the tag may be than at the window's newest position: the mirror images of
        it (the same distance differences), the positions of every whole-wrap reading of the
        window's pair differences (the acquisition's hypotheses: a track that took a wrong
        wrap follows a hyperbola beside the tag's, which no mirror of its own position
        reaches), and where the RSSI alone puts the tag (:meth:`~.mirrors.SignalStrength.likely_places`).
        With sparse reads only the mirrors: the reads do not align into pair differences, and
        an antenna's mean RSSI over a few reads, shadowed by the crowd's bodies, points
        anywhere (a museum's twelve visitors: 0.18 m mean error with the mirrors alone, 0.28 m
        with the RSSI's places)."""
        xy = positions[-1, :2]
        mirrors = mirror_candidates(self.geometry, xy)
        if not self.pattern.several_per_dwell:
            return mirrors
        readings = hypothesis_centres(window, self.epc, self.geometry, self.calibration, self.model, self.wrap_rad,
                                      self.options.area_margin_m)
        signal = self.signal.likely_places(times, positions, self.plane.plane_z, self.geometry.area)
        return distinct_places(xy, mirrors + readings + signal)

    def _reseed(self, window: Sequence[Interval], positions: NDArray, velocities: NDArray, start: StartPrior
                ) -> list[TrackPoint]:
        """Starts a new track over ``window`` from the given trajectory, tied to the old track at
        the window's first state; its estimates replace the old track's from there on."""
        self.runs.reset()
        intervals = []
        for interval in window:
            copy = replace(interval, links=[], new_runs=[])
            self.runs.assign(copy)
            intervals.append(copy)
        track = self._track + 1
        batch = self.windows.batch(self.windows.window(track, intervals), positions, velocities, start)
        x, _ = optimize(batch)
        self.reseeds += 1
        return self._start_track(track, intervals, batch, x)

    # -- incremental updates -----------------------------------------------------------

    def _start_track(
        self, track: int, intervals: Sequence[Interval], batch: Batch, solution: NDArray[np.float64]
    ) -> list[TrackPoint]:
        """Puts a solved window into the solver as a new track."""
        smoother, stamp, t = self.smoother, self.clock.stamp, self.clock.t
        smoother.start()
        ks = [iv.k for iv in intervals] + [intervals[-1].k + 1]
        stamps = {}
        for k in ks:
            stamps[position_key(track, k)] = stamps[velocity_key(track, k)] = stamp(t(k))
        smoother.live_runs = {}
        for interval in intervals:
            for run in np.unique(interval.run).tolist():
                smoother.live_runs[run] = interval.last_read_ns
        for run, t_ns in smoother.live_runs.items():
            stamps[offset_key(run)] = stamp(t_ns)
        tic = time.perf_counter()
        smoother.retire(t(ks[-1]))
        if not smoother.update([*batch.priors, *batch.window.factors], batch.window.values(solution), stamps):
            self._end_track()
            return []
        self.update_times_s.append(time.perf_counter() - tic)
        smoother.hold(track, ks)
        smoother.reorder()
        self._track, self._tracking, self._k, self._streak = track, True, ks[-1], 0
        self.tracks += 1
        self.turns.clear()
        for interval in intervals:
            self.turns.remember(interval, self._k)
        for k in ks:
            smoother.store_covariance(track, k)
        return [smoother.point(track, k) for k in ks]

    def _extend(self, interval: Interval, following: Interval | None = None) -> list[TrackPoint]:
        """Adds the state at the interval's end and the interval's factor: one iSAM2 update."""
        tic = time.perf_counter()
        smoother, stamp = self.smoother, self.clock.stamp
        track, k = self._track, interval.k
        p_k = smoother.position(position_key(track, k))
        v_k = smoother.velocity(velocity_key(track, k))
        v_next = turned_velocity([interval] if following is None else [interval, following], p_k, v_k,
                                 self.clock, self.plane.plane_z)
        p_next = p_k + 0.5 * (v_k + v_next) * self.clock.dt_s
        # a link to a run that already left the fixed-lag window cannot be added
        live = smoother.live_runs
        interval.links = [
            link for link in interval.links if all(run in live or run in interval.new_runs for run in link[:2])
        ]
        factor, run_ids = self.factors.interval_factor(track, interval)
        values = gtsam.Values()
        values.insert(position_key(track, k + 1), p_next)
        values.insert(velocity_key(track, k + 1), v_next)
        graph = [self.factors.motion_factor(track, k)]
        if self.plane.dim == 3:
            graph.append(self.factors.height_prior(position_key(track, k + 1)))
        if factor is not None:
            self.factors.initial_offsets(interval, factor, p_k, p_next, values)
            graph.append(factor)
        t_new = self.clock.t(k + 1)
        stamps = {position_key(track, k + 1): stamp(t_new), velocity_key(track, k + 1): stamp(t_new)}

        read_runs = set(interval.run.tolist())
        for run in run_ids:
            if run in read_runs:
                live[run] = interval.last_read_ns
            stamps[offset_key(run)] = stamp(live.setdefault(run, t_new))
        smoother.retire(t_new)
        if not smoother.update(graph, values, stamps):
            self.losses += 1
            self._end_track()
            return []
        smoother.hold(track, [k + 1])
        self._k = k + 1
        self.turns.remember(interval, self._k)
        smoother.store_covariance(track, k + 1)
        point = smoother.point(track, k + 1)
        self.update_times_s.append(time.perf_counter() - tic)
        misfit = None if factor is None else self._misfit(interval, factor)
        if misfit is not None:
            self._streak = self._streak + 1 if misfit else 0
        self.misfits += self._streak > 0
        if self._streak >= self.options.lost_intervals or not self._inside(k + 1):
            self._lose_track()
            return [point]
        turn_ns = self.turns.watch(track, self._k)
        out = [point] + ([] if turn_ns is None else self._check_turn(turn_ns))
        return out + (self._check_mirror() if self._tracking else [])
