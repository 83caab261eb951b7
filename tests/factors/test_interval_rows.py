"""fg_rfid.factors.interval_rows: every row of an interval as one factor, and many factors stacked."""

import gtsam
import numpy as np
import pytest

from fg_rfid.factors import (
    IntervalFactor,
    IntervalRows,
    StackedIntervals,
    interval_phase_residual,
    interval_rows_residual,
    pair_link_residual,
    radial_velocity_residual,
)
from tests.factors.numerical import gtsam_numerical

TOL = 1e-6


def _interval_factor(reads, dim, loss, seed=0):
    """A factor with reads, two dwells and a link, its keys, its variables (stacked) and the
    rows' standard deviations."""
    r = reads
    rng = np.random.default_rng(seed)
    m = r["offsets"].size
    rows = IntervalRows.build(dim, r["alpha"], r["antenna_xyz"], 1.0, r["kappa"], r["phase"], r["index"], m,
                              rng.uniform(0.0, 1.0, 2), r["antenna_xyz"][:2] + 0.1, rng.normal(size=2),
                              np.array([0]), np.array([2]), np.array([0.4]))
    sigma = np.r_[np.full(r["alpha"].size, 0.15), [0.02, 0.03], [0.05]]
    keys = list(range(100, 104 + m))
    x = np.r_[rng.uniform(0.5, 3.0, 2 * dim), rng.normal(size=2 * dim), r["offsets"]]
    return IntervalFactor(rows, keys, sigma, loss, 2.5), x, sigma


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed, wrap", [(0, 2 * np.pi), (1, 2 * np.pi), (2, np.pi)])
def test_interval_rows_stack_the_three_residuals(reads, dim, seed, wrap):
    """The compiled rows (``fg_rfid._kernels.interval_rows``) against the numpy residuals, on
    random states and offsets of several wraps (every read and link crosses the wrap somewhere)."""
    r = reads
    rng = np.random.default_rng(20 + dim + 10 * seed)
    p_a, p_b, v_a, v_b = rng.uniform(0.5, 3.0, dim), rng.uniform(0.5, 3.0, dim), rng.normal(size=dim), rng.normal(size=dim)
    b_alpha, b_xyz, rate = rng.uniform(-0.2, 1.0, 2), r["antenna_xyz"][:2] + 0.1, rng.normal(size=2)
    link_a, link_b, target = np.array([0, 2, 1]), np.array([1, 0, 1]), rng.uniform(-10.0, 10.0, 3)
    offsets = rng.uniform(-20.0, 20.0, r["offsets"].size)
    m = offsets.size
    rows = IntervalRows.build(dim, r["alpha"], r["antenna_xyz"], 1.0, r["kappa"], r["phase"], r["index"], m,
                              b_alpha, b_xyz, rate, link_a, link_b, target, wrap)
    value, (j_pa, j_pb, j_va, j_vb, j_off) = interval_rows_residual(rows, p_a, p_b, offsets, v_a, v_b)
    phase, (ph_a, ph_b, ph_off) = interval_phase_residual(p_a, p_b, offsets, r["alpha"], r["antenna_xyz"], 1.0,
                                                          r["kappa"], r["phase"], r["index"], wrap)
    radial, (ra_a, ra_b, ra_va, ra_vb) = radial_velocity_residual(p_a, p_b, v_a, v_b, b_alpha, b_xyz, 1.0, rate)
    link, (li_off,) = pair_link_residual(offsets, link_a, link_b, target, wrap)
    none = np.zeros((link.size, dim))
    assert np.allclose(value, np.r_[phase, radial, link], atol=1e-12)
    assert np.allclose(j_pa, np.r_[ph_a, ra_a, none]) and np.allclose(j_pb, np.r_[ph_b, ra_b, none])
    assert np.allclose(j_va, np.r_[0 * ph_a, ra_va, none]) and np.allclose(j_vb, np.r_[0 * ph_b, ra_vb, none])
    assert np.allclose(j_off, np.r_[ph_off, np.zeros((radial.size, m)), li_off])
    alone, nothing = interval_rows_residual(rows, p_a, p_b, offsets, v_a, v_b, jacobians=False)
    assert nothing is None and np.array_equal(alone, value)
    # an interval without dwells has no velocity Jacobians
    plain = IntervalRows.build(dim, r["alpha"], r["antenna_xyz"], 1.0, r["kappa"], r["phase"], r["index"], m,
                               np.zeros(0), np.zeros((0, 3)), np.zeros(0), link_a, link_b, target, wrap)
    value, (_, _, j_va, j_vb, _) = interval_rows_residual(plain, p_a, p_b, offsets)
    assert j_va is None and j_vb is None and np.allclose(value, np.r_[phase, link], atol=1e-12)
    # the reads' rows made once serve any cutting into runs
    again = IntervalRows.of_reads(dim, r["alpha"], r["antenna_xyz"], 1.0, r["kappa"], r["phase"], b_alpha, b_xyz,
                                  rate, wrap).with_runs(r["index"], m, link_a, link_b, target)
    assert np.array_equal(interval_rows_residual(again, p_a, p_b, offsets, v_a, v_b)[0], alone)


@pytest.mark.parametrize("loss", ["huber", "cauchy", "gaussian"])
@pytest.mark.parametrize("dim", [2, 3])
def test_interval_factor_whitens_with_irls_weights(reads, loss, dim):
    """The compiled whitening against numpy: rows ``sqrt(w(e)) e``, ``e = r / sigma``, with
    GTSAM's IRLS weights (Huber, Cauchy; the dwells Gaussian), the weight held constant in the
    Jacobian; random phases put many rows beyond the kernel's width."""
    factor, x, sigma = _interval_factor(reads, dim, loss)
    d, n = dim, reads["alpha"].size
    raw, blocks = interval_rows_residual(factor.rows, x[:d], x[d : 2 * d], x[4 * d :], x[2 * d : 3 * d],
                                         x[3 * d : 4 * d])
    e = raw / sigma
    if loss == "huber":
        w = np.minimum(1.0, 2.5 / np.abs(e))
    elif loss == "cauchy":
        w = 1.0 / (1.0 + (e / 2.5) ** 2)
    else:
        w = np.ones_like(e)
    w[n : n + 2] = 1.0
    assert loss == "gaussian" or np.any(w < 1.0)
    whitened, jac = factor.evaluate(x, True)
    assert np.allclose(whitened, np.sqrt(w) * e, rtol=1e-12, atol=1e-12)
    assert np.allclose(jac, (np.sqrt(w) / sigma)[:, None] * np.hstack(blocks), rtol=1e-12, atol=1e-12)
    alone, nothing = factor.evaluate(x, False)
    assert nothing is None and np.array_equal(alone, whitened)
    assert np.array_equal(factor.read_residuals(x[:d], x[d : 2 * d], x[4 * d :]), raw[:n])


@pytest.mark.parametrize("dim", [2, 3])
def test_stacked_intervals_give_the_factors_normal_equations(reads, dim):
    """Several interval factors on one vector (columns shuffled): the stacked rows are the
    factors' rows, and ``J'J``, ``-J'r`` those of their Jacobians."""
    factors, parts = [], []
    for seed in range(3):
        factor, x, _ = _interval_factor(reads, dim, "huber", seed)
        factor.keys = [key + 100 * seed for key in factor.keys]
        factors.append(factor)
        parts.append(x)
    keys = [key for f in factors for key in f.keys]
    sizes = {key: dim if i % len(factors[0].keys) < 4 else 1 for i, key in enumerate(keys)}
    order = np.random.default_rng(5).permutation(len(keys))
    column, at = {}, 0
    for i in order:
        column[keys[i]] = at
        at += sizes[keys[i]]
    x = np.zeros(at)
    cols = []
    for factor, part in zip(factors, parts):
        local = np.concatenate([np.arange(column[k], column[k] + sizes[k]) for k in factor.keys])
        x[local] = part
        cols.append(local)
    stacked = StackedIntervals(factors, column, dim)
    hessian, gradient = np.zeros((at, at)), np.zeros(at)
    r = stacked.residual(x, hessian, gradient)
    expected_h, expected_g, expected_r = np.zeros((at, at)), np.zeros(at), []
    for factor, part, local in zip(factors, parts, cols):
        rf, jf = factor.evaluate(part, True)
        expected_r.append(rf)
        expected_h[np.ix_(local, local)] += jf.T @ jf
        expected_g[local] -= jf.T @ rf
    assert np.allclose(r, np.concatenate(expected_r), rtol=1e-12, atol=1e-12)
    assert np.allclose(hessian, expected_h, rtol=1e-10, atol=1e-10)
    assert np.allclose(gradient, expected_g, rtol=1e-10, atol=1e-10)
    assert np.array_equal(stacked.residual(x), r)


@pytest.mark.parametrize("state_dim", [2, 3])
def test_tracker_factor_jacobians_match_numerical(state_dim):
    """The assembled interval factor (phase rows, dwell velocities, pair links, robust weights)
    linearises to the numerical derivative of its whitened error, for Point2 and Point3 states;
    the factor's memory of its last evaluation never returns a stale one."""
    from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver, FactorGraphTracker
    from fg_rfid.recording import READS
    from fg_rfid.recording.types import TagReads
    from fg_rfid.sim.fixed import simulate_fixed

    sim = simulate_fixed("straight", 3, duration_s=3.0)
    reads = TagReads.from_messages(sim.messages[READS])
    # Gaussian rows: with a robust kernel the linearisation holds the IRLS weights constant, as
    # GTSAM's noiseModel.Robust does, and the numerical derivative would not
    tracker = FactorGraphTracker(
        sim.setup, sim.truth.target_epc, model=ExactHyperbolaSolver(sim.truth.geometry), robust="gaussian",
        state_dim=state_dim,
    )
    clock = tracker.clock
    clock.start(int(reads.t_ns[0]))
    k = 3
    sel = (reads.t_ns >= clock.t(k)) & (reads.t_ns < clock.t(k + 1))
    before = (reads.t_ns >= clock.t(k - 1)) & (reads.t_ns < clock.t(k))
    interval = tracker.reads.interval(k, reads.select(sel))
    tracker.runs.assign(tracker.reads.interval(k - 1, reads.select(before)))
    tracker.runs.assign(interval)
    assert interval.n_reads and interval.dwell_alpha.size and interval.links
    native, _ = tracker.factors.interval_factor(1, interval)
    factor = native.custom_factor()
    values = gtsam.Values()
    rng = np.random.default_rng(0)
    truth = sim.truth.position_at(np.array([clock.t(k), clock.t(k + 1)]))[:, :state_dim]
    keys = factor.keys()
    for key in keys:
        kind = chr(gtsam.Symbol(key).chr())
        if kind == "p":
            index = 0 if key == keys[0] else 1
            values.insert(key, truth[index] + rng.normal(0, 0.01, state_dim))
        elif kind == "v":
            values.insert(key, rng.normal(0, 0.5, state_dim))
        else:
            values.insert(key, float(rng.uniform(0, 2 * np.pi)))
    linear = factor.linearize(values)
    a_matrix, b_vector = linear.jacobian()
    col = 0
    for key in keys:
        kind = chr(gtsam.Symbol(key).chr())
        dim = 1 if kind == "c" else state_dim
        x0 = values.atDouble(key) if kind == "c" else values.atVector(key)

        def whitened(x, key=key, kind=kind):
            trial = gtsam.Values(values)
            trial.update(key, float(x[0]) if kind == "c" else np.asarray(x))
            return factor.whitenedError(trial)

        numerical = gtsam_numerical(whitened, np.atleast_1d(x0))
        assert np.allclose(a_matrix[:, col:col + dim], numerical, atol=1e-5), kind
        col += dim
    # after evaluations elsewhere, back at the first point: the same linearisation
    again, b_again = factor.linearize(values).jacobian()
    assert np.array_equal(again, a_matrix) and np.array_equal(b_again, b_vector)
    fresh, _ = tracker.factors.interval_factor(1, interval)
    assert np.array_equal(fresh.custom_factor().linearize(values).jacobian()[0], a_matrix)
