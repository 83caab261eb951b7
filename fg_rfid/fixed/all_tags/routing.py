"""Who gets which reads: the EPC split's slices routed to per-tag trackers.

The router runs where the reads arrive (the driver), whatever engine runs the trackers, and
decides everything that shapes a tag's input: when its tracker is born (its first read),
which reads it is pushed in which slices (its own and every reference tag's), and when it
retires. The engines only carry these slices to the trackers, so a tag's track is the same on
one core, on a process pool or on a Ray cluster.
"""

from __future__ import annotations

import zlib
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field

from fg_rfid.recording.reader import EpcSlice
from fg_rfid.recording.types import TagReads

#: A tag's tracker retires after this long without a read of the tag, and its memory is freed;
#: a read after that starts a new track. Longer than the gaps a tag's own reads have while it
#: stays in a field: a body blocking an antenna pair for 1.5-4 s (issue 16) plus the tracker's
#: own ``track_gap_s`` (2 s), after which it waits to re-acquire anyway; shorter than a visitor
#: needs to leave one field and come back through another (a walking visitor covers 10-15 m
#: in 10 s).
RETIRE_AFTER_S = 10.0
#: A new tracker is first pushed the reference tags' reads of this long before its tag's first
#: read, so that its phase-offset calibration (``fg_rfid.fixed.calibration``) starts from every
#: (antenna, carrier) the readers have visited lately instead of from nothing: a Gen2 reader
#: hopping the 50 FCC channels at 0.2-0.4 s a channel needs 10-20 s to visit them all.
REFERENCE_HISTORY_S = 30.0


@dataclass(frozen=True)
class Birth:
    """A tracker to start: its track number (per EPC, from 0) and the reference reads it is
    pushed first (``None``: none)."""

    track: int
    history: TagReads | None


@dataclass(frozen=True)
class RoutedSlice:
    """One slice of the EPC split, as the trackers consume it.

    Attributes:
        start_ns: the slice's start.
        reference: the reference tags' reads of the slice, pushed to every live tracker
            (``None``: none).
        reads: tag EPC -> its reads of the slice.
        born: EPC -> the tracker to start before this slice is pushed.
        retired: EPCs whose tracker ends before this slice is pushed.
    """

    start_ns: int
    reference: TagReads | None
    reads: dict[str, TagReads] = field(default_factory=dict)
    born: dict[str, Birth] = field(default_factory=dict)
    retired: tuple[str, ...] = ()

    def part(self, worker: int, workers: int) -> RoutedSlice | None:
        """The share of worker ``worker`` of ``workers`` (:func:`worker_of`); ``None`` when it
        holds nothing for that worker (reference reads count only where the worker has tags)."""
        if workers == 1:
            return self

        def mine(epcs: Iterable[str]) -> list[str]:
            return [e for e in epcs if worker_of(e, workers) == worker]

        reads = {e: self.reads[e] for e in mine(self.reads)}
        born = {e: self.born[e] for e in mine(self.born)}
        retired = tuple(mine(self.retired))
        if not (reads or born or retired or self.reference is not None):
            return None
        return RoutedSlice(self.start_ns, self.reference, reads, born, retired)


def worker_of(epc: str, workers: int) -> int:
    """The worker that holds ``epc``'s trackers: a hash of the EPC that is the same in every
    process and on every machine (Python's ``hash`` of a string is salted per process)."""
    return zlib.crc32(epc.lower().encode()) % workers


class Router:
    """Turns the EPC split's slices into :class:`RoutedSlice` s: births, retirements, reads.

    Args:
        reference_epcs: the setup's reference tags (their reads go to every tracker; they get
            no tracker of their own).
        retire_after_s: see :data:`RETIRE_AFTER_S`.
        history_s: see :data:`REFERENCE_HISTORY_S`.
    """

    def __init__(self, reference_epcs: Iterable[str], retire_after_s: float = RETIRE_AFTER_S,
                 history_s: float = REFERENCE_HISTORY_S):
        self.reference_epcs = {e.lower() for e in reference_epcs}
        self.retire_after_ns = int(round(retire_after_s * 1e9))
        self.history_ns = int(round(history_s * 1e9))
        #: live tag EPC -> time of its latest read
        self.live: dict[str, int] = {}
        self._tracks: dict[str, int] = {}  # EPC -> tracks started so far
        self._history: deque[TagReads] = deque()

    def route(self, piece: EpcSlice) -> RoutedSlice:
        """The slice as the trackers take it (slices must come in time order)."""
        start = piece.start_ns
        retired = tuple(e for e, last in self.live.items() if start - last > self.retire_after_ns)
        for e in retired:
            del self.live[e]
        references = [r for e, r in piece.reads.items() if e.lower() in self.reference_epcs]
        reference = None
        if references:
            reference = references[0] if len(references) == 1 else TagReads.concatenate(references)
            if len(references) > 1:
                reference = reference.select(reference.t_ns.argsort(kind="stable"))
        reads = {e: r for e, r in piece.reads.items() if e.lower() not in self.reference_epcs}
        self._forget_before(start - self.history_ns)
        born = {}
        for e in reads:
            if e not in self.live:
                track = self._tracks.get(e, 0)
                self._tracks[e] = track + 1
                born[e] = Birth(track, self._recent(start))
            self.live[e] = int(reads[e].t_ns[-1])
        if reference is not None:
            self._history.append(reference)
        return RoutedSlice(start, reference, reads, born, retired)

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

    def _forget_before(self, t_ns: int) -> None:
        while self._history and self._history[0].t_ns[-1] < t_ns:
            self._history.popleft()

    def _recent(self, start_ns: int) -> TagReads | None:
        """The reference reads of the last ``history_s`` before ``start_ns``."""
        if not self._history:
            return None
        recent = TagReads.concatenate(list(self._history))
        return recent.select(recent.t_ns >= start_ns - self.history_ns)

    @property
    def tracks_started(self) -> int:
        """Trackers born so far, over every EPC."""
        return sum(self._tracks.values())
