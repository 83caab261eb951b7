"""Merging the recordings of several antennas on one moving platform into one recording.

Each input is a single-antenna known_trajectory recording of the same drive: ``/device/pose``
is its antenna's phase centre and ``yaw_rad`` its boresight. The output has the form of
docs/contract.md section 4 ("Several antennas on one moving platform"): one ``/device/pose`` of the
platform, and one ``"frame": "device"`` antenna entry per input, port ``i`` for the ``i``-th
input, so that one factor graph uses every antenna of the drive.

The platform frame is the first input's antenna: its phase centre is the platform's point and
its boresight the platform's heading. The offset of input ``i`` is measured from the poses
themselves: at each of its pose times, its antenna position minus the first input's
(interpolated at that time), rotated into the platform frame by the heading, averaged over
the drive; its boresight is the circular mean of its yaw minus the heading. The first input's
offset is then zero. The platform's poses are every input's poses brought back to the
platform's point (``p = a_i - R(heading) offset_i``), in time order, so no input's reads fall
outside the trajectory.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fg_rfid.errors import RecordingError
from fg_rfid.recording import DEVICE_POSE, READS, DevicePoses, Setup, open_recording, write_recording
from fg_rfid.signal import circular_mean, wrap_to_pi


@dataclass(frozen=True)
class PlatformAntenna:
    """One input's antenna in the platform frame (x forward, y left, z up)."""

    port: int
    source: str
    x: float
    y: float
    z: float
    yaw_rad: float

    def setup_entry(self) -> dict[str, object]:
        return {"port": self.port, "frame": "device", "x": self.x, "y": self.y, "z": self.z,
                "yaw_rad": self.yaw_rad, "reader": self.source}


def _heading(poses: DevicePoses, t_ns: np.ndarray) -> np.ndarray:
    return np.interp(t_ns.astype(float), poses.t_ns.astype(float), np.unwrap(poses.yaw_rad))


def antenna_offset(reference: DevicePoses, other: DevicePoses, port: int, source: str) -> PlatformAntenna:
    """``other``'s antenna in the frame of ``reference``'s (see the module docstring)."""
    inside = (other.t_ns >= reference.t_ns[0]) & (other.t_ns <= reference.t_ns[-1])
    if not np.any(inside):
        raise RecordingError(f"{source}: its poses do not overlap the first input's in time: not the same drive")
    t = other.t_ns[inside]
    heading = _heading(reference, t)
    delta = np.column_stack([other.x[inside], other.y[inside], other.z[inside]]) - reference.position_at(t)
    c, s = np.cos(heading), np.sin(heading)
    forward = c * delta[:, 0] + s * delta[:, 1]
    left = -s * delta[:, 0] + c * delta[:, 1]
    yaw = float(circular_mean(wrap_to_pi(other.yaw_rad[inside] - heading), 2.0 * np.pi))
    return PlatformAntenna(port, source, float(np.mean(forward)), float(np.mean(left)), float(np.mean(delta[:, 2])), yaw)


def merge_platform(
    inputs: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str]
) -> tuple[list[PlatformAntenna], dict[str, int]]:
    """Writes the recordings ``inputs`` of one drive as one platform recording at ``out``.

    Returns:
        The antennas (port ``i`` for the ``i``-th input) and the messages written per topic.

    Raises:
        RecordingError: fewer than two inputs, an input that is not a single-antenna
            known_trajectory recording with a boresight, different phase wraps, or inputs whose
            drives do not overlap in time.
    """
    if len(inputs) < 2:
        raise RecordingError("merge-platform needs the recordings of at least two antennas of one drive")
    recordings = [open_recording(p) for p in inputs]
    for path, rec in zip(inputs, recordings):
        rec.require_mode("known_trajectory")
        if any(a.get("frame") == "device" for a in rec.setup.antennas or []):
            raise RecordingError(f"{path}: already a platform recording (antennas in the device frame)")
    wraps = {rec.setup.phase_wrap_rad for rec in recordings}
    if len(wraps) > 1:
        raise RecordingError(f"the inputs report phase with different wraps ({sorted(wraps)}): they need one reader type")
    poses = [rec.device_poses() for rec in recordings]
    for path, p in zip(inputs, poses):
        if len(p) < 2 or not np.all(np.isfinite(p.yaw_rad)):
            raise RecordingError(f"{path}: /device/pose needs yaw_rad (the antenna's boresight) on every pose")
    names = [os.path.splitext(os.path.basename(os.fspath(p)))[0] for p in inputs]
    antennas = [antenna_offset(poses[0], p, i + 1, name) for i, (p, name) in enumerate(zip(poses, names))]

    pose_messages, read_messages = [], []
    for antenna, p, rec in zip(antennas, poses, recordings):
        heading = np.unwrap(p.yaw_rad) - antenna.yaw_rad
        c, s = np.cos(heading), np.sin(heading)
        px = p.x - (c * antenna.x - s * antenna.y)
        py = p.y - (s * antenna.x + c * antenna.y)
        pz = p.z - antenna.z
        pose_messages += [
            {"t_ns": int(t), "x": float(x), "y": float(y), "z": float(z), "yaw_rad": float(wrap_to_pi(h))}
            for t, x, y, z, h in zip(p.t_ns, px, py, pz, heading)
        ]
        for m in rec.reads().to_messages():
            read_messages.append(m | {"antenna": antenna.port, "reader": antenna.source})
    areas = [rec.setup.area for rec in recordings if rec.setup.area]
    area = None
    if areas:
        area = {"x_min": min(a["x_min"] for a in areas), "x_max": max(a["x_max"] for a in areas),
                "y_min": min(a["y_min"] for a in areas), "y_max": max(a["y_max"] for a in areas)}
    setup = Setup(
        mode="known_trajectory",
        phase_wrap_rad=recordings[0].setup.phase_wrap_rad,
        antennas=[a.setup_entry() for a in antennas],
        area=area,
        extra={"merged_from": json.dumps(names)},
    )
    counts = write_recording(out, setup, {READS: read_messages, DEVICE_POSE: pose_messages})
    return antennas, counts
