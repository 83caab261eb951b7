"""The streaming API of every tag: reads in (any EPCs, several readers), positions out."""

from __future__ import annotations

from typing import Any

from fg_rfid.errors import EstimationError
from fg_rfid.fixed.all_tags.engines import make_engine
from fg_rfid.fixed.all_tags.routing import RETIRE_AFTER_S, Router
from fg_rfid.fixed.all_tags.trackers import METHODS, TagPoint, TagTrack
from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.geometry import geometry_from_setup
from fg_rfid.recording.reader import EpcSlice, EpcSplitter
from fg_rfid.recording.setup import Setup
from fg_rfid.recording.types import TagReads

#: The slices of ``nn-kf``: the pipeline runs once per track over all its reads, so slices
#: only carry reads to it; longer ones cost fewer messages.
NN_KF_SLICE_S = 1.0
#: ``track --all-tags --live`` replays a recording in stretches of this much recording time
#: (a live reader's reports come about as often), decoding this many reads at a time.
LIVE_STEP_S = 0.1
LIVE_CHUNK_READS = 1024


def method_options(method: str, options: dict[str, Any]) -> Any:
    """The options of ``method`` built from keywords (``TrackerOptions`` or ``NnKfOptions``).

    Raises:
        EstimationError: an unknown method, or an unknown or bad option.
    """
    if method not in METHODS:
        raise EstimationError(f"unknown tracking method {method!r}: use {' or '.join(METHODS)}")
    if method == "fg":
        from fg_rfid.fixed.factor_graph import tracker_options

        return tracker_options(**options)
    from fg_rfid.fixed.nn_kf import NnKfOptions
    from fg_rfid.options import with_overrides

    return with_overrides(NnKfOptions, None, options, "nn-kf", EstimationError)


def installation_calibration(setup: Setup) -> PhaseOffsetCalibration | None:
    """The calibration of the setup's phase offsets from its reference tags, as every tag's
    tracker would make it (``None`` without reference tags).

    Raises:
        GeometryError: the setup does not describe a fixed installation.
        RecordingError: a reference tag without a position.
    """
    if not setup.reference_tags:
        return None
    geometry = geometry_from_setup(setup.to_metadata())
    return PhaseOffsetCalibration(setup.reference_tags, geometry.antennas, float(setup.phase_wrap_rad))


class Fleet:
    """One tracker per tag, fed by a stream of reads of every tag from every reader.

    ``push`` reads as they come (any EPCs, all readers on the installation's clock, in time
    order); it returns the positions estimated since, tagged with their EPC and track.
    A tag's tracker is born at its first read and retires after ``retire_after_s`` without
    one (its last positions come out then; :meth:`advance` retires it on time when no read
    comes at all); a tag read again later starts a new track. The
    setup's reference tags get no tracker: their reads calibrate the phase offsets once, here,
    and every tracker takes the result. The reads are cut into slices of one tracker state
    (``routing``), so the positions are the same whatever the engine, the number of workers
    or the size of the pushes.

    Args:
        setup: the installation (a fixed-mode setup).
        model: the hyperbola network (``None``: ``fg`` seeds from the exact hyperbola solver;
            ``nn-kf`` needs one).
        method: ``fg`` (the factor graph, streaming) or ``nn-kf`` (the published pipeline,
            offline: its tracks come at retirement, no positions before).
        engine: ``inline`` (this process), ``local`` (a process pool) or ``ray``.
        workers: processes or actors (default: this machine's cores).
        ray_address: a Ray cluster (default: a local Ray, started for the fleet).
        retire_after_s: see :data:`~fg_rfid.fixed.all_tags.routing.RETIRE_AFTER_S`.
        live: return positions from :meth:`push` (``False``: only the tracks count, and the
            engine need not answer each push, so reading runs ahead of tracking).
        **options: the method's options.

    Raises:
        EstimationError: a bad method or option, or ``nn-kf`` without a network.
        EngineError: a bad engine or worker count, or the engine does not start.
    """

    def __init__(self, setup: Setup, model: Any = None, *, method: str = "fg", engine: str = "inline",
                 workers: int | None = None, ray_address: str | None = None,
                 retire_after_s: float = RETIRE_AFTER_S, live: bool = True, **options: Any):
        built = method_options(method, options)
        if method == "nn-kf" and model is None:
            raise EstimationError("nn-kf maps positions with a trained hyperbola network: pass model")
        if not retire_after_s > 0:
            raise EstimationError(f"retire_after_s must be positive, not {retire_after_s!r}")
        slice_s = 1.0 / built.state_rate_hz if method == "fg" else NN_KF_SLICE_S
        self.method, self.live = method, live
        self.setup = setup
        self._splitter = EpcSplitter(int(round(slice_s * 1e9)))
        self._router = Router(installation_calibration(setup), retire_after_s)
        self._engine = make_engine(engine, (setup, model, method, built), workers, ray_address, live)
        self._tracks: list[TagTrack] = []
        self.reads = 0

    @property
    def engine(self) -> str:
        return self._engine.name

    @property
    def workers(self) -> int:
        return self._engine.workers

    @property
    def live_tags(self) -> int:
        """Tags whose tracker is live."""
        return len(self._router.live)

    def push(self, reads: TagReads) -> list[TagPoint]:
        """Feeds reads (later than any pushed before) and returns the positions estimated.

        Raises:
            RecordingError: reads out of time order.
        """
        self.reads += len(reads)
        return self._feed(self._splitter.push(reads))

    def push_slices(self, slices: list[EpcSlice]) -> list[TagPoint]:
        """Feeds slices of an EPC split already made (``Recording.epc_slices``)."""
        self.reads += sum(len(s) for s in slices)
        return self._feed(slices)

    def _feed(self, slices: list[EpcSlice]) -> list[TagPoint]:
        if not slices:
            return []
        return self._engine.feed([self._router.route(s) for s in slices], self.live)

    def advance(self, t_ns: int) -> list[TagPoint]:
        """Tells the fleet the stream's clock (the installation's, as the reads' ``t_ns``)
        reached ``t_ns`` with no read since the last push, e.g. from a reader's keep-alive or
        the wall clock of a quiet installation: the open slice is closed once ``t_ns`` is past
        it, and the trackers of tags unread for ``retire_after_s`` retire now (their last
        positions are returned) instead of at the next read. Reads older than ``t_ns`` may not
        be pushed after."""
        routed = [self._router.route(s) for s in self._splitter.advance(t_ns)]
        ended = self._router.advance(t_ns)
        if ended is not None:
            routed.append(ended)
        return self._engine.feed(routed, self.live) if routed else []

    def flush(self) -> list[TagPoint]:
        """Ends the stream: every tracker retires; returns their last positions. The tracks are
        then in :meth:`tracks`."""
        routed = [self._router.route(s) for s in self._splitter.flush()]
        end = self._router.flush()
        if end is not None:
            routed.append(end)
        points = self._engine.feed(routed, self.live) if routed else []
        self._tracks.extend(self._engine.finish())
        self._tracks.sort(key=lambda t: (t.epc, t.track))
        return points

    def tracks(self) -> list[TagTrack]:
        """The tracks finished (all of them after :meth:`flush`), by EPC and track number."""
        return list(self._tracks)

    def close(self) -> None:
        """Stops the engine's workers (a local Ray started for the fleet too)."""
        self._engine.close()

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
