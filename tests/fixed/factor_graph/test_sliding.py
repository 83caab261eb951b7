"""SlidingWindow: the native fixed-lag smoother against GTSAM's batch solution."""

import gtsam
import numpy as np
import pytest

from fg_rfid import _kernels
from fg_rfid.errors import EstimationError
from fg_rfid.factors import IntervalFactor
from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver, track_factor_graph, tracker_over
from fg_rfid.fixed.factor_graph.sliding import IndeterminateSystem, SlidingWindow
from fg_rfid.fixed.factor_graph.track_factors import offset_key, position_key, velocity_key
from fg_rfid.fixed.inputs import open_fixed

DT = 0.1


def _chain(n, seed):
    """A linear-Gaussian track of ``n`` states: a prior on the first, white-noise-acceleration
    motion factors, noisy position priors on every state (what the reads would say) and, off the
    motion model, a run offset with a prior of its own, stamped at state 3: factors by the
    state they end at."""
    rng = np.random.default_rng(seed)
    q = np.full(2, 0.5)
    steps = []
    for k in range(n):
        factors = []
        if k == 0:
            factors += [gtsam.PriorFactorPoint2(position_key(1, 0), np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, 1.0)),
                        gtsam.PriorFactorVector(velocity_key(1, 0), np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, 1.0))]
        else:
            factors.append(gtsam.WnoaMotionFactorPoint2(
                gtsam.StateData(position_key(1, k - 1), velocity_key(1, k - 1), (k - 1) * DT),
                gtsam.StateData(position_key(1, k), velocity_key(1, k), k * DT), q))
        factors.append(gtsam.PriorFactorPoint2(position_key(1, k), rng.normal(0.1 * k, 0.05, 2),
                                               gtsam.noiseModel.Isotropic.Sigma(2, 0.05)))
        if k == 3:
            factors.append(gtsam.PriorFactorDouble(offset_key(7), 0.3, gtsam.noiseModel.Isotropic.Sigma(1, 0.2)))
        steps.append(factors)
    return steps


def test_marginalisation_is_exact_on_a_linear_track():
    """On a linear-Gaussian problem the Schur complement loses nothing: the states still in
    the window, and their marginal covariances, are the batch solution's over every state."""
    n = 60
    steps = _chain(n, 3)
    window = SlidingWindow(2, lag_s=1.0)
    graph, initial = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for k, factors in enumerate(steps):
        values = gtsam.Values()
        values.insert(position_key(1, k), np.zeros(2))
        values.insert(velocity_key(1, k), np.zeros(2))
        stamps = {position_key(1, k): k * DT, velocity_key(1, k): k * DT}
        if k == 3:
            values.insert(offset_key(7), 0.0)
            stamps[offset_key(7)] = k * DT
        window.update(factors, values, stamps)
        for factor in factors:
            graph.add(factor)
        initial.insert(values)
    batch = gtsam.GaussNewtonOptimizer(graph, initial).optimize()
    marginals = gtsam.Marginals(graph, batch)
    # the window keeps about a lag's states (plus the batch it marginalises at once) and lets
    # the offset of state 3 go with it
    assert 10 <= window.size / 2 <= 17
    assert offset_key(7) not in window and position_key(1, 0) not in window
    for k in range(n - 10, n):
        np.testing.assert_allclose(window.value(position_key(1, k)), batch.atPoint2(position_key(1, k)), atol=1e-9)
        np.testing.assert_allclose(window.value(velocity_key(1, k)), batch.atVector(velocity_key(1, k)), atol=1e-9)
        np.testing.assert_allclose(window.marginal(position_key(1, k)),
                                   marginals.marginalCovariance(position_key(1, k)), rtol=1e-6, atol=1e-12)


def _arrow_system(seed, n_band=40, m=5, width=6):
    """A positive definite arrow matrix, shuffled: a band of ``width`` whose envelope widens at
    one row (a marginal coupling several states), and a border whose columns start at
    different band rows (runs' offsets), one column coupling with no band row at all."""
    rng = np.random.default_rng(seed)
    n = n_band + m
    first = np.maximum(np.arange(n_band) - width + 1, 0)
    first[25:] = np.minimum(first[25:], 12)
    a = np.zeros((n, n))
    for i in range(n_band):
        a[i, first[i] : i + 1] = rng.normal(size=i + 1 - first[i])
    starts = [0, 10, 30, n_band, 38][:m]
    for c, begin in enumerate(starts):
        a[begin:n_band, n_band + c] = rng.normal(size=n_band - begin)
    dense = a @ a.T  # not yet in the arrow's pattern: keep only the pattern
    mask = np.zeros((n, n), dtype=bool)
    for i in range(n_band):
        mask[i, first[i] : i + 1] = True
    for c, begin in enumerate(starts):
        mask[begin:n_band, n_band + c] = True
    mask[n_band:, n_band:] = True
    mask |= mask.T
    pattern = np.where(mask, dense, 0.0) + n * np.eye(n)  # diagonally dominant: positive definite
    order = rng.permutation(n)
    shuffled = np.empty_like(pattern)
    shuffled[np.ix_(order, order)] = pattern
    return shuffled, order, n_band, first


@pytest.mark.parametrize("seed", [0, 1])
def test_the_arrow_factorisation_solves_like_a_dense_one(seed):
    """``arrow_factor`` / ``arrow_solve`` on a band with a border, split into two addends as the
    window splits its normal equations, against numpy's dense solve; the second addend comes
    back zero where it was read (it is the window's scratch matrix)."""
    hessian, order, n_band, first = _arrow_system(seed)
    rng = np.random.default_rng(seed + 10)
    rows = np.where(hessian != 0.0, rng.uniform(0.0, 1.0, hessian.shape), 0.0)
    rows = 0.5 * (rows + rows.T)
    fixed = hessian - rows
    *factors, ok = _kernels.arrow_factor(fixed, rows, order, n_band, first)
    assert ok
    np.testing.assert_array_equal(rows, 0.0)
    rhs = rng.normal(size=(hessian.shape[0], 3))
    np.testing.assert_allclose(_kernels.arrow_solve(*factors, order, rhs), np.linalg.solve(hessian, rhs),
                               rtol=1e-9, atol=1e-12)
    indefinite = hessian.copy()
    indefinite[order[n_band + 1], order[n_band + 1]] = -1.0
    assert not _kernels.arrow_factor(indefinite, np.zeros_like(hessian), order, n_band, first)[-1]


def test_an_unconstrained_variable_is_an_indeterminate_system():
    window = SlidingWindow(2, lag_s=1.0)
    values = gtsam.Values()
    values.insert(position_key(1, 0), np.zeros(2))
    values.insert(velocity_key(1, 0), np.zeros(2))
    prior = gtsam.PriorFactorPoint2(position_key(1, 0), np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, 1.0))
    with pytest.raises(IndeterminateSystem):
        window.update([prior], values, {position_key(1, 0): 0.0, velocity_key(1, 0): 0.0})


def test_native_and_isam2_backends_track_alike(straight):
    path, sim = straight
    model = ExactHyperbolaSolver(sim.truth.geometry)
    tracks = {}
    for backend in ("native", "isam2"):
        result = track_factor_graph(open_fixed(path, None, model), backend=backend)
        t, xy = result.as_arrays()
        tracks[backend] = (t, xy, np.linalg.norm(xy - sim.truth.position_at(t)[:, :2], axis=1))
    (t_n, xy_n, e_n), (t_i, xy_i, e_i) = tracks["native"], tracks["isam2"]
    np.testing.assert_array_equal(t_n, t_i)
    assert e_n.mean() < 0.03 and e_n.mean() < 1.2 * e_i.mean() + 0.002
    assert np.abs(xy_n - xy_i).max() < 0.05


def test_the_backend_is_checked(straight):
    path, sim = straight
    with pytest.raises(EstimationError, match="backend"):
        track_factor_graph(open_fixed(path, None, ExactHyperbolaSolver(sim.truth.geometry)), backend="ceres")


def test_the_window_converges_to_the_batch_optimum_of_a_recordings_factors(straight, monkeypatch):
    """The tracker's own factors of a recording (phase rows, dwell velocities, pair links, motion
    factors, priors), in a window longer than the recording (nothing leaves it): iterated, the
    window stops where GTSAM's Gauss-Newton over the same graph (the interval factors as
    ``CustomFactor``s) stops, so its rows and its quadratic are that graph's."""
    path, sim = straight
    fed = []
    update = SlidingWindow.update

    def recording_update(self, factors, values, stamps):
        fed.append((list(factors), gtsam.Values(values)))
        return update(self, factors, values, stamps)

    monkeypatch.setattr(SlidingWindow, "update", recording_update)
    tracker = tracker_over(open_fixed(path, None, ExactHyperbolaSolver(sim.truth.geometry)), backend="native",
                           lag_s=60.0)
    window = tracker.smoother._solver
    for _ in range(5):
        window.iterate()
    graph, estimate = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for factors, _ in fed:
        for factor in factors:
            graph.add(factor.custom_factor() if isinstance(factor, IntervalFactor) else factor)
    for key in window.column:
        value = window.value(key)
        if chr(gtsam.Symbol(key).chr()) == "c":
            estimate.insert(key, float(value[0]))
        elif chr(gtsam.Symbol(key).chr()) == "v":
            estimate.insert(key, value)
        else:
            estimate.insert(key, gtsam.Point2(value))
    assert graph.size() > 100 and window.size == estimate.size()
    params = gtsam.GaussNewtonParams()
    params.setMaxIterations(20)
    params.setRelativeErrorTol(1e-12)
    optimum = gtsam.GaussNewtonOptimizer(graph, estimate, params).optimize()
    assert graph.error(optimum) <= graph.error(estimate) + 1e-9
    for key in window.column:
        kind = chr(gtsam.Symbol(key).chr())
        there = (np.array([optimum.atDouble(key)]) if kind == "c" else
                 optimum.atVector(key) if kind == "v" else optimum.atPoint2(key))
        np.testing.assert_allclose(window.value(key), there, atol=1e-6)
