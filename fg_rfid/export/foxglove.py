"""``--out EST.mcap``: a recording and its estimates in one file that opens in Foxglove.

The output holds every record of the input (its topics, foreign ones included, copied byte
for byte, its metadata and attachments) plus the estimates in Foxglove's well-known schemas,
JSON encoding (docs/contract.md section 4), merged in time order, written with ``foxglove-sdk``'s
MCAP writer:

| topic | schema | what |
| --- | --- | --- |
| ``/estimate/tag`` | ``foxglove.PoseInFrame`` | every position of a track; a located tag's position |
| ``/estimate/track`` | ``foxglove.PosesInFrame`` | once a second, the track of the last ``TRAIL_S`` seconds |
| ``/estimate/uncertainty`` | ``foxglove.SceneUpdate`` | the 1-sigma ellipse of each estimate |
| ``/setup/antennas`` | ``foxglove.SceneUpdate`` | the fixed antennas, or a moving antenna's path |
| ``/estimate/user`` | ``foxglove.PoseInFrame`` | handheld: the user's pose at each SCAN |
| ``/estimate/error`` | ``fg_rfid.EstimateError`` | distance to the truth, where the recording has it in the estimate's frame |
| ``/estimate/tags`` | ``foxglove.SceneUpdate`` | every tag (``track --all-tags``): one entity per EPC at each position, with its trail |

With every tag (``track --all-tags``), the tags share ``/estimate/tag`` (a pose per estimate),
``/estimate/tags``, ``/estimate/uncertainty`` and ``/estimate/error``: one scene entity per EPC (its id is the EPC; its trail ``EPC/trail``),
removed when the tag's track ends, so that the 3-D panel shows every visitor at once.

With every tag of a known-trajectory recording (``locate --all-tags``), each located tag has
its pose on ``/estimate/tag`` and its ellipse on ``/estimate/uncertainty`` (scene entity: its
EPC), at the time of the drive's last pose.

Frames: ``world`` for fixed and known-trajectory recordings, ``first_scan`` (the user at the
first SCAN at the origin, facing +y) for handheld ones.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fg_rfid.errors import ExportError
from fg_rfid.estimate import LocateResult, TrackResult
from fg_rfid.export import messages as fm
from fg_rfid.export.schemas import foxglove_schema_bytes
from fg_rfid.recording import Recording, open_recording

if TYPE_CHECKING:
    from fg_rfid.known_trajectory.locate import AllTagsResult

TAG = "/estimate/tag"
TRACK = "/estimate/track"
UNCERTAINTY = "/estimate/uncertainty"
ANTENNAS = "/setup/antennas"
USER = "/estimate/user"
ERROR = "/estimate/error"
TAGS = "/estimate/tags"

#: Seconds of track each ``/estimate/track`` message shows, and how often one is written.
TRAIL_S = 30.0
TRACK_PERIOD_S = 1.0

ERROR_SCHEMA_NAME = "fg_rfid.EstimateError"
ERROR_SCHEMA: dict[str, Any] = {
    "title": ERROR_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer"},
        "epc": {"type": "string"},
        "error_m": {"type": "number", "minimum": 0},
        "truth_x": {"type": "number"},
        "truth_y": {"type": "number"},
    },
    "required": ["t_ns", "epc", "error_m", "truth_x", "truth_y"],
}

#: topic -> the schema its messages follow
ESTIMATE_SCHEMAS = {
    TAG: fm.POSE_IN_FRAME,
    TRACK: fm.POSES_IN_FRAME,
    UNCERTAINTY: fm.SCENE_UPDATE,
    ANTENNAS: fm.SCENE_UPDATE,
    USER: fm.POSE_IN_FRAME,
    ERROR: ERROR_SCHEMA_NAME,
    TAGS: fm.SCENE_UPDATE,
}


@dataclass(frozen=True)
class EstimateMessage:
    """One message to add: its log time, topic and JSON body."""

    t_ns: int
    topic: str
    message: dict[str, Any]


def schema_bytes(name: str) -> bytes:
    """The JSON schema text of one of :data:`ESTIMATE_SCHEMAS`' schemas."""
    if name == ERROR_SCHEMA_NAME:
        return json.dumps(ERROR_SCHEMA, separators=(",", ":")).encode()
    return foxglove_schema_bytes(name)


# -- what each estimate becomes ------------------------------------------------------------


def _antenna_messages(recording: Recording, t_ns: int, frame: str) -> list[EstimateMessage]:
    """The fixed antennas, once, at the start of the track."""
    entity = fm.antennas_entity(t_ns, frame, recording.setup.antenna_positions())
    return [EstimateMessage(t_ns, ANTENNAS, fm.scene_update([entity]))]


def _truth_xy(recording: Recording, epc: str) -> tuple[np.ndarray, np.ndarray] | None:
    """The tag's true ``(t_ns, xy)`` from ``/truth/tag_position``, or ``None`` without truth."""
    truth = recording.truth_tag_positions()
    truth = truth.select(np.char.lower(truth.epc.astype(str)) == epc.lower())
    if len(truth) == 0:
        return None
    return truth.t_ns, np.stack([truth.x, truth.y], axis=1)


def _error_message(truth: tuple[np.ndarray, np.ndarray], epc: str, t_ns: int, x: float, y: float) -> EstimateMessage | None:
    """The distance to the truth at ``t_ns`` (linear between truth samples; none outside them)."""
    t, xy = truth
    if not t[0] <= t_ns <= t[-1]:
        return None
    tx, ty = (float(np.interp(t_ns, t, xy[:, k])) for k in (0, 1))
    error = math.hypot(x - tx, y - ty)
    return EstimateMessage(t_ns, ERROR, {"t_ns": int(t_ns), "epc": epc, "error_m": error, "truth_x": tx, "truth_y": ty})


def track_messages(recording: Recording, result: TrackResult) -> list[EstimateMessage]:
    """The estimate topics of a fixed-antenna track (frame ``world``)."""
    frame = "world"
    if not result.positions:
        return []
    height = recording.setup.tag_height_m or 0.0
    out = _antenna_messages(recording, result.positions[0].t_ns, frame)
    truth = _truth_xy(recording, result.epc)
    trail: list[tuple[int, tuple[float, float, float]]] = []
    next_track_ns = result.positions[0].t_ns
    for i, p in enumerate(result.positions):
        z = height if p.z is None else p.z
        out.append(EstimateMessage(p.t_ns, TAG, fm.pose_in_frame(p.t_ns, frame, p.x, p.y, z)))
        cov = fm.covariance_of(p.sigma_x, p.sigma_y, p.covariance)
        if cov is not None:
            entity = fm.ellipse_entity(p.t_ns, frame, "tag", p.x, p.y, z, cov)
            out.append(EstimateMessage(p.t_ns, UNCERTAINTY, fm.scene_update([entity])))
        trail.append((p.t_ns, (p.x, p.y, z)))
        if p.t_ns >= next_track_ns or i == len(result.positions) - 1:
            since = p.t_ns - int(TRAIL_S * 1e9)
            points = [xyz for t, xyz in trail if t >= since]
            out.append(EstimateMessage(p.t_ns, TRACK, fm.poses_in_frame(p.t_ns, frame, points)))
            next_track_ns = p.t_ns + int(TRACK_PERIOD_S * 1e9)
        if truth is not None:
            error = _error_message(truth, result.epc, p.t_ns, p.x, p.y)
            if error is not None:
                out.append(error)
    return out


def all_tags_messages(recording: Recording, tracks: list[Any]) -> list[EstimateMessage]:
    """The estimate topics of every tag's tracks (``TagTrack`` s of ``track --all-tags``)."""
    frame = "world"
    starts = [t.positions[0].t_ns for t in tracks if t.positions]
    if not starts:
        return []
    height = recording.setup.tag_height_m or 0.0
    out = _antenna_messages(recording, min(starts), frame)
    truth_all = recording.truth_tag_positions()
    truth_epcs = np.char.lower(truth_all.epc.astype(str))
    for track in tracks:
        if not track.positions:
            continue
        epc = track.epc
        mine = truth_all.select(truth_epcs == epc.lower())
        truth = (mine.t_ns, np.stack([mine.x, mine.y], axis=1)) if len(mine) else None
        trail: list[tuple[int, tuple[float, float, float]]] = []
        next_trail_ns = track.positions[0].t_ns
        label = f"{epc[-6:]} #{track.track}"
        for i, p in enumerate(track.positions):
            z = height if p.z is None else p.z
            entities = [fm.tag_entity(p.t_ns, frame, epc, label, p.x, p.y, z)]
            # the contract's /estimate/tag, a pose per estimate; the scene entity names the EPC
            out.append(EstimateMessage(p.t_ns, TAG, fm.pose_in_frame(p.t_ns, frame, p.x, p.y, z)))
            cov = fm.covariance_of(p.sigma_x, p.sigma_y, p.covariance)
            if cov is not None:
                out.append(EstimateMessage(p.t_ns, UNCERTAINTY, fm.scene_update([fm.ellipse_entity(p.t_ns, frame, epc, p.x, p.y, z, cov)])))
            trail.append((p.t_ns, (p.x, p.y, z)))
            if p.t_ns >= next_trail_ns or i == len(track.positions) - 1:
                since = p.t_ns - int(TRAIL_S * 1e9)
                points = np.array([xyz for t, xyz in trail if t >= since])
                entities.append(fm.path_entity(p.t_ns, frame, f"{epc}/trail", points, fm.ESTIMATE_COLOR))
                next_trail_ns = p.t_ns + int(TRACK_PERIOD_S * 1e9)
            out.append(EstimateMessage(p.t_ns, TAGS, fm.scene_update(entities)))
            if truth is not None:
                error = _error_message(truth, epc, p.t_ns, p.x, p.y)
                if error is not None:
                    out.append(error)
        end = track.positions[-1].t_ns + 1
        for topic, entity in ((TAGS, epc), (TAGS, f"{epc}/trail"), (UNCERTAINTY, epc)):
            out.append(EstimateMessage(end, topic, fm.deletion(end, entity)))
    return out


def _platform_path(recording: Recording, frame: str) -> tuple[list[EstimateMessage], int]:
    """The moving antenna's path, once, and the time of the last pose (where static tags' estimates go)."""
    poses = recording.device_poses()
    t_first, t_last = int(poses.t_ns[0]), int(poses.t_ns[-1])
    path = np.stack([poses.x, poses.y, poses.z], axis=1)
    return [EstimateMessage(t_first, ANTENNAS, fm.scene_update([fm.path_entity(t_first, frame, "antenna-path", path, fm.ANTENNA_COLOR)]))], t_last


def _static_tag_messages(recording: Recording, epc: str, entity_id: str, t_ns: int, x: float, y: float,
                         z: float | None, cov: np.ndarray | None, frame: str) -> list[EstimateMessage]:
    """A static tag's estimate at ``t_ns``: its pose, its 1-sigma ellipse (scene entity
    ``entity_id``) and, where the recording has the truth, its error."""
    z = 0.0 if z is None else z
    out = [EstimateMessage(t_ns, TAG, fm.pose_in_frame(t_ns, frame, x, y, z))]
    if cov is not None:
        out.append(EstimateMessage(t_ns, UNCERTAINTY, fm.scene_update([fm.ellipse_entity(t_ns, frame, entity_id, x, y, z, cov)])))
    truth = _truth_xy(recording, epc)
    if truth is not None:
        # a static tag: its last true position is where it is
        error = _error_message((np.array([truth[0][-1], t_ns]), np.repeat(truth[1][-1:], 2, axis=0)), epc, t_ns, x, y)
        if error is not None:
            out.append(error)
    return out


def _known_trajectory_messages(recording: Recording, result: LocateResult) -> list[EstimateMessage]:
    frame = "world"
    out, t_last = _platform_path(recording, frame)
    target = result.target
    if target is None:
        return out
    cov = fm.covariance_of(target.sigma_x, target.sigma_y, target.covariance)
    return out + _static_tag_messages(recording, result.epc, "tag", t_last, target.x, target.y, target.z, cov, frame)


def all_targets_messages(recording: Recording, result: AllTagsResult) -> list[EstimateMessage]:
    """The estimate topics of ``locate --all-tags`` (every located tag's
    pose on ``/estimate/tag`` and its ellipse on ``/estimate/uncertainty`` (scene entity = its
    EPC), at the end of the drive; tags that could not be located are left out."""
    frame = "world"
    out, t_last = _platform_path(recording, frame)
    for target in result.targets:
        fit = target.fit
        if fit is None:
            continue
        p = np.asarray(fit.position, dtype=float)
        z = float(p[2]) if p.size == 3 else None
        cov = np.asarray(fit.covariance, dtype=float)[:2, :2]
        out += _static_tag_messages(recording, target.epc, target.epc, t_last, float(p[0]), float(p[1]), z, cov, frame)
    return out


def _rotate(cov: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    r = np.array([[c, -s], [s, c]])
    return r @ cov @ r.T


def _handheld_messages(recording: Recording, result: LocateResult) -> list[EstimateMessage]:
    """Handheld walks, in the ``first_scan`` frame.

    The user's facing at SCAN k is the IMU yaw at its start relative to the first SCAN's
    (docs/contract.md section 2); the user's position at SCAN k is where that SCAN's estimate
    (distance and bearing from the user) puts the user relative to the located tag. Each
    SCAN's 1-sigma ellipse is its covariance in the user's frame turned into ``first_scan``,
    drawn around the tag, so the ellipses show how the walk narrowed the estimate down.
    """
    from fg_rfid.handheld.session import session_from_recording

    frame = "first_scan"
    target = result.target
    if target is None or not result.estimates:
        return []
    scans = {it.scan.index: it.scan for it in session_from_recording(recording, result.epc).iterations}
    first_yaw = scans[min(scans)].yaw_start_rad
    z = 0.0 if target.z is None else target.z
    out: list[EstimateMessage] = []
    for e in result.estimates:
        scan = scans.get(e.scan)
        # A weak SCAN may leave a method with no estimate: no pose to place the user at.
        if scan is None or not e.located:
            continue
        # user at the first SCAN faces +y: a heading of pi/2 from +x
        facing = math.pi / 2 + (scan.yaw_start_rad - first_yaw)
        towards_tag = facing + math.radians(e.bearing_deg)
        ux = target.x - e.distance_m * math.cos(towards_tag)
        uy = target.y - e.distance_m * math.sin(towards_tag)
        out.append(EstimateMessage(e.t_ns, USER, fm.pose_in_frame(e.t_ns, frame, ux, uy, 0.0, facing)))
        if e.covariance is not None:
            cov = _rotate(np.asarray(e.covariance, dtype=float)[:2, :2], facing - math.pi / 2)
            out.append(EstimateMessage(e.t_ns, UNCERTAINTY, fm.scene_update([fm.ellipse_entity(e.t_ns, frame, "tag", target.x, target.y, z, cov)])))
    t_last = result.estimates[-1].t_ns
    out.append(EstimateMessage(t_last, TAG, fm.pose_in_frame(t_last, frame, target.x, target.y, z)))
    cov = fm.covariance_of(target.sigma_x, target.sigma_y, target.covariance)
    if cov is not None:
        out.append(EstimateMessage(t_last, UNCERTAINTY, fm.scene_update([fm.ellipse_entity(t_last, frame, "tag", target.x, target.y, z, cov)])))
    return out


def locate_messages(recording: Recording, result: LocateResult) -> list[EstimateMessage]:
    """The estimate topics of ``fg-rfid locate`` (handheld or known_trajectory)."""
    if recording.setup.mode == "known_trajectory":
        return _known_trajectory_messages(recording, result)
    return _handheld_messages(recording, result)


# -- the file ------------------------------------------------------------------------------


def write_with_estimates(source: str | os.PathLike[str], out: str | os.PathLike[str],
                         estimates: list[EstimateMessage]) -> dict[str, int]:
    """Copies ``source`` into ``out`` and adds ``estimates``, merged by log time.

    Topics of ``source`` that an estimate topic would duplicate (a file written by this
    function before) are left out, so exporting an export replaces its estimates.

    Returns:
        Messages written per estimate topic.

    Raises:
        RecordingError: ``source`` is not a readable MCAP file.
        ExportError: ``out`` is ``source`` or cannot be written.
    """
    import foxglove
    from mcap.records import Attachment, Channel, Message, Metadata, Schema

    source, out = Path(source), Path(out)
    if out.exists() and out.resolve() == source.resolve():
        raise ExportError(f"--out {out} is the input recording; write the estimates to another file")
    recording = open_recording(source)
    pending = sorted(estimates, key=lambda e: e.t_ns)
    context = foxglove.Context()
    try:
        writer = foxglove.open_mcap(out, allow_overwrite=True, context=context)
    except Exception as exc:  # noqa: BLE001 - the SDK raises its own untyped I/O errors
        raise ExportError(f"cannot write {out}: {exc}") from None
    outputs = {topic: foxglove.Channel(topic, schema=foxglove.Schema(name=name, encoding="jsonschema", data=schema_bytes(name)),
                                       message_encoding="json", context=context)
               for topic, name in ESTIMATE_SCHEMAS.items() if any(e.topic == topic for e in pending)}
    counts = dict.fromkeys(outputs, 0)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Any] = {}
    k = 0

    def flush_until(t_ns: float) -> None:
        nonlocal k
        while k < len(pending) and pending[k].t_ns <= t_ns:
            e = pending[k]
            outputs[e.topic].log(json.dumps(e.message, allow_nan=False).encode(), log_time=int(e.t_ns))
            counts[e.topic] += 1
            k += 1

    with writer:
        for record in recording.raw_records():
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel) and record.topic not in ESTIMATE_SCHEMAS:
                schema = schemas.get(record.schema_id)
                channels[record.id] = foxglove.Channel(
                    record.topic, message_encoding=record.message_encoding, context=context,
                    schema=None if schema is None else foxglove.Schema(name=schema.name, encoding=schema.encoding, data=schema.data),
                    metadata=dict(record.metadata) or None,
                )
            elif isinstance(record, Message) and record.channel_id in channels:
                flush_until(record.log_time)
                channels[record.channel_id].log(record.data, log_time=record.log_time)
            elif isinstance(record, Metadata):
                writer.write_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Attachment):
                writer.attach(log_time=record.log_time, create_time=record.create_time, name=record.name,
                              media_type=record.media_type, data=record.data)
        flush_until(math.inf)
    return counts


def export_locate(source: str | os.PathLike[str], result: LocateResult, out: str | os.PathLike[str]) -> dict[str, int]:
    """Writes ``source`` with the estimates of ``locate`` into ``out`` (see the module doc).

    Raises:
        RecordingError, ExportError: as :func:`write_with_estimates`.
    """
    return write_with_estimates(source, out, locate_messages(open_recording(source), result))


def export_all_targets(source: str | os.PathLike[str], result: AllTagsResult, out: str | os.PathLike[str]) -> dict[str, int]:
    """Writes ``source`` with every tag's estimate of ``locate --all-tags`` into ``out``.

    Raises:
        RecordingError, ExportError: as :func:`write_with_estimates`.
    """
    return write_with_estimates(source, out, all_targets_messages(open_recording(source), result))


def export_track(source: str | os.PathLike[str], result: TrackResult, out: str | os.PathLike[str]) -> dict[str, int]:
    """Writes ``source`` with the positions of ``track`` into ``out`` (see the module doc).

    Raises:
        RecordingError, ExportError: as :func:`write_with_estimates`.
    """
    return write_with_estimates(source, out, track_messages(open_recording(source), result))


def export_all_tags(source: str | os.PathLike[str], tracks: list[Any], out: str | os.PathLike[str]) -> dict[str, int]:
    """Writes ``source`` with every tag's tracks (``track --all-tags``) into ``out``.

    Raises:
        RecordingError, ExportError: as :func:`write_with_estimates`.
    """
    return write_with_estimates(source, out, all_tags_messages(open_recording(source), tracks))


__all__ = [
    "ANTENNAS", "ERROR", "ESTIMATE_SCHEMAS", "EstimateMessage", "TAG", "TAGS", "TRACK", "UNCERTAINTY",
    "USER", "all_tags_messages", "export_all_tags", "export_locate", "export_track", "locate_messages",
    "schema_bytes", "track_messages", "write_with_estimates",
]
