"""Where a geometry's phase differences do not fix the tag's position: twin points.

The network of [P2] assumes "a unique 1-to-1 mapping between the phase differences and the
actual positions" (section II-B). That fails where two points of the area lie on the same
hyperbola of every pair. A pair's hyperbolas are symmetric about the pair's axis, so when
that axis runs through the area, a point and its mirror image share that pair's phase
difference; if the other pair's hyperbola through the point crosses the mirrored branch
inside the area too, both points give identical inputs and no network can tell them apart.
Trained with the distance loss of eq. 12, under which every point between two twins costs
the same, the network settles on one of them, and the other gets their whole separation as
its error.

``find_twins`` finds them by solving ``dphi(q) = dphi(p)`` for ``q`` from many starting
points (damped Gauss-Newton), for every ``p`` of a grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fg_rfid.geometry import Geometry
from nn_init.model import area_grid

#: A twin must reproduce the phase differences to this level (radians), far below any noise.
_TWIN_TOLERANCE_RAD = 1e-6


@dataclass(frozen=True)
class TwinReport:
    """Grid points that have a twin, each with one twin.

    ``fraction`` is the share of the grid's points (``step_m`` apart) with a twin at least
    ``min_separation_m`` away inside the area.
    """

    fraction: float
    points_m: NDArray[np.float64]
    twins_m: NDArray[np.float64]
    step_m: float
    min_separation_m: float


def find_twins(
    geometry: Geometry,
    step_m: float = 0.1,
    min_separation_m: float = 0.1,
    starts_per_axis: int = 8,
    iterations: int = 40,
) -> TwinReport:
    """Points of the area whose phase differences another point of the area also produces.

    Args:
        geometry: the installation.
        step_m: spacing of the grid of points tested.
        min_separation_m: a solution closer than this to the point is the point itself.
        starts_per_axis: Gauss-Newton starts per area axis (their grid covers the area).
        iterations: Gauss-Newton iterations.
    """
    area = geometry.area
    points = area_grid(area, step_m)
    target = geometry.phase_differences(points[:, 0], points[:, 1])
    span = max(area.x_max - area.x_min, area.y_max - area.y_min)
    starts = area_grid(area, span / starts_per_axis, cell_centres=True)
    n, s = len(points), len(starts)
    goal = np.repeat(target, s, axis=0)
    q = np.tile(starts, (n, 1))
    lo = np.array([area.x_min, area.y_min])
    hi = np.array([area.x_max, area.y_max])
    for _ in range(iterations):
        residual, jac = _residual_and_jacobian(geometry, q, goal)
        # Levenberg-Marquardt step: (J'J + mu I) dq = -J'r, damped so fold lines
        # (singular J on a pair's axis) do not throw the iterate across the area.
        jtj = np.einsum("nki,nkj->nij", jac, jac)
        mu = 1e-3 * np.trace(jtj, axis1=1, axis2=2)[:, None, None] + 1e-12
        step = np.linalg.solve(jtj + mu * np.eye(2), -np.einsum("nki,nk->ni", jac, residual)[..., None])[..., 0]
        q = np.clip(q + step, lo, hi)
    residual, _ = _residual_and_jacobian(geometry, q, goal)
    ok = np.max(np.abs(residual), axis=1) < _TWIN_TOLERANCE_RAD
    far = np.linalg.norm(q - np.repeat(points, s, axis=0), axis=1) >= min_separation_m
    found = (ok & far).reshape(n, s)
    has_twin = found.any(axis=1)
    first = found.argmax(axis=1)
    twins = q.reshape(n, s, 2)[np.arange(n), first]
    return TwinReport(
        fraction=float(has_twin.mean()),
        points_m=points[has_twin],
        twins_m=twins[has_twin],
        step_m=step_m,
        min_separation_m=min_separation_m,
    )


def _residual_and_jacobian(
    geometry: Geometry, q: NDArray[np.float64], goal: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``dphi(q) - goal`` and its Jacobian in (x, y), shapes (n, pairs) and (n, pairs, 2).

    d/dq of the distance to antenna a is the unit vector from a to the tag, cut to (x, y).
    """
    tag = np.column_stack([q, np.full(len(q), geometry.tag_height_m)])
    scale = 4.0 * np.pi / geometry.wavelength_m
    residual = np.empty((len(q), len(geometry.pairs)))
    jacobian = np.empty((len(q), len(geometry.pairs), 2))
    for j, (a, b) in enumerate(geometry.pairs):
        to_a = tag - geometry.antenna_position(a)
        to_b = tag - geometry.antenna_position(b)
        d_a = np.linalg.norm(to_a, axis=1)
        d_b = np.linalg.norm(to_b, axis=1)
        residual[:, j] = scale * (d_a - d_b) - goal[:, j]  # eq. 7
        jacobian[:, j, :] = scale * (to_a[:, :2] / d_a[:, None] - to_b[:, :2] / d_b[:, None])
    return residual, jacobian
