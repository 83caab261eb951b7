"""Every tag of a recording: one streaming pass, one tracker per tag (``fg-rfid track --all-tags``)."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any

from fg_rfid import progress
from fg_rfid.fixed.all_tags.fleet import Fleet
from fg_rfid.fixed.all_tags.routing import RETIRE_AFTER_S
from fg_rfid.fixed.all_tags.trackers import TagTrack
from fg_rfid.recording import Recording, open_recording
from fg_rfid.recording.schemas import READS

#: Reads decoded per chunk of the file: what the driver holds at once, and how often the
#: workers get a batch (16384 reads are about half a minute of a 50-visitor museum).
CHUNK_READS = 16384


@dataclass
class AllTagsTrackResult:
    """What ``fg-rfid track --all-tags`` prints (docs/contract.md section 4).

    Attributes:
        method, engine, workers: what ran.
        runtime_s: the one pass over the file: reading, splitting and tracking every tag.
        startup_s: starting the engine's workers (a local Ray, processes), before the pass.
        duration_s: the recording's length (first to last read).
        tracks: one per tag and stay, by EPC and track number.
    """

    method: str
    engine: str
    workers: int
    runtime_s: float
    startup_s: float
    duration_s: float
    reads: int
    tracks: list[TagTrack] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"method": self.method, "engine": self.engine, "workers": self.workers,
                "runtime_s": float(self.runtime_s), "startup_s": float(self.startup_s),
                "duration_s": float(self.duration_s), "reads": self.reads,
                "tracks": [t.to_json() for t in self.tracks]}


def open_all_tags(recording: Recording | str | os.PathLike[str], method: str = "fg", model: Any = None) -> tuple[Recording, Any]:
    """Opens a fixed-mode recording for every tag and resolves its network.

    ``nn-kf`` trains the network first where the geometry has none; ``fg`` starts from the
    exact hyperbola solver instead (as ``fg_rfid.fixed.track``).

    Raises:
        RecordingError: not a usable fixed-mode recording.
        GeometryError: the setup's geometry or the network does not fit.
    """
    from fg_rfid.fixed.inputs import recording_geometry, resolve_model

    rec = recording if isinstance(recording, Recording) else open_recording(recording)
    rec.require_mode("fixed")
    geometry = recording_geometry(rec)
    return rec, resolve_model(model, geometry, train_missing=method == "nn-kf")


def track_all_tags(
    recording: Recording | str | os.PathLike[str],
    method: str = "fg",
    *,
    engine: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    model: Any = None,
    retire_after_s: float = RETIRE_AFTER_S,
    **options: Any,
) -> AllTagsTrackResult:
    """Tracks every tag of a fixed-mode recording but the setup's reference tags.

    The file is read once, in chunks, and split by EPC slice by slice
    (``Recording.epc_slices``): memory holds a chunk, the live trackers and the finished
    tracks, not the file. Each tag's stays (:class:`~fg_rfid.fixed.all_tags.fleet.Fleet`)
    are tracked on the engine's workers.

    Args:
        recording: a fixed-mode recording or its path.
        method: ``fg`` or ``nn-kf``.
        engine: ``local`` (a process pool, the default), ``ray`` or ``inline``.
        workers: processes or actors (default: the cores).
        ray_address: a Ray cluster for ``engine='ray'`` (default: a local Ray).
        model: the hyperbola network, as ``fg_rfid.fixed.track.track`` takes it.
        retire_after_s: a tag unread this long retires its tracker.
        **options: the method's options.

    Returns:
        Every tag's tracks, by EPC and track number; a tag whose reads never support a
        track is listed with no positions and an ``error``.

    Raises:
        RecordingError: not a usable fixed-mode recording.
        GeometryError: the setup's geometry or the network does not fit.
        EstimationError: a bad method or option.
        EngineError: the engine does not start, or a worker dies.
    """
    rec, resolved = open_all_tags(recording, method, model)
    total = rec.topic_counts().get(READS)
    tic = time.perf_counter()
    fleet = Fleet(rec.setup, resolved, method=method, engine=engine, workers=workers, ray_address=ray_address,
                  retire_after_s=retire_after_s, live=False, **options)
    startup = time.perf_counter() - tic
    first_ns = last_ns = None
    try:
        tic = time.perf_counter()
        with progress.counter(f"track --all-tags {rec.path.name}", total, "reads") as count:
            for chunk in rec.read_chunks(chunk_size=CHUNK_READS):
                if first_ns is None:
                    first_ns = int(chunk.t_ns[0])
                last_ns = int(chunk.t_ns[-1])
                fleet.push(chunk)
                count.update(len(chunk))
            fleet.flush()
        runtime = time.perf_counter() - tic
    finally:
        fleet.close()
    duration = 0.0 if first_ns is None else (last_ns - first_ns) * 1e-9
    return AllTagsTrackResult(method, fleet.engine, fleet.workers, runtime, startup, duration, fleet.reads,
                              fleet.tracks())
