"""Acquisition: the first seconds of a track, where hypotheses from the pairs' hyperbolas are
solved as batch windows and the data choose one."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.fixed.factor_graph.intervals import Interval, StateClock
from fg_rfid.fixed.factor_graph.mirrors import SignalStrength
from fg_rfid.fixed.factor_graph.options import COARSE_ITERATIONS, LOST_MARGIN_M, MAX_SPEED_M_S, TrackerOptions
from fg_rfid.fixed.factor_graph.runs import ReadPattern, coarse_intervals
from fg_rfid.fixed.factor_graph.seeding import couple_hypotheses, dwell_velocity, hypothesis_centres
from fg_rfid.fixed.factor_graph.track_factors import StatePlane
from fg_rfid.fixed.factor_graph.windows import Batch, Windows, optimize
from fg_rfid.fixed.inputs import HyperbolaMap
from fg_rfid.geometry import Geometry


@dataclass(frozen=True)
class Acquired:
    """A solved window to start a track from: its intervals, its batch problem and solution."""

    intervals: list[Interval]
    batch: Batch
    solution: NDArray[np.float64]


@dataclass(frozen=True)
class Decision:
    """What an acquisition attempt decided: a track to start, or to give up (neither: wait)."""

    start: Acquired | None = None
    give_up: bool = False


_WAIT = Decision()


class Acquisition:
    """Gathers a track's first intervals and decides among its hypotheses.

    Every whole-wrap reading of the pairs' phase differences that a position explains
    (:func:`~.seeding.hypothesis_centres`), with the dwells' velocity, is solved as a batch
    window: first with runs of one dwell (a wide basin around the hyperbolas), then with the
    real runs. The hypothesis with the lowest cost is taken once its lead is
    ``decision_margin``, or when the window has reached ``max_acquisition_s``.

    Args:
        epc: the tag.
        geometry: the installation.
        calibration: the phase offsets.
        model: the hyperbola map.
        windows: builds and solves the windows.
        clock, plane: the states' times and space.
        options: the acquisition settings.
        wrap_rad: the reader's phase wrap.
        pattern: the measured density of the reads (for the coarse runs).
        signal: the tag's RSSI, which ranks the hypotheses with their costs (a mirror image
            of the pairs' hyperbolas fits a tag standing still as well); ``None``: costs only.
    """

    def __init__(self, epc: str, geometry: Geometry, calibration: PhaseOffsetCalibration, model: HyperbolaMap,
                 windows: Windows, clock: StateClock, plane: StatePlane, options: TrackerOptions, wrap_rad: float,
                 pattern: ReadPattern | None = None, signal: SignalStrength | None = None):
        self.epc = epc
        self.geometry = geometry
        self.calibration = calibration
        self.model = model
        self.windows = windows
        self.clock = clock
        self.plane = plane
        self.options = options
        self.wrap_rad = wrap_rad
        self.pattern = pattern
        self.signal = signal
        #: The intervals gathered since the last track ended.
        self.buffer: list[Interval] = []
        self._last_attempt_ns: int | None = None

    def add(self, interval: Interval) -> None:
        """One more interval (its runs assigned)."""
        self.buffer.append(interval)

    def clear(self) -> None:
        """Forgets the gathered intervals and the last attempt (a track ended)."""
        self.buffer = []
        self._last_attempt_ns = None

    def attempt(self, track: int, force: bool = False) -> Decision:
        """Tries the hypotheses over the gathered intervals, as track ``track``.

        Args:
            track: the number the new track gets.
            force: decide now (the stream ended).
        """
        o, clock = self.options, self.clock
        last_ns = clock.t(self.buffer[-1].k + 1)
        span_s = (last_ns - clock.t(self.buffer[0].k)) * 1e-9
        if span_s + 1e-9 < o.acquisition_s and not force:
            return _WAIT
        # hypotheses are tried again every half acquisition window, not every interval
        if (
            not force
            and self._last_attempt_ns is not None
            and last_ns - self._last_attempt_ns < 0.5 * o.acquisition_s * 1e9
            and span_s < o.max_acquisition_s
        ):
            return _WAIT
        self._last_attempt_ns = last_ns
        decide = force or span_s >= o.max_acquisition_s
        state_t = clock.state_times_s(self.buffer)
        t_mid = 0.5 * (state_t[0] + state_t[-1])
        # coarse to fine: runs of about one reader dwell first (a wide basin), then the real ones
        coarse = fine = None
        solutions, solved = [], []
        for centre, velocity in self._hypotheses(clock.origin_ns + int(round(t_mid * 1e9))):
            if coarse is None:
                short = coarse_intervals(self.buffer, self.geometry.pairs, self.calibration, o.run_gap_s,
                                         self.pattern)
                coarse, fine = self.windows.window(track, short), self.windows.window(track, self.buffer)
            positions = centre[None, :] + (state_t - t_mid)[:, None] * velocity[None, :]
            rough, _ = optimize(self.windows.batch(coarse, positions, np.broadcast_to(velocity, positions.shape)),
                                COARSE_ITERATIONS)
            solution = self.windows.solve(fine, *coarse.states(rough), solved=solved)
            if self._inside(solution[1], solution[2]):
                solutions.append(solution)
        if not solutions:
            return Decision(give_up=True) if decide else _WAIT
        solutions = sorted(((cost + self._signal_misfit(batch, x), batch, x) for cost, batch, x in solutions),
                           key=lambda s: s[0])
        clear = len(solutions) == 1 or solutions[1][0] - solutions[0][0] >= o.decision_margin
        if not (clear or decide):
            return _WAIT
        _, batch, solution = solutions[0]
        intervals, self.buffer = self.buffer, []
        return Decision(start=Acquired(intervals, batch, solution))

    def _inside(self, batch: Batch, x: NDArray[np.float64]) -> bool:
        """Whether a solved window's newest state lies near the area (grown by ``LOST_MARGIN_M``):
        the running track's test for a lost track (a window solved away from the area has
        fallen into an alias of the wrapped phase). Only the newest state: the first ones of a
        window that starts as a visitor walks in lie beyond the area's edge, and before the
        later reads smooth them, by over a metre."""
        positions, _ = batch.window.states(x)
        return bool(self.geometry.area.contains(float(positions[-1, 0]), float(positions[-1, 1]),
                                                margin_m=LOST_MARGIN_M))

    def _signal_misfit(self, batch: Batch, x: NDArray[np.float64]) -> float:
        """The RSSI misfit of a solved window's track (:meth:`~.mirrors.SignalStrength.misfit`)."""
        if self.signal is None:
            return 0.0
        positions, _ = batch.window.states(x)
        intervals = batch.window.intervals
        times = np.array([self.clock.t(iv.k) for iv in intervals] + [self.clock.t(intervals[-1].k + 1)], dtype=float)
        misfit = self.signal.misfit(times, positions, self.plane.plane_z)
        return 0.0 if misfit is None else misfit

    def _hypotheses(self, t_mid_ns: int) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """The seeds ``(position at t_mid_ns, velocity)`` of the gathered intervals: from the
        aligned pairs and the dwells' velocity where the reads allow (several reads per dwell,
        every pair of the setup read), else from the pair couples (sparse reads, or a tag that
        only some of the pairs read)."""
        seeds = []
        centres = hypothesis_centres(self.buffer, self.epc, self.geometry, self.calibration, self.model,
                                     self.wrap_rad, self.options.area_margin_m)
        for centre in centres:
            centre = self.plane.lift(centre)
            velocity = dwell_velocity(self.buffer, centre, self.plane)
            if velocity is not None and np.linalg.norm(velocity) <= MAX_SPEED_M_S:
                seeds.append((centre, velocity))
        if seeds:
            return seeds
        couples = couple_hypotheses(self.buffer, self.geometry, self.calibration, self.wrap_rad, t_mid_ns)
        return [(self.plane.lift(p), self.plane.lift(v, velocity=True)) for p, v in couples]
