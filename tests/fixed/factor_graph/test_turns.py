"""TurnWatcher: a sharp change of the track's velocity schedules a turn check, due once the
dwells after the turn have had time to measure the new velocity."""

import numpy as np

from fg_rfid.fixed.factor_graph import PhaseOffsetCalibration, TrackerOptions
from fg_rfid.fixed.factor_graph.intervals import Interval, StateClock
from fg_rfid.fixed.factor_graph.options import TURN_LAG_STATES, TURN_SETTLE_S
from fg_rfid.fixed.factor_graph.track_factors import (
    StatePlane,
    TrackFactors,
    position_key,
    velocity_key,
)
from fg_rfid.fixed.factor_graph.turns import TurnWatcher
from fg_rfid.fixed.factor_graph.windows import Windows


class _Track:
    """The estimates a turn watcher reads, of a track that turns from +x to +y at state ``turn_k``."""

    def __init__(self, turn_k):
        self.turn_k = turn_k

    def velocity(self, key):
        k = next(k for k in range(1000) if velocity_key(1, k) == key)
        return np.array([1.0, 0.0]) if k < self.turn_k else np.array([0.0, 1.0])

    def position(self, key):
        k = next(k for k in range(1000) if position_key(1, k) == key)
        return np.array([0.1 * k, 0.0])


def _watcher(track):
    clock = StateClock(10.0, origin_ns=0)
    plane = StatePlane(2, 1.0)
    options = TrackerOptions()
    calibration = PhaseOffsetCalibration(None, {1: (0.0, 0.0, 1.0)})
    windows = Windows(TrackFactors(plane, clock, options, 2 * np.pi))
    return TurnWatcher(clock, plane, track, windows, [], calibration, options.run_gap_s), clock


def _due_turns(turn_k, states=40):
    watcher, clock = _watcher(_Track(turn_k))
    due = []
    for k in range(1, states):
        watcher.remember(Interval.empty(k - 1), k)
        turn_ns = watcher.watch(1, k)
        if turn_ns is not None:
            due.append((k, turn_ns))
    return due, clock


def test_a_sharp_turn_is_checked_once_after_it_settles():
    due, clock = _due_turns(turn_k=15)
    assert len(due) == 1
    k, turn_ns = due[0]
    # detected when the velocity TURN_LAG_STATES back is still the old one, dated half way
    detected_k = 15
    assert turn_ns == clock.t(detected_k - TURN_LAG_STATES // 2)
    assert clock.t(k) - turn_ns >= TURN_SETTLE_S * 1e9 > clock.t(k - 1) - turn_ns


def test_a_straight_track_is_never_checked():
    due, _ = _due_turns(turn_k=10_000)
    assert due == []
