"""The handheld graph's variables: their keys, the records the graph keeps of them, and copying
their values between ``gtsam.Values``.

Keys: ``t0`` the target (Point2 in the frame of the user at the first SCAN; Point3 with
``estimate_height``, its third coordinate the squared height); ``x*`` a Pose2 of the user (position = arc centre, theta = facing) at
every SCAN's start and at the end of every TURN and MOVE; ``a*`` the arc radius of every SCAN
(Vector1); ``n*`` one nuisance vector per phase factor (the runs' offsets, the wobble's and
the heading error's spline coefficients); ``p0`` the RSSI level at 1 m.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import T
from numpy.typing import NDArray

#: The target's key.
TARGET = T(0)


@dataclass
class UserPose:
    """A user pose variable: its key, the time its facing refers to, and the IMU yaw there."""

    key: int
    t_ns: int
    yaw_rad: float
    yaw_sigma_rad: float


@dataclass
class ScanRecord:
    """A SCAN's index, end time, pose and radius, and where its factors start in the graph."""

    index: int
    t_end_ns: int
    pose: UserPose
    radius_key: int
    first_factor: int


def target_of(values: gtsam.Values, target_dim: int) -> NDArray[np.float64]:
    """The target's position (2 or 3 coordinates) in ``values``."""
    return np.asarray(values.atPoint2(TARGET) if target_dim == 2 else values.atPoint3(TARGET), dtype=float)


def pose_vector(pose: gtsam.Pose2) -> NDArray[np.float64]:
    """``[x, y, theta]`` of a Pose2."""
    return np.array([pose.x(), pose.y(), pose.theta()])


def graph_keys(graph: gtsam.NonlinearFactorGraph) -> list[int]:
    """The graph's keys as a list. (Iterating the temporary KeySet that ``keys()`` returns
    crashes the interpreter: the set dies while it is being iterated.)"""
    keys = graph.keys()
    return list(keys)


def is_pose(key: int) -> bool:
    """The key is a user pose's (a Pose2; see the module docstring)."""
    return chr(gtsam.Symbol(key).chr()) == "x"


def copy_value(src: gtsam.Values, dst: gtsam.Values, key: int) -> None:
    """Copies one variable; its type follows from the key's symbol (see the module docstring)."""
    kind = chr(gtsam.Symbol(key).chr())
    if kind == "x":
        dst.insert(key, src.atPose2(key))
    elif kind == "t":
        dst.insert(key, src.atPoint2(key) if src.atVector(key).size == 2 else src.atPoint3(key))
    else:
        dst.insert(key, src.atVector(key))
