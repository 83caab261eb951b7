"""Where each antenna was, and where it faced, at each read: the known trajectory.

Two forms of ``/device/pose`` (docs/contract.md section 4, "Several antennas on one moving
platform"):

- without ``"frame": "device"`` in the setup's ``antennas``, a pose is the phase centre of the
  recording's only antenna and its optional ``yaw_rad`` that antenna's boresight;
- with it, a pose is the platform's (x, y, z, heading) and each ``antennas`` entry gives its
  port's phase centre ``(x, y, z)`` in the platform frame (x forward, y left, z up) and its
  boresight ``yaw_rad`` relative to the platform. An antenna's world position is the pose
  composed with its offset: ``a = p + R(heading) [x, y] , z_p + z``.

The path length ``s`` along the trajectory (of the pose's point) orders a port's reads for the
multipath process; the boresight, where known, lets the estimator tell the two sides of a
straight pass apart (``fg_rfid.known_trajectory.mirror``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import EstimationError, RecordingError
from fg_rfid.recording import DevicePoses, TagReads
from fg_rfid.signal import wrap_to_pi

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class AntennaTrack:
    """The antenna of every read of one tag.

    Attributes:
        xyz: ``(n, 3)`` phase centre of the read's antenna at the read's time.
        boresight_rad: ``(n,)`` heading the antenna faced, NaN where the poses carry no yaw.
        path_s: ``(n,)`` path length of the pose's point at the read's time.
    """

    xyz: FloatArray
    boresight_rad: FloatArray
    path_s: FloatArray

    @property
    def has_boresight(self) -> bool:
        return bool(np.all(np.isfinite(self.boresight_rad)))

    def off_boresight_rad(self, point: FloatArray) -> FloatArray:
        """Angle, in the horizontal plane, between each read's boresight and ``point``."""
        bearing = np.arctan2(point[1] - self.xyz[:, 1], point[0] - self.xyz[:, 0])
        return np.abs(wrap_to_pi(bearing - self.boresight_rad))

    def select(self, index: Any) -> AntennaTrack:
        return AntennaTrack(self.xyz[index], self.boresight_rad[index], self.path_s[index])


def _path_length(poses: DevicePoses) -> FloatArray:
    xyz = np.column_stack([poses.x, poses.y, poses.z])
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])


def platform_offsets(antennas: list[dict[str, Any]] | None) -> dict[int, tuple[FloatArray, float]] | None:
    """Port -> (offset ``(3,)`` in the platform frame, boresight relative to the platform).

    ``None`` when the setup's antennas are not in the platform frame (the single-antenna form).

    Raises:
        RecordingError: some entries say ``"frame": "device"`` and others do not, or an entry
            lacks its port or offset.
    """
    if not antennas:
        return None
    in_device = [a.get("frame") == "device" for a in antennas]
    if not any(in_device):
        return None
    if not all(in_device):
        raise RecordingError('setup antennas mix "frame": "device" entries with world ones: give every port in one frame')
    try:
        return {
            int(a["port"]): (np.array([float(a["x"]), float(a["y"]), float(a.get("z", 0.0))]), float(a.get("yaw_rad", 0.0)))
            for a in antennas
        }
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordingError(f"a setup antenna in the device frame needs port, x, y (and optional z, yaw_rad): {exc}") from None


def antenna_track(reads: TagReads, poses: DevicePoses, antennas: list[dict[str, Any]] | None = None) -> AntennaTrack:
    """The antenna position, boresight and path length of every read.

    Args:
        reads: reads within the poses' time span.
        poses: ``/device/pose``.
        antennas: the setup's ``antennas`` (only ``"frame": "device"`` entries change anything).

    Raises:
        EstimationError: a read names a port the platform's antennas do not list.
        RecordingError: malformed device-frame antennas (:func:`platform_offsets`).
    """
    t = poses.t_ns.astype(float)
    q = reads.t_ns.astype(float)
    point = poses.position_at(reads.t_ns)
    path_s = np.interp(q, t, _path_length(poses))
    have_yaw = np.all(np.isfinite(poses.yaw_rad))
    # Headings are unwrapped before interpolation so a turn through +-pi is not averaged to 0.
    heading = np.interp(q, t, np.unwrap(poses.yaw_rad)) if have_yaw else np.full(q.size, np.nan)
    offsets = platform_offsets(antennas)
    if offsets is None:
        return AntennaTrack(point, heading, path_s)
    if not have_yaw:
        raise EstimationError("antennas in the device frame need the platform's heading: /device/pose lacks yaw_rad")
    unknown = sorted(set(np.unique(reads.antenna).tolist()) - set(offsets))
    if unknown:
        raise EstimationError(f"reads on antenna ports {unknown} that the setup's device-frame antennas do not list")
    offset = np.array([offsets[int(p)][0] for p in reads.antenna]).reshape(-1, 3)
    port_yaw = np.array([offsets[int(p)][1] for p in reads.antenna])
    c, s = np.cos(heading), np.sin(heading)
    xyz = point + np.column_stack([c * offset[:, 0] - s * offset[:, 1], s * offset[:, 0] + c * offset[:, 1], offset[:, 2]])
    return AntennaTrack(xyz, heading + port_yaw, path_s)
