"""fg_rfid.factors.static_phase: phase residuals of a static tag, against numerical derivatives."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import M, O, T
from gtsam.utils.numerical_derivative import numericalDerivative21, numericalDerivative22

from fg_rfid.factors import (
    PhaseReads,
    cell_phase_residual,
    make_phase_factor,
    phase_residual,
)
from fg_rfid.signal import wavelength_m
from tests.factors.numerical import numeric_vector


def _reads(rng: np.random.Generator, n: int = 12, tag_z_m: float = 0.0) -> PhaseReads:
    antenna = np.column_stack([np.linspace(0.0, 1.0, n), rng.normal(0, 0.05, n), rng.normal(0, 0.02, n)])
    k = 4 * np.pi / wavelength_m(rng.choice([920.625e6, 922.125e6, 924.125e6], n))
    return PhaseReads(rng.uniform(0, 2 * np.pi, n), k, antenna, tag_z_m=tag_z_m)


def _away_from_seam(r: np.ndarray) -> None:
    # The wrapped residual jumps by 2 pi at +-pi; differences across the seam are meaningless.
    assert np.all(np.abs(np.abs(r) - np.pi) > 1e-3), "test point lies on the wrap seam; pick another seed"


@pytest.mark.parametrize("dim", [2, 3])
def test_phase_residual_jacobians(dim: int) -> None:
    rng = np.random.default_rng(3 + dim)
    reads = _reads(rng, tag_z_m=0.3)
    tag = np.array([0.4, 0.7, 0.2][:dim])
    terms = [0.3, -1.1]
    coeffs = [1.0, rng.uniform(0.5, 2.0, len(reads))]
    r, jac = phase_residual(tag, terms, coeffs, reads)
    _away_from_seam(r)
    assert r.shape == (len(reads),)
    assert jac[0].shape == (len(reads), dim)
    assert all(j.shape == (len(reads), 1) for j in jac[1:])
    np.testing.assert_allclose(jac[0], numeric_vector(lambda p: phase_residual(p, terms, coeffs, reads)[0], tag), atol=1e-5)
    for k in range(len(terms)):
        def f(t: np.ndarray, k: int = k) -> np.ndarray:
            changed = list(terms)
            changed[k] = float(t[0])
            return phase_residual(tag, changed, coeffs, reads)[0]

        np.testing.assert_allclose(jac[1 + k], numeric_vector(f, np.array([terms[k]])), atol=1e-6)


def test_phase_residual_is_wrapped_and_zero_on_the_model() -> None:
    rng = np.random.default_rng(1)
    reads = _reads(rng)
    tag = np.array([0.3, 0.5])
    d = np.linalg.norm(np.array([0.3, 0.5, 0.0]) - reads.antenna_xyz, axis=1)
    exact = PhaseReads(np.mod(reads.wavenumber_rad_m * d + 0.7, 2 * np.pi), reads.wavenumber_rad_m, reads.antenna_xyz)
    r, _ = phase_residual(tag, [0.7], [1.0], exact)
    np.testing.assert_allclose(r, 0.0, atol=1e-9)
    r_far, _ = phase_residual(tag, [0.7 + 40.0], [1.0], exact)
    assert np.all((r_far >= -np.pi) & (r_far < np.pi))


@pytest.mark.parametrize("dim", [2, 3])
def test_cell_phase_residual_jacobians(dim: int) -> None:
    rng = np.random.default_rng(20 + dim)
    reads = _reads(rng, n=15, tag_z_m=0.1)
    cell = np.repeat(np.arange(5), 3)
    tag = np.array([0.35, 0.8, -0.1][:dim])
    # Reads of a cell scatter around one value, some of them across the wrap seam.
    d = np.linalg.norm(np.append(tag, 0.1)[:3] - reads.antenna_xyz, axis=1)
    base = reads.wavenumber_rad_m * d + np.repeat(rng.uniform(-np.pi, np.pi, 5), 3)
    near_seam = PhaseReads(base + np.pi + rng.normal(0, 0.2, 15), reads.wavenumber_rad_m, reads.antenna_xyz, 0.1)
    terms, coeffs = [0.2, 0.5], [1.0, (cell % 2).astype(float)]
    r, jac = cell_phase_residual(tag, terms, coeffs, near_seam, cell)
    _away_from_seam(r)
    assert r.shape == (5,) and jac[0].shape == (5, dim) and jac[1].shape == (5, 1)
    f = lambda p: cell_phase_residual(p, terms, coeffs, near_seam, cell)[0]  # noqa: E731
    np.testing.assert_allclose(jac[0], numeric_vector(f, tag), atol=1e-5)
    for k in range(2):
        def g(t: np.ndarray, k: int = k) -> np.ndarray:
            changed = list(terms)
            changed[k] = float(t[0])
            return cell_phase_residual(tag, changed, coeffs, near_seam, cell)[0]

        np.testing.assert_allclose(jac[1 + k], numeric_vector(g, np.array([terms[k]])), atol=1e-6)
    # The circular mean is not fooled by the seam: the plain mean of wrapped residuals would be.
    single, _ = phase_residual(tag, terms, coeffs, near_seam)
    spread = np.array([np.ptp(single[cell == c]) for c in range(5)])
    assert np.all(np.abs(r) <= np.pi) and np.any(spread > np.pi)


def test_cell_phase_factor_matches_cell_residual() -> None:
    rng = np.random.default_rng(30)
    reads = _reads(rng, n=9)
    cell = np.array([0, 0, 1, 1, 1, 2, 2, 2, 2])
    factor = make_phase_factor(T(0), [O(0)], reads, gtsam.noiseModel.Unit.Create(3), tag_dim=2, cell=cell)
    values = gtsam.Values()
    values.insert(T(0), np.array([0.5, 0.6]))
    values.insert(O(0), 0.1)
    r, jac = cell_phase_residual(np.array([0.5, 0.6]), [0.1], [1.0], reads, cell)
    np.testing.assert_allclose(factor.unwhitenedError(values), r, atol=1e-12)
    A, _ = factor.linearize(values).jacobian()
    np.testing.assert_allclose(A, np.hstack(jac), atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_phase_factor_matches_residual_and_gtsam_numerical_derivative(dim: int) -> None:
    rng = np.random.default_rng(10 + dim)
    reads = _reads(rng, n=8, tag_z_m=-0.1)
    tag = np.array([0.6, 0.45, 0.15][:dim])
    coeffs = [1.0, 0.8]
    factor = make_phase_factor(T(0), [O(0), M(0)], reads, gtsam.noiseModel.Unit.Create(len(reads)), coeffs, tag_dim=dim)
    values = gtsam.Values()
    values.insert(T(0), tag)
    values.insert(O(0), 0.4)
    values.insert(M(0), -0.2)
    r, jac = phase_residual(tag, [0.4, -0.2], coeffs, reads)
    _away_from_seam(r)
    np.testing.assert_allclose(factor.unwhitenedError(values), r, atol=1e-12)
    linear = factor.linearize(values)
    A, b = linear.jacobian()
    np.testing.assert_allclose(A, np.hstack(jac), atol=1e-12)
    np.testing.assert_allclose(b, -r, atol=1e-12)

    point = gtsam.Point2 if dim == 2 else gtsam.Point3

    def h(p: np.ndarray, offset: float) -> np.ndarray:
        # GTSAM perturbs a double as a 1-vector.
        return phase_residual(p, [float(np.ravel(offset)[0]), -0.2], coeffs, reads)[0]

    np.testing.assert_allclose(numericalDerivative21(h, point(*tag), 0.4), jac[0], atol=1e-5)
    np.testing.assert_allclose(numericalDerivative22(h, point(*tag), 0.4), jac[1], atol=1e-6)
