"""fg_rfid.factors.robust: per-read robust whitening and its derivative."""

from __future__ import annotations

import numpy as np
import pytest

from fg_rfid.factors import robust_whiten
from tests.factors.numerical import EPS


@pytest.mark.parametrize("loss", ["huber", "cauchy", "gaussian"])
def test_robust_whiten_derivative(loss: str) -> None:
    rng = np.random.default_rng(3)
    r = np.concatenate([rng.normal(0, 3, 60), [0.0, 1e-7, -1e-7]])
    sigma = rng.uniform(0.1, 1.0, r.size)
    out, scale = robust_whiten(r, sigma, loss)
    numeric = (robust_whiten(r + EPS, sigma, loss)[0] - robust_whiten(r - EPS, sigma, loss)[0]) / (2 * EPS)
    np.testing.assert_allclose(scale, numeric, atol=1e-6)
    # The factor's squared error is the robust cost: quadratic inside the threshold.
    inside = np.abs(r / sigma) < 0.5
    np.testing.assert_allclose(out[inside], (r / sigma)[inside], rtol=0.05 if loss == "cauchy" else 1e-9)


def test_robust_whiten_rejects_unknown_loss() -> None:
    with pytest.raises(ValueError, match="unknown robust loss"):
        robust_whiten(np.zeros(2), np.ones(2), "tukey")
