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
