"""fg_rfid.factors.arc_priors: the handheld graph's range, RSSI and bounds priors, against numerical derivatives.

Pose2 derivatives are taken in GTSAM's local tangent space (``pose.retract(xi)``), the
convention the residuals document; vectors by central differences.
"""

from __future__ import annotations

import numpy as np
import pytest

from fg_rfid.factors import (
    bounds_residual,
    log_range_residual,
    rssi_range_residual,
)
from tests.factors.numerical import numeric_pose, numeric_vector


@pytest.mark.parametrize("seed", range(4))
def test_log_range_rssi_and_bounds_jacobians(seed: int) -> None:
    rng = np.random.default_rng(seed)
    target = rng.normal(0, 3, 2)
    centre = rng.normal(0, 1, 2)
    _, jac = log_range_residual(target, centre, 4.0, 0.4)
    np.testing.assert_allclose(jac, numeric_vector(lambda t: log_range_residual(t, centre, 4.0, 0.4)[0], target), atol=1e-6)

    pose = np.array([*rng.normal(0, 1, 2), rng.uniform(-3, 3)])
    radius, level = rng.uniform(0.3, 0.6), rng.normal(-40, 5)
    target = pose[:2] + rng.uniform(1.5, 6.0) * np.array([np.cos(seed), np.sin(seed)])

    def rssi(p=pose, a=radius, t=target, p0=level):
        return rssi_range_residual(p, a, t, p0, -62.0, 2.0)[0]

    for tag in (target, np.append(target, rng.uniform(0.0, 1.0))):
        _, blocks = rssi_range_residual(pose, radius, tag, level, -62.0, 2.0)
        np.testing.assert_allclose(blocks[0], numeric_pose(lambda p: rssi(p=p, t=tag), pose), atol=1e-6)
        np.testing.assert_allclose(blocks[1], numeric_vector(lambda x: rssi(a=x[0], t=tag), np.array([radius])), atol=1e-6)
        np.testing.assert_allclose(blocks[2], numeric_vector(lambda x: rssi(t=x), tag), atol=1e-6)
        np.testing.assert_allclose(blocks[3], numeric_vector(lambda x: rssi(p0=x[0], t=tag), np.array([level])), atol=1e-6)

    for value in (0.1, 0.45, 0.95):
        _, jac = bounds_residual(value, 0.25, 0.8, 0.02)
        numeric = numeric_vector(lambda x: bounds_residual(float(x[0]), 0.25, 0.8, 0.02)[0], np.array([value]))
        np.testing.assert_allclose(jac, numeric, atol=1e-6)
