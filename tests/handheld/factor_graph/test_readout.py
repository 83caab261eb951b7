"""The handheld graph's readout (fg_rfid.handheld.factor_graph.readout): the Jacobians that
carry the target's and the pose's covariance into distance, bearing and the user's frame."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from fg_rfid.handheld.factor_graph.readout import distance_bearing_jacobian, user_frame_jacobian

POSE = gtsam.Pose2(0.4, -0.3, 1.2)
TARGET = np.array([-1.5, 3.2])


def _numerical(f, target: np.ndarray, pose: gtsam.Pose2, eps: float = 1e-6) -> np.ndarray:
    """Central differences of ``f(target, pose)`` in ``[T (2), pose (3, local: retract)]``."""
    columns = []
    for k in range(5):
        step = np.zeros(5)
        step[k] = eps
        plus = f(target + step[:2], pose.retract(step[2:]))
        minus = f(target - step[:2], pose.retract(-step[2:]))
        columns.append((plus - minus) / (2 * eps))
    return np.stack(columns, axis=1)


def test_distance_bearing_and_their_jacobian() -> None:
    dist, bearing, jac = distance_bearing_jacobian(TARGET, POSE)
    v = TARGET - np.array([POSE.x(), POSE.y()])
    assert dist == pytest.approx(np.hypot(*v))
    assert bearing == pytest.approx(math.atan2(v[1], v[0]) - POSE.theta())

    def f(t, p):
        d, b, _ = distance_bearing_jacobian(t, p)
        return np.array([d, b])

    np.testing.assert_allclose(jac, _numerical(f, TARGET, POSE), atol=1e-8)


def test_user_frame_and_its_jacobian() -> None:
    p_user, jac = user_frame_jacobian(TARGET, POSE)
    # The user faces +y in their own frame: the target straight ahead at distance d is (0, d).
    facing = np.array([math.cos(POSE.theta()), math.sin(POSE.theta())])
    ahead, _ = user_frame_jacobian(np.array([POSE.x(), POSE.y()]) + 2.0 * facing, POSE)
    np.testing.assert_allclose(ahead, [0.0, 2.0], atol=1e-12)
    assert np.linalg.norm(p_user) == pytest.approx(distance_bearing_jacobian(TARGET, POSE)[0])
    np.testing.assert_allclose(jac, _numerical(lambda t, p: user_frame_jacobian(t, p)[0], TARGET, POSE), atol=1e-8)


def test_target_to_the_left_has_a_positive_bearing_and_negative_x() -> None:
    facing_y = gtsam.Pose2(0.0, 0.0, math.pi / 2)
    _, bearing, _ = distance_bearing_jacobian(np.array([-1.0, 2.0]), facing_y)
    p_user, _ = user_frame_jacobian(np.array([-1.0, 2.0]), facing_y)
    assert bearing > 0 and p_user[0] < 0
