"""The Cramer-Rao bounds against Monte Carlo of an efficient estimator and closed forms."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from comparisons import crb
from fg_rfid.signal import wavelength_m


def test_bound_of_one_parameter_is_sigma_over_gradient():
    jac = np.array([[2.0], [2.0], [2.0], [2.0]])
    cov = crb.bound_covariance(jac, np.full(4, 0.1), 1)
    assert cov[0, 0] == pytest.approx(0.1**2 / (4 * 4.0))


def test_nuisance_offset_is_marginalised_not_conditioned():
    # Two reads; the offset absorbs their mean, so only their difference informs x.
    jac = np.array([[1.0, 1.0], [3.0, 1.0]])
    cov = crb.bound_covariance(jac, np.ones(2), 1)
    assert cov[0, 0] == pytest.approx(0.5)  # var(phi2 - phi1) / (3 - 1)^2 = 2 / 4
    assert cov[0, 0] > 1.0 / 10.0  # the conditioned bound (offset known) would be 1/10


def test_unidentifiable_is_infinite():
    jac = np.array([[1.0, 1.0], [1.0, 1.0]])
    assert np.isinf(crb.bound_covariance(jac, np.ones(2), 1)).all()


def test_static_tag_bound_matches_monte_carlo_of_least_squares():
    rng = np.random.default_rng(0)
    freqs = np.array([865.7e6, 867.5e6])
    x_ant = np.linspace(0.0, 1.0, 60)
    ant = np.stack([np.tile(x_ant, 2), np.zeros(120), np.zeros(120)], axis=1)
    f = np.repeat(freqs, 60)
    ch = np.repeat([0, 1], 60)
    tag = np.array([0.4, 0.8, 0.0])
    sigma = 0.1
    bound = crb.static_tag_bound(tag, ant, f, ch, sigma)
    k = 4 * np.pi / wavelength_m(f)

    def model(p):
        d = np.linalg.norm(np.array([p[0], p[1], 0.0])[None, :] - ant, axis=1)
        return k * d + np.where(ch == 0, p[2], p[3])

    truth = np.array([0.4, 0.8, 0.3, 1.2])
    est = []
    for _ in range(300):
        phi = model(truth) + rng.normal(0, sigma, 120)
        sol = least_squares(lambda p: model(p) - phi, truth + [0.003, -0.003, 0, 0])
        est.append(sol.x[:2])
    mc = np.cov(np.array(est).T)
    assert np.sqrt(np.diag(mc)) == pytest.approx(np.sqrt(np.diag(bound)), rel=0.2)


def test_handheld_scan_bound_distance_is_weaker_than_bearing_and_unknown_radius_costs():
    rot = np.radians(np.linspace(-45, 45, 200))
    f = np.full(200, 866.9e6)
    ch = np.zeros(200, dtype=int)
    target = np.array([-1.0, 3.0])
    known = crb.handheld_scan_bound(target, rot, 0.5, f, ch, 0.1, np.radians(2), radius_known=True)
    unknown = crb.handheld_scan_bound(target, rot, 0.5, f, ch, 0.1, np.radians(2))
    assert unknown["sigma_distance_m"] > known["sigma_distance_m"]
    # Paper 1, Section II-C: the bearing barely depends on the radius, the distance strongly.
    assert unknown["sigma_bearing_deg"] < 1.5 * known["sigma_bearing_deg"]
    assert unknown["sigma_distance_m"] > 2 * known["sigma_distance_m"]


def _walk_reads(rng, offsets_unknown, reference=False):
    """Reads of a tag walking past four fixed antennas (and of a reference tag at a known place)."""
    antennas = np.array([[-1.0, 0.0, 1.0], [-0.8, 0.0, 1.0], [0.8, 0.0, 1.0], [1.0, 0.0, 1.0]])
    freqs = np.array([865.7e6, 866.3e6])
    t = np.sort(rng.uniform(0.0, 2.0, 240))
    port = rng.integers(0, 4, t.size)
    freq = freqs[(t // 0.5).astype(int) % 2]
    tag = np.stack([-1.0 + t, 2.0 + 0.2 * np.sin(t), np.full(t.size, 1.0)], axis=1)
    moving = np.ones(t.size, dtype=bool)
    if reference:
        tr = np.sort(rng.uniform(0.0, 2.0, 240))
        t = np.concatenate([t, tr])
        port = np.concatenate([port, rng.integers(0, 4, tr.size)])
        freq = np.concatenate([freq, freqs[(tr // 0.5).astype(int) % 2]])
        tag = np.concatenate([tag, np.tile([0.0, 1.5, 1.0], (tr.size, 1))])
        moving = np.concatenate([moving, np.zeros(tr.size, dtype=bool)])
    group = port * 2 + (freq == freqs[1]) if offsets_unknown else np.full(t.size, -1)
    return t, antennas[port], freq, tag, moving, group.astype(np.int64)


def test_track_bound_is_the_inverse_fisher_of_the_interpolated_phase_model():
    rng = np.random.default_rng(3)
    t, ant, freq, tag, moving, group = _walk_reads(rng, offsets_unknown=True, reference=True)
    sigma, dt, step = 0.1, 0.1, 0.2
    got = crb.fixed_track_bound(t, ant, freq, tag, moving, group, sigma, state_dt_s=dt, step_sigma_m=step)
    # the same bound by brute force: finite differences of the phase model, dense normal matrix
    n_states = int(np.floor((t[moving].max() - t[moving].min()) / dt)) + 2
    n_off = int(group.max()) + 1
    u = (t - t[moving].min()) / dt
    states_true = np.zeros((n_states, 2))
    j = np.arange(n_states)
    states_true[:, 0] = np.interp(j * dt + t[moving].min(), t[moving], tag[moving, 0])
    states_true[:, 1] = np.interp(j * dt + t[moving].min(), t[moving], tag[moving, 1])

    def phases(theta):
        states, off = theta[: 2 * n_states].reshape(n_states, 2), theta[2 * n_states:]
        k = np.minimum(np.floor(u).astype(int), n_states - 2)
        w = (u - k)[:, None]
        xy = np.where(moving[:, None], (1 - w) * states[np.clip(k, 0, None)] + w * states[np.clip(k + 1, 0, None)],
                      tag[:, :2])
        pos = np.column_stack([xy, tag[:, 2]])
        return 4 * np.pi / wavelength_m(freq) * np.linalg.norm(pos - ant, axis=1) + off[group]

    theta = np.concatenate([states_true.ravel(), np.zeros(n_off)])
    eps = 1e-6
    jac = np.column_stack([(phases(theta + eps * e) - phases(theta - eps * e)) / (2 * eps) for e in np.eye(theta.size)])
    fisher = jac.T @ jac / sigma**2
    for d in range(2):
        for a in range(n_states - 1):
            i, k = 2 * a + d, 2 * (a + 1) + d
            fisher[[i, k], [i, k]] += 1 / step**2
            fisher[i, k] -= 1 / step**2
            fisher[k, i] -= 1 / step**2
    cov = np.linalg.inv(fisher)
    want = np.sqrt(np.diag(cov)[: 2 * n_states].reshape(n_states, 2).sum(axis=1))
    # the analytic gradient is taken at the true tag position of each read, the brute force at
    # the interpolated states: the same to a fraction of a percent on this smooth walk
    np.testing.assert_allclose(got, want, rtol=2e-2)


def test_track_bound_grows_when_the_offsets_are_unknown_and_reference_reads_bring_it_back():
    rng = np.random.default_rng(4)
    known = np.median(crb.fixed_track_bound(*_walk_reads(np.random.default_rng(4), False), 0.1))
    unknown = np.median(crb.fixed_track_bound(*_walk_reads(rng, True), 0.1))
    referenced = np.median(crb.fixed_track_bound(*_walk_reads(np.random.default_rng(4), True, reference=True), 0.1))
    assert known < referenced < unknown
    assert unknown > 2 * known
