"""Single-scan least squares ([P1] section II-B, eqs. (9)-(15)).

In the frame of the user at a SCAN (user ``U`` at the origin facing +y), the device at read
``i`` is on a circle of radius ``a`` (eq. 9)::

    P_i(a) = [-a sin(rot_i), a cos(rot_i)]

and the target is the point whose predicted pairwise phase differences best match the measured
ones (eqs. 10-13). The radius is not known; it is assumed (``DEFAULT_RADIUS_M``). Section II-C
shows that the bearing barely depends on the assumed radius and the distance strongly does
(``comparisons/radius_study.py`` reproduces that).

With the per-read residual ``e_i = phi_i - (4 pi / lambda_i) |T - P_i|`` the pairwise term of
eq. (11) is ``e_i - e_j``. Only reads of one run (one channel, see ``session.py``) share an
offset, so pairs are formed within runs only. The cost is minimised from several starts,
because in a bounded box it is not convex: the best cells of a coarse polar grid seed the local
solves. Two solvers minimise it: ipopt (casadi), the published baseline's (``--method scan``),
and damped Newton steps on the cost's exact Hessian within the box (``fg_rfid._kernels.scan_fit``),
which the factor graph's first SCAN uses to seed its hypotheses. They find the same minima
(within 2e-7 m on the 169 SCANs of eight scenarios times four seeds; a test holds them to it);
ipopt builds a solver per problem size, a quarter of a second each, the compiled one nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fg_rfid import _kernels
from fg_rfid.errors import EstimationError
from fg_rfid.estimate import ScanEstimate, TargetEstimate
from fg_rfid.handheld.session import MIN_FIT_READS, Scan, Session
from fg_rfid.signal import wrap_deg

if TYPE_CHECKING:
    import casadi as ca

#: Assumed radius of the SCAN arc. The paper's simulations use a true radius of 0.5 m, an
#: adult's forearm plus the device; Section II-C shows the bearing does not depend on it.
DEFAULT_RADIUS_M = 0.5
#: The paper's bounded search area (section II-C): 20 m x 20 m in front of the user, the reading
#: range of passive UHF tags. ``(x_min, x_max, y_min, y_max)`` in the user frame.
SEARCH_BOX = (-10.0, 10.0, 0.0, 20.0)
#: Polar grid whose best local minima seed the local solves.
_GRID_BEARINGS_DEG = np.arange(-180.0, 180.0, 3.0)
_GRID_DISTANCES_M = np.geomspace(0.25, 40.0, 48)
N_STARTS = 4


@dataclass
class ScanFit:
    """The least-squares target of one SCAN, in the user's frame at that SCAN."""

    x_m: float
    y_m: float
    distance_m: float
    bearing_deg: float
    cost: float
    radius_m: float

    @property
    def target_xy(self) -> NDArray[np.float64]:
        return np.array([self.x_m, self.y_m])


def device_positions(rot_rad: ArrayLike, radius_m: float) -> NDArray[np.float64]:
    """Device positions (n, 2) on the SCAN arc, user frame (eq. 9)."""
    rot = np.asarray(rot_rad, dtype=float)
    return np.stack([-radius_m * np.sin(rot), radius_m * np.cos(rot)], axis=-1)


def bearing_deg(x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
    """Bearing of a target at ``(x, y)`` in the user frame, degrees in ``(-180, 180]``.

    eq. (15): ``A = angle(UT) - pi/2``, the angle from the facing direction +y, counter-clockwise
    positive, so a target to the left (x < 0) has a positive bearing, as the contract says.
    """
    return wrap_deg(np.degrees(np.arctan2(y_m, x_m) - np.pi / 2))


def _run_matrix(run: NDArray[np.int64]) -> NDArray[np.float64]:
    """One-hot (n, runs) matrix of the runs, with empty runs dropped."""
    _, inverse = np.unique(run, return_inverse=True)
    m = np.zeros((run.size, int(inverse.max()) + 1))
    m[np.arange(run.size), inverse.ravel()] = 1.0
    return m


def scan_cost(
    target_xy: ArrayLike,
    phase_rad: ArrayLike,
    rot_rad: ArrayLike,
    wavelength_m: ArrayLike,
    radius_m: float,
    run: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Cost (11) of candidate targets ``target_xy`` (..., 2), pairs within each run only.

    Computed in O(N) per candidate (see :func:`pairwise_cost`).
    """
    phase = np.asarray(phase_rad, dtype=float)
    run_ids = np.zeros(phase.size, dtype=np.int64) if run is None else np.asarray(run)
    t = np.asarray(target_xy, dtype=float)
    p = device_positions(rot_rad, radius_m)
    d = np.linalg.norm(t[..., None, :] - p, axis=-1)
    e = phase - 4.0 * np.pi / np.asarray(wavelength_m, dtype=float) * d
    return pairwise_cost(e, _run_matrix(run_ids))


def pairwise_cost(residual: NDArray[np.float64], run_matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """``sum over runs, pairs i<j in the run, of (e_i - e_j)^2`` for residuals (..., n).

    The double sum over pairs is O(N^2); it equals ``N sum e^2 - (sum e)^2`` per run, which in
    turn equals ``N sum (e - mean e)^2``: that form is O(N) and free of the cancellation the
    first suffers when the residuals carry a large common offset.
    """
    counts = run_matrix.sum(axis=0)
    means = (residual @ run_matrix) / counts
    centred = residual - means @ run_matrix.T
    return (centred**2) @ run_matrix @ counts


def _round_up(value: int, step: int) -> int:
    return -(-value // step) * step


@lru_cache(maxsize=64)
def _ipopt_solver(n: int, runs: int) -> ca.Function:
    """An ipopt solver of cost (11) for ``n`` reads in ``runs`` runs; data enter as parameters."""
    # casadi loads here, at the first ipopt fit: the particle filter and the factor graph import
    # this module and start without it
    import casadi as ca

    x = ca.SX.sym("x", 2)
    phase, k, px, py = (ca.SX.sym(name, n) for name in ("phase", "k", "px", "py"))
    m = ca.SX.sym("m", n, runs)
    counts = ca.SX.sym("counts", runs)
    # eq. (13): predicted round-trip phase (4 pi / lambda) |T - P_i|; e_i its residual. The
    # 1e-12 m^2 keeps the range's gradient finite when a degenerate fit of a few reads puts the
    # target on the arc itself (ipopt then warns of NaN on stderr); a range of 0.1 m moves 5e-12 m.
    d = ca.sqrt((x[0] - px) ** 2 + (x[1] - py) ** 2 + 1e-12)
    e = phase - k * d
    means = ca.mtimes(m.T, e) / counts
    centred = e - ca.mtimes(m, means)
    # eq. (11) in O(N): per run, sum over pairs (e_i - e_j)^2 = N sum (e - mean e)^2.
    cost = ca.dot(ca.mtimes(m.T, centred**2), counts)
    p = ca.vertcat(phase, k, px, py, ca.vec(m), counts)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12,
            "ipopt.acceptable_tol": 1e-9, "ipopt.max_iter": 200}
    return ca.nlpsol(f"scan_ls_{n}_{runs}", "ipopt", {"x": x, "p": p, "f": cost}, opts)


def _ipopt_fits(seeds: list[NDArray[np.float64]], centred_phase: NDArray[np.float64], k: NDArray[np.float64],
                p_dev: NDArray[np.float64], m: NDArray[np.float64], lower: NDArray[np.float64],
                upper: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """The local minimum of cost (11) from each seed, by ipopt."""
    # Building an ipopt solver costs tens of milliseconds, solving one a few: solvers are built
    # for sizes rounded up (reads to 64, runs to 8) and the data padded with reads that cost
    # nothing whatever the target (wavenumber 0, phase 0, in a run of their own, far from the
    # target so that the range stays smooth); empty runs get a count of 1 (no members, no cost).
    n, n_pad, runs_pad = centred_phase.size, _round_up(centred_phase.size, 64), _round_up(m.shape[1] + 1, 8)
    solver = _ipopt_solver(n_pad, runs_pad)
    pad = n_pad - n
    m_pad = np.zeros((n_pad, runs_pad))
    m_pad[:n, : m.shape[1]] = m
    m_pad[n:, m.shape[1]] = 1.0
    counts_pad = np.maximum(m_pad.sum(axis=0), 1.0)
    far = np.full(pad, 1e3)
    params = np.concatenate([centred_phase, np.zeros(pad), k, np.zeros(pad), p_dev[:, 0], far, p_dev[:, 1], far,
                             m_pad.ravel(order="F"), counts_pad])
    return [np.asarray(solver(x0=seed, p=params, lbx=lower, ubx=upper)["x"]).ravel() for seed in seeds]


#: The local solvers of :func:`fit_scan`.
SOLVERS = ("ipopt", "newton")


def fit_scan(
    phase_rad: ArrayLike,
    rot_rad: ArrayLike,
    wavelength_m: ArrayLike,
    radius_m: float = DEFAULT_RADIUS_M,
    run: ArrayLike | None = None,
    bounds: tuple[float, float, float, float] | None = SEARCH_BOX,
    n_starts: int = N_STARTS,
    solver: str = "newton",
) -> ScanFit:
    """The target minimising cost (11) for an assumed radius (eq. 10).

    Args:
        phase_rad: unwrapped phase of each read (n,).
        rot_rad: device rotation of each read relative to the SCAN's start (n,), eq. (8).
        wavelength_m: wavelength of each read (n,).
        radius_m: assumed radius ``a`` of the arc.
        run: run of each read (phase is compared within a run only); ``None``: one run.
        bounds: search box ``(x_min, x_max, y_min, y_max)`` in the user frame, default the
            paper's 20 m x 20 m in front of the user; ``None`` searches unbounded.
        n_starts: local solves, seeded from the best local minima of a polar grid.
        solver: ``newton`` (compiled damped Newton within the box) or ``ipopt`` (casadi); the
            same minima, the first without a solver to build.

    Returns:
        The target, its distance (eq. 14), bearing (eq. 15) and the minimised cost.

    Raises:
        EstimationError: fewer than 3 reads in any one run, or no local solve succeeded.
    """
    if solver not in SOLVERS:
        raise EstimationError(f"the single-scan solver must be one of {', '.join(SOLVERS)}, not {solver!r}")
    phase = np.asarray(phase_rad, dtype=float)
    rot = np.asarray(rot_rad, dtype=float)
    lam = np.broadcast_to(np.asarray(wavelength_m, dtype=float), phase.shape)
    run_ids = np.zeros(phase.size, dtype=np.int64) if run is None else np.asarray(run, dtype=np.int64)
    if phase.size == 0 or np.unique(run_ids, return_counts=True)[1].max() < MIN_FIT_READS:
        raise EstimationError(
            f"a scan needs at least {MIN_FIT_READS} reads on one channel to fit a target, it has {phase.size}")
    m = _run_matrix(run_ids)
    counts = m.sum(axis=0)
    # Runs of one read add nothing to (11) (no pairs); keep them, they are harmless.
    k = 4.0 * np.pi / lam
    p_dev = device_positions(rot, radius_m)

    # Seeds: local minima of the cost on a polar grid clipped to the box.
    b, r = np.meshgrid(np.radians(_GRID_BEARINGS_DEG), _GRID_DISTANCES_M, indexing="ij")
    grid = np.stack([-r * np.sin(b), r * np.cos(b)], axis=-1)
    # Compiled (the grid is some 6000 cells by every read): pairwise_cost at every cell.
    runs = np.unique(run_ids, return_inverse=True)[1].ravel().astype(np.int64)
    px, py = np.ascontiguousarray(p_dev[:, 0]), np.ascontiguousarray(p_dev[:, 1])
    cost_grid = _kernels.scan_grid_cost(np.ascontiguousarray(grid[..., 0]).ravel(), np.ascontiguousarray(grid[..., 1]).ravel(),
                                        phase, k, px, py, runs, m.shape[1]).reshape(grid.shape[:2])
    if bounds is not None:
        x0, x1, y0, y1 = bounds
        inside = (grid[..., 0] >= x0) & (grid[..., 0] <= x1) & (grid[..., 1] >= y0) & (grid[..., 1] <= y1)
        cost_grid = np.where(inside, cost_grid, np.inf)
    # Bearings wrap around; distances do not.
    padded = np.pad(np.pad(cost_grid, ((1, 1), (0, 0)), mode="wrap"), ((0, 0), (1, 1)), constant_values=np.inf)
    nb, nd = cost_grid.shape
    neighbours = np.stack([padded[1 + i:1 + i + nb, 1 + j:1 + j + nd]
                           for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)])
    local = np.isfinite(cost_grid) & (cost_grid <= neighbours.min(axis=0))
    order = np.argsort(np.where(local, cost_grid, np.inf), axis=None)[:n_starts]
    seeds = [grid.reshape(-1, 2)[i] for i in order if np.isfinite(cost_grid.ravel()[i])]
    if not seeds:
        seeds = [grid.reshape(-1, 2)[int(np.argmin(cost_grid))]]

    # The phase relative to each run's mean: the cost ignores a run's offset, and the solve's
    # arithmetic stays near zero.
    centred_phase = phase - (m @ ((phase @ m) / counts))
    lower, upper = ((np.full(2, -np.inf), np.full(2, np.inf)) if bounds is None
                    else (np.array([bounds[0], bounds[2]]), np.array([bounds[1], bounds[3]])))
    if solver == "ipopt":
        solutions = _ipopt_fits(seeds, centred_phase, k, p_dev, m, lower, upper)
    else:
        solutions = [np.array(_kernels.scan_fit(float(seed[0]), float(seed[1]), centred_phase, k, px, py, runs,
                                                m.shape[1], lower, upper)) for seed in seeds]
    best: tuple[float, NDArray[np.float64]] | None = None
    for xy in solutions:
        cost = float(pairwise_cost(phase - k * np.linalg.norm(xy - p_dev, axis=-1), m))
        if np.all(np.isfinite(xy)) and np.isfinite(cost) and (best is None or cost < best[0]):
            best = (cost, xy)
    if best is None:
        raise EstimationError("the single-scan least squares found no finite solution")
    cost, (x, y) = best
    return ScanFit(x_m=float(x), y_m=float(y), distance_m=float(np.hypot(x, y)),  # eq. (14)
                   bearing_deg=float(bearing_deg(x, y)), cost=cost, radius_m=float(radius_m))


def fit_session_scan(scan: Scan, radius_m: float = DEFAULT_RADIUS_M, **options) -> ScanFit:
    """:func:`fit_scan` on one SCAN of a session."""
    return fit_scan(scan.phase_rad, scan.rot_rad, scan.wavelength_m, radius_m=radius_m, run=scan.run, **options)


def locate_scans(session: Session, radius_m: float = DEFAULT_RADIUS_M, solver: str = "ipopt",
                 **options) -> tuple[list[ScanEstimate], TargetEstimate | None]:
    """Method ``scan``: one independent least-squares estimate per SCAN, by ipopt (casadi) unless
    ``solver`` says ``newton`` (:func:`fit_scan`).

    Every SCAN is fitted on its own with the assumed radius (default 0.5 m); nothing is carried
    from one SCAN to the next, and there is no uncertainty (sigmas are null). The target in the
    ``first_scan`` frame is the first SCAN's fit: moving it to a later SCAN would need the step
    lengths, which a single-scan method does not estimate.

    A weak SCAN (``Scan.weak``) is fitted as any other when it can be and its estimate flagged
    weak. A SCAN that cannot be fitted (no run of ``MIN_FIT_READS`` reads, or no finite
    solution) has nothing a single-scan method could say: its estimate is weak with a null
    distance and bearing, and when it is the first SCAN the target is null too, since no other
    SCAN's fit is in the first SCAN's frame.

    Returns:
        ``(estimates, target)``; ``target`` is ``None`` when the first SCAN has no fit.
    """
    estimates = []
    fits: list[ScanFit | None] = []
    for scan in session.scans:
        try:
            fit: ScanFit | None = fit_session_scan(scan, radius_m=radius_m, solver=solver, **options)
        except EstimationError:
            fit = None
        fits.append(fit)
        estimates.append(ScanEstimate(scan=scan.index, t_ns=int(scan.t_end_ns),
                                      distance_m=None if fit is None else fit.distance_m,
                                      bearing_deg=None if fit is None else fit.bearing_deg,
                                      weak=scan.weak or fit is None))
    first = fits[0] if fits else None
    return estimates, None if first is None else TargetEstimate(x=first.x_m, y=first.y_m, frame="first_scan")
