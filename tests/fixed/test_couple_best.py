"""The pruned couple misfit (``_kernels.couple_best``) finds the minima of the full sums."""

import numpy as np
import pytest

from fg_rfid import _kernels


def _full(grid, velocities, plane_z, t_a, t_b, a_xyz, b_xyz, kappa, measured, harmonic):
    """Every (grid point, velocity) misfit, summed whole in numpy."""
    pos_a = grid[:, None, None, :] + velocities[None, :, None, :] * t_a[None, None, :, None]
    pos_b = grid[:, None, None, :] + velocities[None, :, None, :] * t_b[None, None, :, None]
    d_a = np.sqrt(np.sum((pos_a - a_xyz[:, :2]) ** 2, axis=-1) + (plane_z - a_xyz[:, 2]) ** 2)
    d_b = np.sqrt(np.sum((pos_b - b_xyz[:, :2]) ** 2, axis=-1) + (plane_z - b_xyz[:, 2]) ** 2)
    return np.sum(1.0 - np.cos(harmonic * (measured - kappa * (d_a - d_b))), axis=-1)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_pruned_minima_are_the_full_minima(seed):
    rng = np.random.default_rng(seed)
    n = 20
    grid = np.stack(np.meshgrid(np.arange(0, 4, 0.2), np.arange(0, 3, 0.2)), axis=-1).reshape(-1, 2)
    steps = np.arange(-1.5, 1.51, 0.25)
    velocities = np.stack(np.meshgrid(steps, steps), axis=-1).reshape(-1, 2)
    t_a, t_b = rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n)
    a_xyz = np.column_stack([rng.uniform(-1, 5, n), np.full(n, -0.1), np.full(n, 1.5)])
    b_xyz = a_xyz + np.array([0.4, 0.0, 0.0])
    kappa = np.full(n, 4 * np.pi / 0.346)
    # couples of a walk from (1.3, 1.1) at (0.5, -0.25) m/s, with phase noise
    true = np.array([1.3, 1.1]) + np.outer(t_a, [0.5, -0.25]), np.array([1.3, 1.1]) + np.outer(t_b, [0.5, -0.25])
    d_a = np.sqrt(np.sum((true[0] - a_xyz[:, :2]) ** 2, axis=1) + (1.0 - a_xyz[:, 2]) ** 2)
    d_b = np.sqrt(np.sum((true[1] - b_xyz[:, :2]) ** 2, axis=1) + (1.0 - b_xyz[:, 2]) ** 2)
    measured = kappa * (d_a - d_b) + rng.normal(0, 0.2, n)
    args = (grid, velocities, 1.0, t_a, t_b, a_xyz, b_xyz, kappa, measured, 1.0)
    full = _full(*args)
    lattice = np.arange(grid.shape[0]).reshape(15, 20)[::6, ::6].ravel()  # 1.2 m apart
    unpruned_v, unpruned = _kernels.couple_best(*args, lattice[:0], 6)  # too few witnesses: no bound
    np.testing.assert_array_equal(unpruned_v, np.argmin(full, axis=1))
    np.testing.assert_allclose(unpruned, full.min(axis=1), rtol=1e-12, atol=1e-12)
    best_v, cost = _kernels.couple_best(*args, lattice, 6)
    # the same seeds as the full sums: the 6 best points at least 0.5 m apart, and their velocities
    kept = _seeds(grid, cost)
    assert kept == _seeds(grid, full.min(axis=1))
    np.testing.assert_array_equal(best_v[kept], np.argmin(full, axis=1)[kept])
    exact = cost <= cost[kept].max()
    np.testing.assert_allclose(cost[exact], full.min(axis=1)[exact], rtol=1e-12, atol=1e-12)
    assert np.all(cost[~exact] <= full.min(axis=1)[~exact] + 1e-9) and exact.sum() < grid.shape[0]
    g = kept[0]
    assert np.hypot(*(grid[g] - [1.3, 1.1])) < 0.3 and np.allclose(velocities[best_v[g]], [0.5, -0.25])


def _seeds(grid, point_cost, keep=6, separation=0.5):
    """The grid points ``couple_hypotheses`` keeps: best first, each ``separation`` from the others."""
    kept = []
    for g in np.argsort(point_cost, kind="stable").tolist():
        if all(np.hypot(*(grid[g] - grid[k])) >= separation for k in kept):
            kept.append(g)
            if len(kept) == keep:
                break
    return kept
