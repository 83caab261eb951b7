"""Sharp turns: after the velocity changes sharply, the window around the turn is solved again
from the current estimate and from a turn model; a clearly better turn model re-seeds it."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.fixed.factor_graph.intervals import Interval, StateClock
from fg_rfid.fixed.factor_graph.options import (
    COARSE_ITERATIONS,
    MAX_SPEED_M_S,
    RECENT_S,
    TURN_AVOID_S,
    TURN_BEFORE_S,
    TURN_DETECT_M_S,
    TURN_LAG_STATES,
    TURN_MARGIN,
    TURN_SETTLE_S,
    TURN_TIME_SHIFTS_S,
)
from fg_rfid.fixed.factor_graph.runs import ReadPattern, coarse_intervals
from fg_rfid.fixed.factor_graph.seeding import dwell_velocity
from fg_rfid.fixed.factor_graph.smoother import Smoother
from fg_rfid.fixed.factor_graph.track_factors import StatePlane, position_key, velocity_key
from fg_rfid.fixed.factor_graph.windows import SolvedStarts, StartPrior, Windows, optimize


@dataclass(frozen=True)
class Reseed:
    """A window to re-seed the track over: its intervals, the trajectory and the prior on its
    first state (tying it to the old track)."""

    intervals: list[Interval]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    start: StartPrior


class TurnWatcher:
    """Watches the running track's velocity and checks its sharp turns.

    Args:
        clock, plane: the states' times and space.
        smoother: the running track's solver.
        windows: builds and solves the windows.
        pairs, calibration, run_gap_s, pattern: for the coarse runs of a turn model's first pass.
    """

    def __init__(self, clock: StateClock, plane: StatePlane, smoother: Smoother, windows: Windows,
                 pairs: Sequence[tuple[int, int]], calibration: PhaseOffsetCalibration, run_gap_s: float,
                 pattern: ReadPattern | None = None):
        self.clock = clock
        self.plane = plane
        self.smoother = smoother
        self.windows = windows
        self._pairs = pairs
        self._calibration = calibration
        self._run_gap_s = run_gap_s
        self._pattern = pattern
        self._recent: deque[Interval] = deque()  # the current track's latest intervals
        self._turn_ns: int | None = None  # time of a sharp turn waiting to be checked
        self._before_turn: tuple[int, NDArray, NDArray] = (0, np.zeros(plane.dim), np.zeros(plane.dim))  # (t, p, v)

    def clear(self) -> None:
        """Forgets the track's intervals and a pending turn (a track ended or started)."""
        self._recent.clear()
        self._turn_ns = None

    def remember(self, interval: Interval, newest_k: int) -> None:
        """Keeps the current track's latest intervals (``newest_k``: its newest state)."""
        self._recent.append(interval)
        t = self.clock.t
        while self._recent and t(newest_k) - t(self._recent[0].k) > RECENT_S * 1e9:
            self._recent.popleft()

    @property
    def recent(self) -> list[Interval]:
        """The current track's latest intervals (about ``RECENT_S``), oldest first."""
        return list(self._recent)

    def pending(self) -> int | None:
        """Takes the time of a turn waiting to be checked, if any (the stream ended)."""
        turn_ns, self._turn_ns = self._turn_ns, None
        return turn_ns

    def watch(self, track: int, k: int) -> int | None:
        """Schedules a turn check when the velocity changed sharply at state ``k``; the time of
        the turn when its check is due."""
        t, smoother = self.clock.t, self.smoother
        now = t(k)
        if self._turn_ns is None:
            if len(self._recent) < TURN_LAG_STATES + 1:
                return None
            before = smoother.velocity(velocity_key(track, k - TURN_LAG_STATES))
            after = smoother.velocity(velocity_key(track, k))
            change = after - before
            if math.sqrt(change @ change) > TURN_DETECT_M_S:
                self._turn_ns = t(k - TURN_LAG_STATES // 2)
                # the states before the turn as they are now, before the reads after the turn
                # pull on them
                k_before = k - TURN_LAG_STATES
                self._before_turn = (t(k_before), smoother.position(position_key(track, k_before)), before)
            return None
        if now - self._turn_ns < TURN_SETTLE_S * 1e9:
            return None
        return self.pending()

    def check(self, track: int, turn_ns: int) -> Reseed | None:
        """Re-solves the window around a sharp turn from the current estimate and from a turn
        model -- the track before the turn, then a straight line at the velocity the dwells
        measured after it -- and proposes to re-seed the track from the turn model if the data
        support it clearly better.

        After a sharp turn the incremental solution can settle in a wrong basin of the wrapped
        phase; half a second later the dwells have measured the new velocity well, and the
        turn model starts in the right one.
        """
        t, smoother = self.clock.t, self.smoother
        window = [iv for iv in self._recent if t(iv.k) >= turn_ns - TURN_BEFORE_S * 1e9]
        if len(window) < 3:
            return None
        ks = [iv.k for iv in window] + [window[-1].k + 1]
        times = np.array([t(k) for k in ks])
        positions = np.array([smoother.position(position_key(track, k)) for k in ks])
        velocities = np.array([smoother.velocity(velocity_key(track, k)) for k in ks])
        after = [iv for iv in window if t(iv.k) >= turn_ns + TURN_AVOID_S * 1e9]
        v_post = dwell_velocity(after, positions[-1], self.plane) if after else None
        if v_post is None or np.linalg.norm(v_post) > MAX_SPEED_M_S:
            return None
        start = (
            positions[0],
            smoother.marginal(position_key(track, ks[0])),
            velocities[0],
            smoother.marginal(velocity_key(track, ks[0])),
        )
        seeds = [(positions, velocities)]
        t_before, p_before, v_before = self._before_turn
        for shift_s in TURN_TIME_SHIFTS_S:
            t_turn = turn_ns + shift_s * 1e9
            p_turn = p_before + v_before * (t_turn - t_before) * 1e-9
            late = times > t_turn
            p_seed = p_before + np.outer((times - t_before) * 1e-9, v_before)
            p_seed[late] = p_turn + np.outer((times[late] - t_turn) * 1e-9, v_post)
            v_seed = np.broadcast_to(v_before, velocities.shape).copy()
            v_seed[late] = v_post
            seeds.append((p_seed, v_seed))
        # the current solution, in its own basin: the real runs only
        windows = self.windows
        fine = windows.window(track, window)
        x, cost = optimize(windows.batch(fine, positions, velocities, start))
        solutions = [(cost, x)]
        coarse = windows.window(track, coarse_intervals(window, self._pairs, self._calibration, self._run_gap_s, self._pattern))
        solved: SolvedStarts = []
        for p_seed, v_seed in seeds[1:]:
            rough, _ = optimize(windows.batch(coarse, p_seed, v_seed, start), COARSE_ITERATIONS)
            cost, _, x = windows.solve(fine, *coarse.states(rough), start, solved)
            solutions.append((cost, x))
        best = int(np.argmin([c for c, _ in solutions]))
        if best == 0 or solutions[0][0] - solutions[best][0] < TURN_MARGIN:
            return None
        p_best, v_best = fine.states(solutions[best][1])
        return Reseed(window, p_best, v_best, start)
