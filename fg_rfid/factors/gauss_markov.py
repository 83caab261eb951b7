"""A first-order Gauss-Markov prior on a chain of scalar states (a multipath phase along a path)."""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def gauss_markov_residual(states: ArrayLike, decay: ArrayLike) -> tuple[FloatArray, list[FloatArray]]:
    """Residual of a unit-variance first-order Gauss-Markov chain (a sampled Ornstein-Uhlenbeck).

    ``r_0 = u_0`` and ``r_j = u_j - a_j u_{j-1}``; with noise sigmas ``1`` and
    ``sqrt(1 - a_j^2)`` this is the stationary prior ``cov(u_i, u_j) = exp(-|s_i - s_j| / l)``
    for ``a_j = exp(-(s_j - s_{j-1}) / l)``.

    Args:
        states: ``u_0 .. u_{J-1}``.
        decay: ``a_1 .. a_{J-1}`` in ``[0, 1)``.

    Returns:
        ``(r, [J_0, ..., J_{J-1}])``: ``r`` ``(J,)`` and one ``(J, 1)`` Jacobian per state.
    """
    u = np.asarray(states, dtype=float).ravel()
    a = np.asarray(decay, dtype=float).ravel()
    if a.size != u.size - 1:
        raise ValueError("a Gauss-Markov chain of J states needs J - 1 decay factors")
    r = u.copy()
    r[1:] -= a * u[:-1]
    jacobians = []
    for j in range(u.size):
        column = np.zeros((u.size, 1))
        column[j, 0] = 1.0
        if j + 1 < u.size:
            column[j + 1, 0] = -a[j]
        jacobians.append(column)
    return r, jacobians


def gauss_markov_sigmas(decay: ArrayLike) -> FloatArray:
    """Noise sigmas that make :func:`gauss_markov_residual` the stationary unit-variance prior."""
    a = np.asarray(decay, dtype=float).ravel()
    return np.concatenate([[1.0], np.sqrt(np.maximum(1.0 - a * a, 1e-12))])


def make_gauss_markov_factor(
    state_keys: Sequence[int], decay: ArrayLike, sigma: float = 1.0
) -> gtsam.CustomFactor:
    """The stationary Gauss-Markov prior of :func:`gauss_markov_residual` on ``state_keys``.

    ``sigma`` scales the process (its stationary standard deviation, in the states' unit).
    """
    keys = list(state_keys)
    a = np.asarray(decay, dtype=float).ravel()
    noise = gtsam.noiseModel.Diagonal.Sigmas(sigma * gauss_markov_sigmas(a))

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        r, jacobians = gauss_markov_residual([values.atDouble(k) for k in keys], a)
        if H is not None:
            for i, jac in enumerate(jacobians):
                H[i] = jac
        return r

    return gtsam.CustomFactor(noise, keys, error)


