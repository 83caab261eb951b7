"""nn_init.ambiguity: where a geometry's phase differences do not fix the position (twins)."""

from __future__ import annotations

import numpy as np

from fg_rfid.geometry import Area, Geometry
from nn_init.ambiguity import find_twins
from tests.geometries import WIDE_3D, random_points


def test_twins_are_found_where_both_pairs_are_mirror_symmetric():
    # Both pair axes are the line x = 0.5, so (x, y) and (1 - x, y) always share both inputs.
    mirrored = Geometry(
        {1: (0.5, -0.3, 1.0), 2: (0.5, -0.15, 1.0), 3: (0.5, 1.15, 1.0), 4: (0.5, 1.3, 1.0)},
        ((1, 2), (3, 4)),
        Area(0.0, 1.0, 0.0, 1.0),
        tag_height_m=1.0,
    )
    report = find_twins(mirrored, step_m=0.1)
    assert report.fraction > 0.7
    assert np.allclose(report.twins_m[:, 0], 1.0 - report.points_m[:, 0], atol=1e-4)
    back = mirrored.phase_differences(report.twins_m[:, 0], report.twins_m[:, 1])
    assert np.allclose(back, mirrored.phase_differences(report.points_m[:, 0], report.points_m[:, 1]), atol=1e-5)
    assert find_twins(WIDE_3D, step_m=0.1).fraction == 0.0


def test_twin_search_jacobian_matches_numerical_derivatives():
    from nn_init.ambiguity import _residual_and_jacobian

    q = random_points(WIDE_3D, 30, seed=9)
    residual, jacobian = _residual_and_jacobian(WIDE_3D, q, np.zeros((30, 2)))
    assert np.allclose(residual, WIDE_3D.phase_differences(q[:, 0], q[:, 1]), atol=1e-12)
    h = 1e-6
    for axis in range(2):
        step = np.zeros(2)
        step[axis] = h
        plus, minus = q + step, q - step
        numerical = (WIDE_3D.phase_differences(plus[:, 0], plus[:, 1]) - WIDE_3D.phase_differences(minus[:, 0], minus[:, 1])) / (2 * h)
        assert np.allclose(jacobian[:, :, axis], numerical, atol=1e-5)
