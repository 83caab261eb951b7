"""fg_rfid.factors.gauss_markov: the Gauss-Markov prior, against numerical derivatives."""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import M

from fg_rfid.factors import (
    gauss_markov_residual,
    gauss_markov_sigmas,
    make_gauss_markov_factor,
)
from tests.factors.numerical import numeric_vector


def test_gauss_markov_residual_jacobians_and_prior() -> None:
    rng = np.random.default_rng(2)
    u = rng.normal(size=6)
    a = np.exp(-rng.uniform(0.01, 0.5, 5))
    r, jac = gauss_markov_residual(u, a)
    numeric = numeric_vector(lambda x: gauss_markov_residual(x, a)[0], u)
    np.testing.assert_allclose(np.hstack(jac), numeric, atol=1e-8)
    # Whitened by its sigmas, the chain is the stationary exponential-kernel prior.
    L = np.hstack(jac) / gauss_markov_sigmas(a)[:, None]
    s = np.concatenate([[0.0], np.cumsum(-np.log(a))])
    np.testing.assert_allclose(np.linalg.inv(L.T @ L), np.exp(-np.abs(s[:, None] - s[None, :])), atol=1e-10)


def test_gauss_markov_factor_error_is_the_prior() -> None:
    a = np.array([0.9, 0.5, 0.99])
    keys = [M(j) for j in range(4)]
    values = gtsam.Values()
    u = np.array([0.2, -0.1, 0.4, 0.35])
    for k, x in zip(keys, u):
        values.insert(k, float(x))
    sigma = 0.7
    factor = make_gauss_markov_factor(keys, a, sigma=sigma)
    s = np.concatenate([[0.0], np.cumsum(-np.log(a))])
    cov = sigma**2 * np.exp(-np.abs(s[:, None] - s[None, :]))
    np.testing.assert_allclose(factor.error(values), 0.5 * u @ np.linalg.solve(cov, u), rtol=1e-9)
    A, _ = factor.linearize(values).jacobian()
    r, jac = gauss_markov_residual(u, a)
    np.testing.assert_allclose(A, np.hstack(jac) / (sigma * gauss_markov_sigmas(a))[:, None], atol=1e-12)
