"""The vectorised look factor against the per-look GTSAM factors it replaced, and its Jacobian."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import O, T, U
from scipy.stats import chi2

from fg_rfid.dense_lm import ValueReader
from fg_rfid.factors import PhaseReads, make_phase_factor
from fg_rfid.known_trajectory.looks import group_looks, usable_reads
from fg_rfid.known_trajectory.options import RobustKernel
from fg_rfid.known_trajectory.residuals import LookFactor, robust_scale, robust_weight
from tests.known_trajectory.simulated import straight_pass

KERNELS = {RobustKernel.HUBER: gtsam.noiseModel.mEstimator.Huber, RobustKernel.CAUCHY: gtsam.noiseModel.mEstimator.Cauchy}


def _looks(noise_rad: float = 0.6):
    """A pass read every 1 cm with a noise that pushes many looks beyond the robust threshold."""
    reads, poses = straight_pass(5, np.array([2.0, -1.0]), boresight_rad=-np.pi / 2, step_m=0.01, noise_rad=noise_rad)
    r, track = usable_reads(reads, poses)
    return group_looks(r, track, np.pi, knot_spacing_m=0.05)


def _values(dim: int, offsets: np.ndarray, states: np.ndarray | None) -> gtsam.Values:
    values = gtsam.Values()
    values.insert(T(0), gtsam.Point3(2.03, -0.98, 0.9) if dim == 3 else gtsam.Point2(2.03, -0.98))
    values.insert(O(0), offsets)
    if states is not None:
        values.insert(U(0), states)
    return values


@pytest.mark.parametrize("kernel", [RobustKernel.HUBER, RobustKernel.CAUCHY])
@pytest.mark.parametrize("dim", [2, 3])
def test_the_robust_cost_is_the_per_look_gtsam_factors(kernel: RobustKernel, dim: int) -> None:
    looks = _looks()
    rng = np.random.default_rng(1)
    sigma = rng.uniform(0.05, 0.2, looks.n_cells)
    cells_per_look = np.bincount(looks.cell_look)
    threshold = np.sqrt(chi2.ppf(0.95, cells_per_look))
    multipath = 0.3
    factor = LookFactor(looks, T(0), O(0), U(0), dim, multipath, sigma, threshold, kernel)
    offsets, states = np.array([1.1]), rng.normal(0.0, 1.0, looks.n_looks)
    values = _values(dim, offsets, states)
    r, _ = factor.evaluate(ValueReader(values), False)
    # The same looks as one GTSAM factor each, with GTSAM's robust noise model.
    graph = gtsam.NonlinearFactorGraph()
    start = looks.look_start
    for j in range(looks.n_looks):
        idx = np.flatnonzero((looks.read_cell >= start[j]) & (looks.read_cell < start[j + 1]))
        reads = PhaseReads(looks.read_phase[idx], looks.read_wavenumber[idx], looks.read_antenna_xyz[idx], looks.tag_z_m)
        noise = gtsam.noiseModel.Robust.Create(
            KERNELS[kernel].Create(float(threshold[j])), gtsam.noiseModel.Diagonal.Sigmas(sigma[start[j] : start[j + 1]])
        )
        graph.add(make_phase_factor(T(0), [O(0), U(j)], reads, noise, [1.0, multipath], dim, cell=looks.read_cell[idx] - start[j]))
    scalar = gtsam.Values()
    scalar.insert(T(0), values.atPoint3(T(0)) if dim == 3 else values.atPoint2(T(0)))
    scalar.insert(O(0), float(offsets[0]))
    for j in range(looks.n_looks):
        scalar.insert(U(j), float(states[j]))
    weights = factor.look_weights(ValueReader(values))
    assert np.count_nonzero(weights < 1.0) > 3  # the robust kernel is at work
    np.testing.assert_allclose(0.5 * r @ r, graph.error(scalar), rtol=1e-9)


@pytest.mark.parametrize("kernel", [RobustKernel.HUBER, RobustKernel.CAUCHY, RobustKernel.NONE])
def test_the_jacobian_is_the_derivative(kernel: RobustKernel) -> None:
    looks = _looks()
    dim = 3
    sigma = np.full(looks.n_cells, 0.1)
    threshold = np.sqrt(chi2.ppf(0.95, np.bincount(looks.cell_look)))
    factor = LookFactor(looks, T(0), O(0), U(0), dim, 0.2, sigma, threshold, kernel)
    rng = np.random.default_rng(2)
    offsets, states = np.array([1.0]), rng.normal(0.0, 1.0, looks.n_looks)
    point = np.array([2.03, -0.98, 0.9])

    def residual(x: np.ndarray) -> np.ndarray:
        values = gtsam.Values()
        values.insert(T(0), gtsam.Point3(*x[:3]))
        values.insert(O(0), x[3:4])
        values.insert(U(0), x[4:])
        return factor.evaluate(ValueReader(values), False)[0]

    x0 = np.concatenate([point, offsets, states])
    _, jac = factor.evaluate(ValueReader(_values(dim, offsets, states)), True)
    h = 1e-6
    numeric = np.column_stack([(residual(x0 + h * e) - residual(x0 - h * e)) / (2 * h) for e in np.eye(x0.size)])
    np.testing.assert_allclose(jac, numeric, atol=1e-5 * np.abs(numeric).max())


def test_robust_scale_and_weight() -> None:
    x = np.array([0.5, 1.0, 3.0, 10.0])
    c = np.full(4, 2.0)
    s, ds = robust_scale(x, c, RobustKernel.HUBER)
    # 0.5 (s x)^2 is Huber's loss: quadratic inside the threshold, linear beyond.
    np.testing.assert_allclose(0.5 * (s * x) ** 2, np.where(x <= c, 0.5 * x**2, c * x - 0.5 * c**2))
    np.testing.assert_allclose(ds[:2], 0.0)
    h = 1e-7
    np.testing.assert_allclose(ds, (robust_scale(x + h, c, RobustKernel.HUBER)[0] - s) / h, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(robust_weight(x, c, RobustKernel.HUBER), [1.0, 1.0, 2.0 / 3.0, 0.2])
    np.testing.assert_allclose(robust_weight(x, c, RobustKernel.CAUCHY), 1.0 / (1.0 + (x / c) ** 2))


@pytest.mark.parametrize("kernel", [RobustKernel.HUBER, RobustKernel.CAUCHY])
def test_a_look_fitted_exactly_keeps_a_finite_jacobian(kernel: RobustKernel) -> None:
    # A look of one cell is fitted exactly by its multipath state: its norm is 0.
    s, ds = robust_scale(np.array([0.0, 1e-200, 1e-3]), np.full(3, 2.0), kernel)
    np.testing.assert_allclose(s, 1.0, atol=1e-6)
    assert np.all(np.isfinite(ds))
    looks = _looks()
    factor = LookFactor(looks, T(0), O(0), U(0), 2, 0.3, np.full(looks.n_cells, 0.1),
                        np.sqrt(chi2.ppf(0.95, np.bincount(looks.cell_look))), kernel)
    values = _values(2, np.array([1.0]), np.zeros(looks.n_looks))
    r, _ = factor.cell_residuals(ValueReader(values))
    # Put look 0's states where its residual vanishes (one cell: the state absorbs it).
    assert looks.look_start[1] == 1  # one channel: one cell per look
    states = np.zeros(looks.n_looks)
    states[0] = float(r[0]) / 0.3
    values = _values(2, np.array([1.0]), states)
    out, jac = factor.evaluate(ValueReader(values), True)
    assert abs(out[0]) < 1e-9
    assert np.all(np.isfinite(out)) and jac is not None and np.all(np.isfinite(jac))
