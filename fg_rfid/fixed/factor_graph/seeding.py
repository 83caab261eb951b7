"""Seeds: positions from the pairs' hyperbolas (the hyperbola network, or its exact stand-in),
velocities from the reader dwells' radial velocities, and the initial velocity of a new state."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from fg_rfid import _kernels
from fg_rfid.errors import EstimationError
from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.fixed.factor_graph.intervals import NO_INTERVAL, Interval, StateClock
from fg_rfid.fixed.factor_graph.options import (
    MAX_SPEED_M_S,
    MIN_ALIGNED,
    MIN_DWELLS,
    SEED_DD_TOLERANCE_M,
    TURN_RATE_M_S2,
    TURN_SIGMA_M_S,
)
from fg_rfid.fixed.factor_graph.track_factors import StatePlane
from fg_rfid.fixed.inputs import HyperbolaMap
from fg_rfid.fixed.pairs import align_reads, candidate_shifts, pair_differences
from fg_rfid.recording.types import TagReads
from fg_rfid.geometry import Geometry


class ExactHyperbolaSolver:
    """The intersection of the pairs' hyperbolas by least squares (stand-in for the network).

    For every row of distance differences, Gauss-Newton on ``dd_k(x, y) - dd_k`` ([P2] eq.
    9-10) from a grid of starts over the area; the best solution is returned, whether it
    explains the input or not (callers check that, as they do for the network).
    """

    def __init__(self, geometry: Geometry, starts_per_axis: int = 4, iterations: int = 12):
        self.geometry = geometry
        a = geometry.area
        gx = np.linspace(a.x_min, a.x_max, starts_per_axis + 2)[1:-1]
        gy = np.linspace(a.y_min, a.y_max, starts_per_axis + 2)[1:-1]
        self._starts = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
        self._iterations = iterations
        self._a = np.array([geometry.antenna_position(p) for p, _ in geometry.pairs])
        self._b = np.array([geometry.antenna_position(q) for _, q in geometry.pairs])

    def predict_distance_differences(self, dd: NDArray[np.float64]) -> NDArray[np.float64]:
        """Positions (n, 2) for distance differences (n, pairs)."""
        dd = np.atleast_2d(np.asarray(dd, dtype=float))
        n, s = dd.shape[0], self._starts.shape[0]
        xy = np.broadcast_to(self._starts[None], (n, s, 2)).copy()
        z = self.geometry.tag_height_m
        target = dd[:, None, :]
        for _ in range(self._iterations):
            r, jac = self._residual(xy, z, target)
            jtj = np.einsum("nspi,nspj->nsij", jac, jac) + 1e-9 * np.eye(2)
            jtr = np.einsum("nspi,nsp->nsi", jac, r)
            xy = xy - np.linalg.solve(jtj, jtr[..., None])[..., 0]
        r, _ = self._residual(xy, z, target)
        cost = np.einsum("nsp,nsp->ns", r, r)
        a = self.geometry.area
        outside = ~a.contains(xy[..., 0], xy[..., 1], margin_m=1.0)
        best = np.argmin(cost + 1e3 * outside, axis=1)
        return xy[np.arange(n), best]

    def predict(self, dphi: NDArray[np.float64]) -> NDArray[np.float64]:
        """Positions from unwrapped phase differences at the geometry's frequency ([P2] eq. 8)."""
        return self.predict_distance_differences(np.asarray(dphi) * self.geometry.wavelength_m / (4.0 * np.pi))

    def _residual(self, xy: NDArray, z: float, target: NDArray) -> tuple[NDArray, NDArray]:
        """``dd(xy) - target`` for every pair and its Jacobian in x, y."""
        pts = np.concatenate([xy, np.full(xy.shape[:-1] + (1,), z)], axis=-1)
        va = pts[..., None, :] - self._a
        vb = pts[..., None, :] - self._b
        da = np.linalg.norm(va, axis=-1)
        db = np.linalg.norm(vb, axis=-1)
        jac = va[..., :2] / da[..., None] - vb[..., :2] / db[..., None]
        return da - db - target, jac


def hypothesis_centres(
    intervals: Sequence[Interval], epc: str, geometry: Geometry, calibration: PhaseOffsetCalibration,
    model: HyperbolaMap, wrap_rad: float, area_margin_m: float,
) -> list[NDArray[np.float64]]:
    """One position per plausible whole-wrap reading of the pairs' phase differences over the
    intervals ([P2] II-A3 and II-D), from the hyperbola map.

    The reads are aligned and differenced per pair (``fg_rfid.fixed.pairs``, the published
    front end); every combination of the pairs' candidate shifts over the latest trust interval
    is mapped to a position, and the positions that leave the area (grown by ``area_margin_m``)
    or do not reproduce their distance differences are dropped.
    """
    buffer = [iv for iv in intervals if iv.n_reads]
    n = sum(iv.n_reads for iv in buffer)
    reads = TagReads(
        t_ns=np.concatenate([iv.t_ns for iv in buffer]),
        epc=np.full(n, epc),
        antenna=np.concatenate([iv.port for iv in buffer]),
        phase_rad=np.concatenate([iv.phase_rad for iv in buffer]),
        frequency_hz=np.concatenate([iv.freq_key for iv in buffer]).astype(float),
        rssi_dbm=np.full(n, np.nan),
        doppler_hz=np.full(n, np.nan),
    )
    try:
        aligned = align_reads(reads, geometry.pairs, wrap_rad=wrap_rad)
    except EstimationError:
        return []
    offsets = calibration.offsets() if calibration.enabled else None
    diffs = pair_differences(aligned, geometry.pairs, geometry.antennas, offsets)
    last = aligned.trust_interval == aligned.trust_interval[-1]
    if np.count_nonzero(last) < MIN_ALIGNED:
        return []
    area = geometry.area
    centres = []
    for combo in itertools.product(*[candidate_shifts(d.dd_m[last], d.step_m[last], d.bound_m) for d in diffs]):
        dd = np.array([[np.median(d.candidate(j)[last]) for d, j in zip(diffs, combo)]])
        xy = np.asarray(model.predict_distance_differences(dd), dtype=float)
        explained = np.abs(geometry.distance_differences(xy[:, 0], xy[:, 1]) - dd).max() < SEED_DD_TOLERANCE_M
        if explained and area.contains(xy[:, 0], xy[:, 1], margin_m=area_margin_m)[0]:
            centres.append(xy[0])
    return centres


def dwell_velocity(
    intervals: Sequence[Interval], position: NDArray[np.float64], plane: StatePlane
) -> NDArray[np.float64] | None:
    """The velocity from the dwells' radial velocities for a tag near ``position``: least
    squares on ``u . v = rate`` (the stations see the tag from different directions), along
    the plane (for Point3 states too: antennas near the tag's height hardly see its vertical
    velocity); ``None`` with fewer than ``MIN_DWELLS`` dwells."""
    rows, rates, weights = [], [], []
    tag = plane.xyz(position)
    for interval in intervals:
        for xyz, rate, sigma in zip(interval.dwell_xyz, interval.dwell_rate, interval.dwell_sigma):
            los = tag - xyz
            rows.append(los[:2] / np.linalg.norm(los))
            rates.append(rate)
            weights.append(1.0 / sigma)
    if len(rows) < MIN_DWELLS:
        return None
    w = np.asarray(weights)
    velocity, *_ = np.linalg.lstsq(np.asarray(rows) * w[:, None], np.asarray(rates) * w, rcond=None)
    return plane.lift(velocity, velocity=True)


def turned_velocity(
    intervals: Sequence[Interval], p_k: NDArray, v_k: NDArray, clock: StateClock, plane_z: float
) -> NDArray:
    """The initial velocity of the state that ends ``intervals[0]``: the constant-velocity
    prediction ``v_k`` corrected by the dwell velocities of ``intervals[0]`` and of the one
    after it, if given (a Kalman update whose prior allows a sharp turn; the dwells count the
    less the farther they are from the state).

    Only an initial value: the factors decide. But the wrapped phase has a basin of a
    quarter wavelength, and after a sharp turn the constant-velocity prediction can lie
    outside it; the dwells' radial velocities are unambiguous and bring it back in.
    """
    a = intervals[0]
    b = intervals[1] if len(intervals) > 1 else NO_INTERVAL
    if not (a.dwell_alpha.size or b.dwell_alpha.size):
        return v_k
    # v = v_k + P U' (U P U' + R)^-1 (rate - U v_k), P = TURN_SIGMA_M_S^2 I
    return _kernels.turned_velocity(
        p_k, plane_z, v_k, float(clock.t(a.k + 1)), float(clock.dt_ns),
        a.dwell_xyz, a.dwell_rate, a.dwell_sigma, a.dwell_alpha, float(clock.t(a.k)),
        b.dwell_xyz, b.dwell_rate, b.dwell_sigma, b.dwell_alpha, float(clock.t(b.k)),
        TURN_SIGMA_M_S, TURN_RATE_M_S2, MAX_SPEED_M_S,
    )
