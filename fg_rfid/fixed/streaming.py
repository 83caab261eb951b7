"""Live tracking: a recording replayed through the streaming factor-graph tracker.

``fg-rfid track FILE --live [--speed X]`` prints positions, one line each, as :func:`track_live`
yields them. The tracker itself (:class:`fg_rfid.fixed.factor_graph.FactorGraphTracker`) takes
reads from any source: ``push`` them as they come and read ``estimate()``; this module only
feeds it a recording, optionally at the recording's own pace (or ``X`` times faster).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import TrackPoint
from fg_rfid.fixed.factor_graph import FactorGraphTracker, tracker_options
from fg_rfid.fixed.inputs import FixedRecording
from fg_rfid.recording import Recording
from fg_rfid.recording.reader import DEFAULT_CHUNK_READS
from fg_rfid.recording.types import TagReads


def track_live(
    recording: FixedRecording,
    *,
    realtime: bool = False,
    speed: float = 1.0,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    **options: Any,
) -> Iterator[TrackPoint]:
    """Replays a fixed-mode recording through the tracker; yields positions as they are estimated.

    Reads are pushed one state interval at a time (``1 / state_rate_hz`` of recording time).
    Each yielded point is the estimate its state had when it entered the graph (filtered, with
    its covariance), in time order; a tracker that re-seeds a window after a sharp turn
    revises earlier states, and those revisions are left to the offline solution
    (:func:`fg_rfid.fixed.factor_graph.track_factor_graph`), so the stream never goes back in time.

    Args:
        recording: the recording, its tag and the hyperbola map for the acquisition seeds
            (``fg_rfid.fixed.inputs.open_fixed``).
        realtime: pace the replay by the recording's clock, divided by ``speed``.
        speed: replay speed factor for ``realtime`` (2.0 is twice as fast as recorded).
        clock, sleep: the wall clock and the wait (for tests).
        **options: fields of :class:`~fg_rfid.fixed.factor_graph.TrackerOptions`.

    Yields:
        ``TrackPoint`` in the antennas' world frame.

    Raises:
        EstimationError: a bad option or speed.
    """
    opts = tracker_options(**options)
    rec = recording.recording
    tracker = FactorGraphTracker(rec.setup, recording.epc, model=recording.model, options=opts)
    last_ns = -1
    for part in replay(rec, step_s=1.0 / opts.state_rate_hz, paced=realtime, speed=speed, clock=clock, sleep=sleep):
        for point in tracker.push(part):
            if point.t_ns > last_ns:
                last_ns = point.t_ns
                yield point
    for point in tracker.flush():
        if point.t_ns > last_ns:
            last_ns = point.t_ns
            yield point


def replay(
    recording: Recording,
    *,
    step_s: float,
    paced: bool = True,
    speed: float = 1.0,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    chunk_size: int = DEFAULT_CHUNK_READS,
) -> Iterator[TagReads]:
    """A recording as a live stream: its reads (every EPC) in stretches of ``step_s`` of
    recording time, each yielded (with ``paced``) when the recording's clock, run ``speed``
    times faster than recorded from the first read, reaches its last read.

    A stretch never spans two decoded chunks of ``chunk_size`` reads: one that crosses a
    chunk's end comes in two parts.

    Raises:
        EstimationError: ``speed`` is not positive.
        RecordingError: a message breaks the contract.
    """
    if not speed > 0:
        raise EstimationError(f"speed must be positive, not {speed!r}")
    step_ns = int(round(step_s * 1e9))
    start_wall: float | None = None
    start_ns = 0
    for chunk in recording.read_chunks(chunk_size=chunk_size):
        if not len(chunk):
            continue
        if start_wall is None:
            start_wall, start_ns = clock(), int(chunk.t_ns[0])
        bins = (chunk.t_ns - start_ns) // step_ns
        cuts = np.flatnonzero(np.diff(bins)) + 1
        for lo, hi in zip(np.r_[0, cuts].tolist(), np.r_[cuts, bins.size].tolist()):
            part = chunk.select(slice(lo, hi))
            if paced:
                wait = start_wall + (int(part.t_ns[-1]) - start_ns) * 1e-9 / speed - clock()
                if wait > 0:
                    sleep(wait)
            yield part
