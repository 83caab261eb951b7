"""Who gets which reads: the EPC split's slices routed to per-tag trackers.

The router runs where the reads arrive (the driver), whatever engine runs the trackers, and
decides everything that shapes a tag's input: when its tracker is born (its first read),
which reads it is pushed in which slices (its own), which phase offsets it takes when (the
reference tags' calibration, made here once for every tracker), and when it retires. The
engines only carry these slices to the trackers, so a tag's track is the same on one core, on a
process pool or on a Ray cluster.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field

from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.recording.reader import EpcSlice
from fg_rfid.recording.types import TagReads

#: A tag's tracker retires after this long without a read of the tag, and its memory is freed;
#: a read after that starts a new track. Longer than the gaps a tag's own reads have while it
#: stays in a field: a body blocking an antenna pair for 1.5-4 s (issue 16) plus the tracker's
#: own ``track_gap_s`` (2 s), after which it waits to re-acquire anyway; shorter than a visitor
#: needs to leave one field and come back through another (a walking visitor covers 10-15 m
#: in 10 s).
RETIRE_AFTER_S = 10.0
#: The router calibrates the readers' phase offsets from every reference read
#: (``fg_rfid.fixed.calibration``) and hands the result to the trackers again after at most this
#: much stream time with new reference reads, and at once when a channel (antenna, carrier) is
#: first calibrated: the offsets of static tags read for minutes hardly move in a second, and
#: each hand-over is a message to every tracker.
CALIBRATION_EVERY_S = 1.0

#: The offsets a tracker takes: ``(port, carrier) -> (offset, its standard deviation)``
#: (``PhaseOffsetCalibration.channels``).
Channels = dict[tuple[int, int], tuple[float, float]]


@dataclass(frozen=True)
class Birth:
    """A tracker to start: its track number (per EPC, from 0) and the calibration handed to
    the trackers last (``None``: none yet), so that a new tracker starts from every channel
    the reference tags have calibrated so far."""

    track: int
    calibration: Channels | None


@dataclass(frozen=True)
class RoutedSlice:
    """One slice of the EPC split, as the trackers consume it.

    Attributes:
        start_ns: the slice's start.
        calibration: the phase offsets every live tracker takes from this slice on
            (``None``: those it has).
        reads: tag EPC -> its reads of the slice.
        born: EPC -> the tracker to start before this slice is pushed.
        retired: EPCs whose tracker ends before this slice is pushed.
    """

    start_ns: int
    calibration: Channels | None
    reads: dict[str, TagReads] = field(default_factory=dict)
    born: dict[str, Birth] = field(default_factory=dict)
    retired: tuple[str, ...] = ()

    def part(self, worker: int, workers: int) -> RoutedSlice | None:
        """The share of worker ``worker`` of ``workers`` (:func:`worker_of`); ``None`` when it
        holds nothing for that worker (a calibration counts only where the worker has tags)."""
        if workers == 1:
            return self

        def mine(epcs: Iterable[str]) -> list[str]:
            return [e for e in epcs if worker_of(e, workers) == worker]

        reads = {e: self.reads[e] for e in mine(self.reads)}
        born = {e: self.born[e] for e in mine(self.born)}
        retired = tuple(mine(self.retired))
        if not (reads or born or retired or self.calibration is not None):
            return None
        return RoutedSlice(self.start_ns, self.calibration, reads, born, retired)


def worker_of(epc: str, workers: int) -> int:
    """The worker that holds ``epc``'s trackers: a hash of the EPC that is the same in every
    process and on every machine (Python's ``hash`` of a string is salted per process)."""
    return zlib.crc32(epc.lower().encode()) % workers


class Router:
    """Turns the EPC split's slices into :class:`RoutedSlice` s: births, retirements, reads.

    Args:
        calibration: the installation's calibration from its reference tags (their reads
            calibrate it here, once for every tracker; they get no tracker of their own);
            ``None`` without reference tags.
        retire_after_s: see :data:`RETIRE_AFTER_S`.
    """

    def __init__(self, calibration: PhaseOffsetCalibration | None, retire_after_s: float = RETIRE_AFTER_S):
        self.calibration = calibration
        self.reference_epcs = set() if calibration is None else calibration.epcs
        self.retire_after_ns = int(round(retire_after_s * 1e9))
        #: live tag EPC -> time of its latest read
        self.live: dict[str, int] = {}
        self._tracks: dict[str, int] = {}  # EPC -> tracks started so far
        #: the calibration handed over last, when, and whether reference reads came since
        self._handed: Channels | None = None
        self._handed_ns: int | None = None
        self._fresh = False

    def route(self, piece: EpcSlice) -> RoutedSlice:
        """The slice as the trackers take it (slices must come in time order)."""
        start = piece.start_ns
        retired = tuple(e for e, last in self.live.items() if start - last > self.retire_after_ns)
        for e in retired:
            del self.live[e]
        reads = {e: r for e, r in piece.reads.items() if e.lower() not in self.reference_epcs}
        born = {}
        for e in reads:
            if e not in self.live:
                track = self._tracks.get(e, 0)
                self._tracks[e] = track + 1
                born[e] = Birth(track, self._handed)
            self.live[e] = int(reads[e].t_ns[-1])
        return RoutedSlice(start, self._calibrate(piece), reads, born, retired)

    def _calibrate(self, piece: EpcSlice) -> Channels | None:
        """Adds the slice's reference reads to the calibration; returns the offsets to hand
        over with it (``None``: no hand-over due, see :data:`CALIBRATION_EVERY_S`)."""
        if self.calibration is None:
            return None
        for e, r in piece.reads.items():
            if e.lower() in self.reference_epcs:
                self.calibration.add(r)
                self._fresh = True
        if not self._fresh:
            return None
        due = self._handed_ns is None or piece.start_ns - self._handed_ns >= CALIBRATION_EVERY_S * 1e9
        if not due and self.calibration.channel_count <= len(self._handed or ()):
            return None
        self._handed, self._handed_ns, self._fresh = self.calibration.channels(), piece.start_ns, False
        return self._handed

    def advance(self, t_ns: int) -> RoutedSlice | None:
        """The stream's clock reached ``t_ns``: the trackers of tags unread for longer than
        ``retire_after_s`` by then retire (``None`` when none does). A live stream whose reads stop
        (every visitor gone, a reader silent) retires its trackers on time instead of at the
        next read; the tracks are those the reads alone give, cut at the same gaps."""
        retired = tuple(e for e, last in self.live.items() if int(t_ns) - last > self.retire_after_ns)
        if not retired:
            return None
        for e in retired:
            del self.live[e]
        return RoutedSlice(int(t_ns), None, retired=retired)

    def flush(self) -> RoutedSlice | None:
        """Ends the stream: every live tracker retires (``None`` when none is live)."""
        if not self.live:
            return None
        retired, self.live = tuple(self.live), {}
        return RoutedSlice(-1, None, retired=retired)

    @property
    def tracks_started(self) -> int:
        """Trackers born so far, over every EPC."""
        return sum(self._tracks.values())
