"""Robust losses applied to each residual of a vector factor, and their codes for the kernels."""

from __future__ import annotations

import numpy as np

from fg_rfid import _kernels

#: The robust losses by name, as the compiled loops (``fg_rfid._kernels``) take them.
LOSS_CODES = {"gaussian": _kernels.GAUSSIAN, "huber": _kernels.HUBER, "cauchy": _kernels.CAUCHY}


def loss_code(loss: str) -> int:
    """The kernels' code of the robust ``loss`` (``huber``, ``cauchy`` or ``gaussian``).

    Raises:
        ValueError: an unknown loss.
    """
    if loss not in LOSS_CODES:
        raise ValueError(f"unknown robust loss {loss!r}: use huber, cauchy or gaussian")
    return LOSS_CODES[loss]


def robust_whiten(residual: np.ndarray, sigma: np.ndarray, loss: str = "huber",
                  threshold: float = 1.345) -> tuple[np.ndarray, np.ndarray]:
    """Per-component robust whitening: ``(rho_tilde, scale)`` with ``0.5 rho_tilde^2 = rho(r / sigma)``.

    GTSAM's ``noiseModel.Robust`` weighs a factor's whole residual vector by its norm; a
    vectorised phase factor needs every read weighed on its own, so the robust cost is applied
    here. ``rho_tilde_i = sign(e_i) sqrt(2 rho(e_i))``, ``e_i = r_i / sigma_i``, makes the factor's
    squared error the robust cost itself (Huber or Cauchy with ``threshold`` in sigmas), and
    ``scale_i = d rho_tilde_i / d r_i`` turns the residual's Jacobian into the factor's.
    ``loss="gaussian"`` is plain whitening.
    """
    e = residual / sigma
    a = np.abs(e)
    c = threshold
    if loss == "gaussian":
        return e, 1.0 / sigma
    if loss == "huber":
        outer = np.flatnonzero(a > c)
        if outer.size == 0:
            return e, 1.0 / sigma
        # Only the reads beyond the threshold change: 0.5 rho_tilde^2 = c |e| - c^2 / 2.
        out, de = e.copy(), np.ones_like(e)
        rho = np.sqrt(2.0 * c * a[outer] - c * c)
        out[outer] = np.sign(e[outer]) * rho
        de[outer] = c / rho
        return out, de / sigma
    if loss == "cauchy":
        z = (e / c) ** 2
        log1p = np.log1p(z)
        out = np.sign(e) * c * np.sqrt(log1p)
        # d/de [c sqrt(log(1 + e^2/c^2))] = (|e| / c) / ((1 + z) sqrt(log1p)), which tends to 1 at 0.
        small = z < 1e-8
        de = np.where(small, 1.0 - 0.75 * z, (a / c) / ((1.0 + z) * np.sqrt(np.where(small, 1.0, log1p))))
        return out, de / sigma
    raise ValueError(f"unknown robust loss {loss!r}: use huber, cauchy or gaussian")
