"""The trackers of a group of tags, fed slice by slice: what one worker holds.

A :class:`TrackerGroup` lives in one process (the caller's, a pool worker, a Ray actor) and
holds one tracker per live tag routed to it. Each tag's tracker sees only what the router
gave that tag, so a tag's track does not depend on which other tags share its group.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import TrackPoint
from fg_rfid.fixed.all_tags.routing import Birth, Channels, RoutedSlice
from fg_rfid.recording.setup import Setup
from fg_rfid.recording.types import TagReads

METHODS = ("fg", "nn-kf")


class TagPoint(NamedTuple):
    """A position of one tag as it is estimated: the tag, its track number, the position."""

    epc: str
    track: int
    point: TrackPoint


@dataclass
class TagTrack:
    """One track of one tag: from its tracker's birth (the tag's first read) to its retirement.

    Attributes:
        epc: the tag.
        track: its number among the tag's tracks, from 0 (a tag that leaves every field and
            comes back starts a new one).
        positions: the positions in time order (the tracker's offline solution).
        reads: the tag's reads the track saw.
        error: why there are no positions, when there are none.
    """

    epc: str
    track: int
    positions: list[TrackPoint] = field(default_factory=list)
    reads: int = 0
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"epc": self.epc, "track": self.track, "reads": self.reads,
                               "positions": [p.to_json() for p in self.positions]}
        if self.error is not None:
            doc["error"] = self.error
        return doc


def _joined(parts: list[TagReads | None]) -> TagReads | None:
    kept = [p for p in parts if p is not None and len(p)]
    if not kept:
        return None
    return kept[0] if len(kept) == 1 else TagReads.concatenate(kept)


class _FactorGraphTag:
    """One tag's streaming factor-graph tracker (``fg_rfid.fixed.factor_graph``)."""

    def __init__(self, epc: str, birth: Birth, setup: Setup, model: Any, options: Any):
        from fg_rfid.fixed.factor_graph import FactorGraphTracker

        self.epc, self.track = epc, birth.track
        self.tracker = FactorGraphTracker(setup, epc, model=model, options=options)
        if birth.calibration is not None:
            self.tracker.calibration.use(birth.calibration)
        self.reads = 0
        self._last_ns = -1
        #: why the tracker stopped, when it raised (it then ignores the tag's further reads)
        self.failure: str | None = None

    def push(self, calibration: Channels | None, own: TagReads | None) -> list[TrackPoint]:
        if calibration is not None:
            self.tracker.calibration.use(calibration)
        if own is None:
            return []
        self.reads += len(own)
        if self.failure is not None:
            return []
        try:
            return self._forward(self.tracker.push(own))
        except Exception as exc:  # noqa: BLE001 - one tag's failure must not end every tag's tracking
            self.failure = _failure(exc, own)
            return []

    def _forward(self, points: list[TrackPoint]) -> list[TrackPoint]:
        """The positions that move the stream forward in time (a re-seeded window's states come
        again, earlier; the offline solution has them, the stream never goes back)."""
        out = []
        for p in points:
            if p.t_ns > self._last_ns:
                self._last_ns = p.t_ns
                out.append(p)
        return out

    def finish(self) -> tuple[list[TrackPoint], TagTrack]:
        tail: list[TrackPoint] = []
        if self.failure is None:
            try:
                tail = self._forward(self.tracker.flush())
            except Exception as exc:  # noqa: BLE001 - as in push
                self.failure = _failure(exc, None)
        try:
            positions = self.tracker.smoothed()
        except Exception as exc:  # noqa: BLE001 - as in push: the solver's last iterations can fail too
            positions = []
            self.failure = self.failure or _failure(exc, None)
        error = self.failure
        if error is None and not positions:
            error = ("its reads never supported a track: too few reads per antenna, or no position in the area "
                     "explains their phase differences")
        return tail, TagTrack(self.epc, self.track, positions, self.reads, error)


def _failure(exc: Exception, reads: TagReads | None) -> str:
    """What a tracker that raised says in its track's ``error`` (the positions before stay)."""
    where = "at the end" if reads is None else f"at t_ns {int(reads.t_ns[-1])}"
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"the tracker stopped {where}: {type(exc).__name__}: {first}"


class _NnKfTag:
    """One tag's published pipeline ([P2], ``fg_rfid.fixed.nn_kf``): offline, so its reads are
    gathered until the track retires and the pipeline then runs once over them."""

    def __init__(self, epc: str, birth: Birth, setup: Setup, model: Any, options: Any):
        self.epc, self.track = epc, birth.track
        self.setup, self.model, self.config = setup, model, options
        self.own: list[TagReads] = []
        self.calibration = birth.calibration

    def push(self, calibration: Channels | None, own: TagReads | None) -> list[TrackPoint]:
        if calibration is not None:
            self.calibration = calibration
        if own is not None:
            self.own.append(own)
        return []

    def finish(self) -> tuple[list[TrackPoint], TagTrack]:
        import numpy as np

        from fg_rfid.fixed.nn_kf import default_smoothing, run_nn_kf
        from fg_rfid.geometry import geometry_from_setup

        reads = _joined(list(self.own))
        n = 0 if reads is None else len(reads)
        if reads is None:
            return [], TagTrack(self.epc, self.track, [], 0, "no reads")
        setup = self.setup
        geometry = geometry_from_setup(setup.to_metadata())
        offsets = None
        if setup.reference_tags and self.calibration is not None:
            offsets = {(port, float(f)): offset for (port, f), (offset, _) in self.calibration.items()}
        try:
            result = run_nn_kf(reads, geometry, self.model, self.config, smoothing=default_smoothing(setup),
                               wrap_rad=setup.phase_wrap_rad, offsets_rad=offsets)
        except EstimationError as exc:
            return [], TagTrack(self.epc, self.track, [], n, str(exc))
        positions = [
            TrackPoint(t_ns=int(t), x=float(p[0]), y=float(p[1]), sigma_x=float(np.sqrt(c[0, 0])),
                       sigma_y=float(np.sqrt(c[1, 1])), covariance=c)
            for t, p, c in zip(result.kf_t_ns, result.kf_xy, result.kf_cov)
        ]
        return [], TagTrack(self.epc, self.track, positions, n)


class TrackerGroup:
    """The trackers of the tags routed to one worker.

    Args:
        setup: the installation.
        model: the hyperbola network (``fg``: seeds; ``nn-kf``: the pipeline's map).
        method: ``fg`` or ``nn-kf``.
        options: the method's options, already built (``TrackerOptions``, ``NnKfOptions``).
    """

    def __init__(self, setup: Setup, model: Any, method: str, options: Any):
        if method not in METHODS:
            raise EstimationError(f"unknown tracking method {method!r}: use {' or '.join(METHODS)}")
        self.setup, self.model, self.method, self.options = setup, model, method, options
        self._kind = _FactorGraphTag if method == "fg" else _NnKfTag
        self._tags: dict[str, _FactorGraphTag | _NnKfTag] = {}
        self._done: list[TagTrack] = []

    def feed(self, slices: list[RoutedSlice], live: bool) -> list[TagPoint]:
        """Pushes the slices to the trackers in order; returns the positions estimated (only
        when ``live``: offline, the tracks are what counts, :meth:`finish`)."""
        out: list[TagPoint] = []
        for piece in slices:
            for epc in piece.retired:
                out.extend(self._retire(epc))
            for epc, birth in piece.born.items():
                self._tags[epc] = self._kind(epc, birth, self.setup, self.model, self.options)
            for epc, tag in self._tags.items():
                points = tag.push(piece.calibration, piece.reads.get(epc))
                out.extend(TagPoint(epc, tag.track, p) for p in points)
        return out if live else []

    def _retire(self, epc: str) -> list[TagPoint]:
        tag = self._tags.pop(epc)
        tail, track = tag.finish()
        self._done.append(track)
        return [TagPoint(epc, tag.track, p) for p in tail]

    def finish(self) -> list[TagTrack]:
        """Every track finished so far (live trackers retire first), and forgets them."""
        for epc in list(self._tags):
            self._retire(epc)
        done, self._done = self._done, []
        return done

    @property
    def live_tags(self) -> int:
        """Tags with a live tracker."""
        return len(self._tags)
