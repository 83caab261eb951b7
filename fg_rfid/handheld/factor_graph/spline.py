"""The uniform cubic B-spline that models slow errors along a segment: the hand's wobble of
the range and the IMU's heading error."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray


def cubic_bspline_basis(t_s: ArrayLike, duration_s: float, knot_s: float) -> NDArray[np.float64]:
    """Uniform cubic B-spline basis (n, K) over ``[0, duration_s]`` with knots ``knot_s`` apart."""
    t = np.asarray(t_s, dtype=float)
    n_int = max(1, int(math.ceil(duration_s / knot_s - 1e-9)))
    h = max(duration_s, 1e-6) / n_int
    u = np.clip(t / h, 0.0, n_int - 1e-9)
    i = np.floor(u).astype(int)
    s = u - i
    basis = np.zeros((t.size, n_int + 3))
    rows = np.arange(t.size)
    for j, b in enumerate(((1 - s) ** 3 / 6, (3 * s**3 - 6 * s**2 + 4) / 6, (-3 * s**3 + 3 * s**2 + 3 * s + 1) / 6, s**3 / 6)):
        basis[rows, i + j] = b
    return basis


#: Mean over a knot interval of sum_j B_j(t)^2 for the uniform cubic B-spline: i.i.d.
#: coefficients of variance s^2 / this give a process of mean variance s^2.
BSPLINE_MEAN_SQUARE = float(np.mean(np.sum(cubic_bspline_basis(np.linspace(0, 1, 2001)[:-1], 1.0, 1.0) ** 2, axis=1)))
