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
    COUPLE_S,
    MAX_COUPLES,
    MAX_SEEDS,
    MAX_SPEED_M_S,
    MIN_ALIGNED,
    MIN_COUPLES,
    MIN_DWELLS,
    SEED_DD_TOLERANCE_M,
    SEED_GRID_M,
    SEED_MAX_SPEED_M_S,
    SEED_SEPARATION_M,
    SEED_VELOCITY_STEP_M_S,
    TURN_RATE_M_S2,
    TURN_SIGMA_M_S,
)
from fg_rfid.fixed.factor_graph.track_factors import StatePlane
from fg_rfid.fixed.inputs import HyperbolaMap
from fg_rfid.fixed.pairs import align_reads, candidate_shifts, pair_differences
from fg_rfid.recording.types import TagReads
from fg_rfid.geometry import Geometry
from fg_rfid.signal import TWO_PI


class ExactHyperbolaSolver:
    """The intersection of the pairs' hyperbolas by least squares (stand-in for the network).

    For every row of distance differences, the points of a grid over the area (``GRID_STEP_M``
    apart) whose distance differences come nearest to the row start damped Gauss-Newton on
    ``dd_k(x, y) - dd_k`` ([P2] eq. 9-10): from a grid point near the solution it converges in
    a few steps, also near the antennas, where the hyperbolas bend sharply and starts far away
    diverge. The iterates are held in the area, the domain the network is trained on: a pair's
    mirror image behind its antennas' wall solves the equations exactly too, and a stand-in
    that returned it would seed hypotheses the network never does (it maps such readings into
    the area, where they do not explain the input, and the caller drops them). The best
    solution is returned whether it explains the input or not (callers check that, as they do
    for the network).

    All rows and starts are iterated together, with the 2 x 2 normal equations solved in
    closed form (``comparisons/results/nn/fast.md`` has its cost and accuracy).
    """

    #: Spacing of the grid the starts are picked from.
    GRID_STEP_M = 0.1
    #: Longer inputs are solved in blocks of this many rows.
    CHUNK_ROWS = 256

    def __init__(self, geometry: Geometry, starts: int = 8, iterations: int = 10):
        self.geometry = geometry
        a = geometry.area
        self._lo, self._hi = np.array([a.x_min, a.y_min]), np.array([a.x_max, a.y_max])
        self._starts = starts
        self._iterations = iterations
        self._a = np.array([geometry.antenna_position(p) for p, _ in geometry.pairs])
        self._b = np.array([geometry.antenna_position(q) for _, q in geometry.pairs])
        axes = [np.linspace(lo, hi, max(int(round((hi - lo) / self.GRID_STEP_M)), 1) + 1)
                for lo, hi in zip(self._lo, self._hi)]
        self._grid = np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 2)
        self._grid_dd = geometry.distance_differences(self._grid[:, 0], self._grid[:, 1])

    def predict_distance_differences(self, dd: NDArray[np.float64]) -> NDArray[np.float64]:
        """Positions (n, 2) for distance differences (n, pairs)."""
        dd = np.atleast_2d(np.asarray(dd, dtype=float))
        n = dd.shape[0]
        if n > self.CHUNK_ROWS:  # the row-by-grid distances stay a few megabytes
            return np.concatenate([self.predict_distance_differences(dd[i:i + self.CHUNK_ROWS])
                                   for i in range(0, n, self.CHUNK_ROWS)])
        z = self.geometry.tag_height_m
        miss = dd[:, None, :] - self._grid_dd[None]
        gap = np.einsum("ngp,ngp->ng", miss, miss)
        nearest = np.argpartition(gap, self._starts - 1, axis=1)[:, : self._starts]
        xy = self._grid[nearest]
        target = dd[:, None, :]
        for _ in range(self._iterations):
            r, jx, jy = self._residual(xy, z, target)
            a, b, c = (jx * jx).sum(-1), (jx * jy).sum(-1), (jy * jy).sum(-1)
            gx, gy = (jx * r).sum(-1), (jy * r).sum(-1)
            # Levenberg-Marquardt damping relative to the curvature: on a pair's axis (J
            # singular) the step stays finite instead of jumping across the room.
            mu = 1e-6 * (a + c) + 1e-12
            a, c = a + mu, c + mu
            det = a * c - b * b
            xy[..., 0] -= (c * gx - b * gy) / det
            xy[..., 1] -= (a * gy - b * gx) / det
            np.clip(xy, self._lo, self._hi, out=xy)
        r, _, _ = self._residual(xy, z, target)
        return xy[np.arange(n), np.argmin(np.einsum("nsp,nsp->ns", r, r), axis=1)]

    def predict(self, dphi: NDArray[np.float64]) -> NDArray[np.float64]:
        """Positions from unwrapped phase differences at the geometry's frequency ([P2] eq. 8)."""
        return self.predict_distance_differences(np.asarray(dphi) * self.geometry.wavelength_m / (4.0 * np.pi))

    def _residual(self, xy: NDArray, z: float, target: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """``dd(xy) - target`` for every pair and its derivatives in x and y."""
        ax, ay, az = (self._a[:, i] for i in range(3))
        bx, by, bz = (self._b[:, i] for i in range(3))
        x, y = xy[..., 0:1], xy[..., 1:2]
        vax, vay, vbx, vby = x - ax, y - ay, x - bx, y - by
        da = np.sqrt(vax * vax + vay * vay + (z - az) ** 2)
        db = np.sqrt(vbx * vbx + vby * vby + (z - bz) ** 2)
        return da - db - target, vax / da - vbx / db, vay / da - vby / db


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
    combos = itertools.product(*[candidate_shifts(d.dd_m[last], d.step_m[last], d.bound_m) for d in diffs])
    dd = np.array([[np.median(d.candidate(j)[last]) for d, j in zip(diffs, combo)] for combo in combos])
    if not dd.size:
        return []
    # every combination in one call: the map's cost is mostly per call, not per row
    xy = np.asarray(model.predict_distance_differences(dd), dtype=float)
    explained = np.abs(geometry.distance_differences(xy[:, 0], xy[:, 1]) - dd).max(axis=1) < SEED_DD_TOLERANCE_M
    inside = geometry.area.contains(xy[:, 0], xy[:, 1], margin_m=area_margin_m)
    return list(xy[explained & inside])


def couple_hypotheses(
    intervals: Sequence[Interval], geometry: Geometry, calibration: PhaseOffsetCalibration, wrap_rad: float,
    t_mid_ns: int,
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Straight-line tracks ``(position at t_mid_ns, velocity)`` in the tag's plane that explain
    the pairs' phase differences of the intervals' reads, for reads too sparse to align.

    A couple is a read of each antenna of a pair on one carrier, at most ``COUPLE_S`` apart:
    its phase difference less the calibrated offsets' is ``4 pi / lambda (d_a(t_a) -
    d_b(t_b))`` modulo the wrap ([P2] eq. 5 and 8, with the track moving between the two
    reads, so that no read need have a partner at its own time). Each read joins the couple
    of its nearest partner read. Every pair that reads the tag gives couples, one reader's two
    pairs or several readers' (a tag in one field only is not seen by the others, and their
    pairs give none); the exact hyperbola geometry of those pairs is all that is used, no
    map trained for another set of pairs.

    The misfit ``sum 1 - cos(2 pi / wrap (phi_a - phi_b - o_a + o_b - 4 pi / lambda (d_a -
    d_b)))`` (the von Mises log-likelihood; it does not care about whole wraps) is evaluated
    for straight tracks through a grid of the area (``SEED_GRID_M``; the people carrying the tags
    walk in it, and the pairs' hyperbolas have mirror images outside it, on and behind the
    antennas' walls, that fit the couples as well) at a grid of velocities
    (``SEED_VELOCITY_STEP_M_S``, up to ``SEED_MAX_SPEED_M_S``): a walk over a few seconds is nearly
    straight, and the batch window the seeds start refines the rest. The best ``MAX_SEEDS``
    tracks at least ``SEED_SEPARATION_M`` apart are returned, best first; none before the
    window holds ``MIN_COUPLES`` couples of at least two pairs.
    """
    buffer = [iv for iv in intervals if iv.n_reads]
    if not buffer:
        return []
    t_ns = np.concatenate([iv.t_ns for iv in buffer])
    port = np.concatenate([iv.port for iv in buffer])
    freq = np.concatenate([iv.freq_key for iv in buffer])
    phase = np.concatenate([iv.phase_rad for iv in buffer])
    kappa = np.concatenate([iv.kappa for iv in buffer])
    t_s = (t_ns - t_mid_ns) * 1e-9
    couples: list[tuple[int, int, float]] = []  # (read of a, read of b, o_a - o_b)
    pairs_seen = 0
    for a, b in geometry.pairs:
        reads_a, reads_b = np.flatnonzero(port == a), np.flatnonzero(port == b)
        if not (reads_a.size and reads_b.size):
            continue
        found: set[tuple[int, int]] = set()
        for mine, other, a_first in ((reads_b, reads_a, False), (reads_a, reads_b, True)):
            for i in mine.tolist():
                near = other[(freq[other] == freq[i]) & (np.abs(t_s[other] - t_s[i]) <= COUPLE_S)]
                if near.size:
                    j = int(near[np.argmin(np.abs(t_s[near] - t_s[i]))])
                    found.add((i, j) if a_first else (j, i))
        size = len(couples)
        for i, j in sorted(found):
            oa, ob = calibration.offset(a, freq[i]), calibration.offset(b, freq[j])
            if oa is not None and ob is not None:
                couples.append((i, j, oa - ob))
        pairs_seen += len(couples) > size
    if len(couples) < MIN_COUPLES or pairs_seen < 2:
        return []
    if len(couples) > MAX_COUPLES:  # evenly over the window
        couples = [couples[i] for i in np.linspace(0, len(couples) - 1, MAX_COUPLES).round().astype(int)]
    ia = np.array([c[0] for c in couples])
    ib = np.array([c[1] for c in couples])
    measured = phase[ia] - phase[ib] - np.array([c[2] for c in couples])
    xyz = np.array([geometry.antenna_position(p) for p in port.tolist()]).reshape(-1, 3)
    area = geometry.area
    axes = [np.arange(lo, hi + 1e-9, SEED_GRID_M)
            for lo, hi in ((area.x_min, area.x_max), (area.y_min, area.y_max))]
    grid = np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 2)
    steps = np.arange(-SEED_MAX_SPEED_M_S, SEED_MAX_SPEED_M_S + 1e-9, SEED_VELOCITY_STEP_M_S)
    velocities = np.stack(np.meshgrid(steps, steps), axis=-1).reshape(-1, 2)
    velocities = velocities[np.hypot(velocities[:, 0], velocities[:, 1]) <= SEED_MAX_SPEED_M_S + 1e-9]
    # the best velocity for each grid point, then the best points, far enough apart; the points
    # of a lattice twice the separation apart bound the misfits worth summing whole
    stride = int(np.floor(2.0 * SEED_SEPARATION_M / SEED_GRID_M + 1e-9)) + 1
    lattice = np.arange(grid.shape[0]).reshape(axes[1].size, axes[0].size)[::stride, ::stride].ravel()
    best_v, point_cost = _kernels.couple_best(grid, velocities, float(geometry.tag_height_m), t_s[ia], t_s[ib],
                                              xyz[ia], xyz[ib], kappa[ia], measured, TWO_PI / wrap_rad,
                                              lattice, MAX_SEEDS)
    seeds: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
    for g in np.argsort(point_cost, kind="stable").tolist():
        if all(np.hypot(*(grid[g] - p)) >= SEED_SEPARATION_M for p, _ in seeds):
            seeds.append((grid[g].copy(), velocities[best_v[g]].copy()))
            if len(seeds) == MAX_SEEDS:
                break
    return seeds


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
