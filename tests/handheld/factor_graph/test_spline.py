"""The cubic B-spline of the wobble and heading error (fg_rfid.handheld.factor_graph.spline)."""

from __future__ import annotations

import numpy as np
import pytest

from fg_rfid.handheld.factor_graph.spline import BSPLINE_MEAN_SQUARE, cubic_bspline_basis


def test_basis_is_a_partition_of_unity_with_four_live_knots() -> None:
    t = np.linspace(0.0, 2.0, 201)
    basis = cubic_bspline_basis(t, 2.0, 0.3)
    assert basis.shape == (t.size, 7 + 3)  # ceil(2.0 / 0.3) = 7 intervals
    np.testing.assert_allclose(basis.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(basis >= 0.0) and np.all(np.count_nonzero(basis > 1e-12, axis=1) <= 4)


def test_mean_square_gives_iid_coefficients_the_intended_variance() -> None:
    rng = np.random.default_rng(0)
    basis = cubic_bspline_basis(np.linspace(0.0, 10.0, 2001), 10.0, 1.0)
    coefficients = rng.normal(0.0, 1.0 / np.sqrt(BSPLINE_MEAN_SQUARE), (4000, basis.shape[1]))
    assert np.mean((coefficients @ basis.T) ** 2) == pytest.approx(1.0, rel=0.03)
