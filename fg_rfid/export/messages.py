"""Estimates as Foxglove well-known messages (JSON encoding), for files and for live views.

Every builder returns the JSON form of one message of the schema it names (see
``fg_rfid.export.schemas``), complete in every field, so the same dictionaries go into an
MCAP file (``fg_rfid.export.foxglove``) and over Foxglove's WebSocket protocol
(``fg_rfid.live_server``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

POSE_IN_FRAME = "foxglove.PoseInFrame"
POSES_IN_FRAME = "foxglove.PosesInFrame"
SCENE_UPDATE = "foxglove.SceneUpdate"

#: RGBA colours of the 3-D scene: estimates orange, their ellipses translucent, antennas blue.
ESTIMATE_COLOR = (1.0, 0.55, 0.1, 1.0)
ELLIPSE_COLOR = (1.0, 0.55, 0.1, 0.35)
ANTENNA_COLOR = (0.2, 0.45, 0.95, 1.0)
USER_COLOR = (0.3, 0.8, 0.35, 1.0)
#: Height drawn for a flat 1-sigma ellipse (a squashed sphere), metres.
ELLIPSE_THICKNESS_M = 0.01
ANTENNA_SIZE_M = 0.08
TAG_SIZE_M = 0.12


def timestamp(t_ns: int) -> dict[str, int]:
    """Foxglove's ``time``: ``{"sec", "nsec"}`` of integer nanoseconds."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _vector(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z)}


def _yaw_quaternion(yaw_rad: float) -> dict[str, float]:
    """The rotation by ``yaw_rad`` about +z (counter-clockwise from +x)."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw_rad / 2.0), "w": math.cos(yaw_rad / 2.0)}


def _color(rgba: Sequence[float]) -> dict[str, float]:
    r, g, b, a = rgba
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def pose(x: float, y: float, z: float = 0.0, yaw_rad: float = 0.0) -> dict[str, Any]:
    """A ``foxglove.Pose``: position and a heading about +z."""
    return {"position": _vector(x, y, z), "orientation": _yaw_quaternion(yaw_rad)}


def pose_in_frame(t_ns: int, frame_id: str, x: float, y: float, z: float = 0.0, yaw_rad: float = 0.0) -> dict[str, Any]:
    """A ``foxglove.PoseInFrame`` message."""
    return {"timestamp": timestamp(t_ns), "frame_id": frame_id, "pose": pose(x, y, z, yaw_rad)}


def poses_in_frame(t_ns: int, frame_id: str, points: Sequence[Sequence[float]]) -> dict[str, Any]:
    """A ``foxglove.PosesInFrame`` message of ``(x, y, z)`` points (a track)."""
    return {"timestamp": timestamp(t_ns), "frame_id": frame_id, "poses": [pose(*p) for p in points]}


def _entity(t_ns: int, frame_id: str, entity_id: str, *, spheres: list[dict[str, Any]] | None = None,
            lines: list[dict[str, Any]] | None = None, texts: list[dict[str, Any]] | None = None,
            metadata: dict[str, str] | None = None) -> dict[str, Any]:
    """A ``foxglove.SceneEntity`` that stays until an entity of the same id replaces it."""
    return {
        "timestamp": timestamp(t_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
        "arrows": [],
        "cubes": [],
        "spheres": spheres or [],
        "cylinders": [],
        "lines": lines or [],
        "triangles": [],
        "texts": texts or [],
        "models": [],
    }


def scene_update(entities: list[dict[str, Any]]) -> dict[str, Any]:
    """A ``foxglove.SceneUpdate`` that adds (or replaces) ``entities``."""
    return {"deletions": [], "entities": entities}


def deletion(t_ns: int, entity_id: str) -> dict[str, Any]:
    """A ``foxglove.SceneUpdate`` that removes the entity ``entity_id`` (a track that ended)."""
    return {"deletions": [{"timestamp": timestamp(t_ns), "type": 0, "id": entity_id}], "entities": []}  # 0: MATCHING_ID


def tag_entity(t_ns: int, frame_id: str, entity_id: str, label: str, x: float, y: float, z: float) -> dict[str, Any]:
    """One tag of many: a sphere at its estimate and its label."""
    size = _vector(TAG_SIZE_M, TAG_SIZE_M, TAG_SIZE_M)
    sphere = {"pose": pose(x, y, z), "size": size, "color": _color(ESTIMATE_COLOR)}
    text = {"pose": pose(x, y, z + TAG_SIZE_M), "billboard": True, "font_size": 12.0, "scale_invariant": True,
            "color": _color(ESTIMATE_COLOR), "text": label}
    return _entity(t_ns, frame_id, entity_id, spheres=[sphere], texts=[text])


def ellipse_axes(covariance: np.ndarray) -> tuple[float, float, float]:
    """The 1-sigma ellipse of a 2x2 covariance: ``(sigma_major, sigma_minor, angle_rad)``,
    the angle of the major axis counter-clockwise from +x, in ``(-pi/2, pi/2]``."""
    values, vectors = np.linalg.eigh(np.asarray(covariance, dtype=float)[:2, :2])
    major = vectors[:, 1]
    angle = math.atan(major[1] / major[0]) if major[0] != 0.0 else math.pi / 2  # an axis has no sign
    return (math.sqrt(max(values[1], 0.0)), math.sqrt(max(values[0], 0.0)), angle)


def covariance_of(sigma_x: float | None, sigma_y: float | None, covariance: np.ndarray | None) -> np.ndarray | None:
    """The 2x2 covariance of an estimate: its own, else one from its sigmas, else ``None``."""
    if covariance is not None:
        return np.asarray(covariance, dtype=float)[:2, :2]
    if sigma_x is None or sigma_y is None or not (math.isfinite(sigma_x) and math.isfinite(sigma_y)):
        return None
    return np.diag([sigma_x**2, sigma_y**2])


def ellipse_entity(t_ns: int, frame_id: str, entity_id: str, x: float, y: float, z: float,
                   covariance: np.ndarray) -> dict[str, Any]:
    """A flat ellipsoid whose outline is the 1-sigma ellipse of ``covariance`` around ``(x, y)``."""
    major, minor, angle = ellipse_axes(covariance)
    sphere = {
        "pose": pose(x, y, z, angle),
        "size": _vector(2.0 * major, 2.0 * minor, ELLIPSE_THICKNESS_M),
        "color": _color(ELLIPSE_COLOR),
    }
    return _entity(t_ns, frame_id, entity_id, spheres=[sphere],
                   metadata={"sigma_major_m": f"{major:.4f}", "sigma_minor_m": f"{minor:.4f}"})


def antennas_entity(t_ns: int, frame_id: str, antennas: dict[int, tuple[float, float, float]]) -> dict[str, Any]:
    """The fixed antennas: a small sphere and a label per port."""
    size = _vector(ANTENNA_SIZE_M, ANTENNA_SIZE_M, ANTENNA_SIZE_M)
    spheres = [{"pose": pose(*xyz), "size": size, "color": _color(ANTENNA_COLOR)} for xyz in antennas.values()]
    texts = [
        {"pose": pose(x, y, z + ANTENNA_SIZE_M), "billboard": True, "font_size": 14.0, "scale_invariant": True,
         "color": _color(ANTENNA_COLOR), "text": f"antenna {port}"}
        for port, (x, y, z) in antennas.items()
    ]
    return _entity(t_ns, frame_id, "antennas", spheres=spheres, texts=texts)


def path_entity(t_ns: int, frame_id: str, entity_id: str, points: np.ndarray, rgba: Sequence[float]) -> dict[str, Any]:
    """A line strip through ``points`` (n, 3): a moving antenna's path."""
    line = {
        "type": 0,  # LINE_STRIP
        "pose": pose(0.0, 0.0, 0.0),
        "thickness": 2.0,
        "scale_invariant": True,
        "points": [_vector(*p) for p in np.asarray(points, dtype=float)],
        "color": _color(rgba),
        "colors": [],
        "indices": [],
    }
    return _entity(t_ns, frame_id, entity_id, lines=[line])
