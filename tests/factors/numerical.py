"""Numerical derivatives the factor tests compare the Jacobians with (central differences)."""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np
from gtsam.utils.numerical_derivative import numericalDerivative11

#: The step of every central difference.
EPS = 1e-6


def numeric_vector(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """d fun / d x (m, len(x)) of a vector function of a vector."""
    cols = []
    for j in range(x.size):
        e = np.zeros(x.size)
        e[j] = EPS
        cols.append((fun(x + e) - fun(x - e)) / (2 * EPS))
    return np.column_stack(cols)


def _pose_vec(pose: gtsam.Pose2) -> np.ndarray:
    return np.array([pose.x(), pose.y(), pose.theta()])


def numeric_pose(fun: Callable[[np.ndarray], np.ndarray], pose: np.ndarray) -> np.ndarray:
    """d fun / d xi at ``pose`` ``(x, y, theta)`` in GTSAM's local tangent space (``retract``)."""
    base = gtsam.Pose2(*pose)
    cols = []
    for j in range(3):
        xi = np.zeros(3)
        xi[j] = EPS
        cols.append((fun(_pose_vec(base.retract(xi))) - fun(_pose_vec(base.retract(-xi)))) / (2 * EPS))
    return np.column_stack(cols)


def gtsam_numerical(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """GTSAM's own numerical derivative of ``fun`` at ``x``."""
    return numericalDerivative11(fun, np.asarray(x, dtype=float), delta=EPS)
