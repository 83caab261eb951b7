"""The published particle filter ([P1] section II-E, Algorithm 1, eqs. (18)-(43)).

A baseline, implemented as published. Particles live in the frame of the target, which is at
``T_ar = [0, 0]``; particle ``m`` is a user pose and arc radius:

- ``K_m`` the user's position, ``angle(V_m)`` the user's facing direction (``heading``, from +x,
  counter-clockwise), ``a_m`` the radius of the SCAN arc, ``w_m`` the weight (initially 1).

One iteration: SCAN (weights (20)-(24) from the pairwise cost (21), estimate (25)-(27)), TURN
(28)-(29), MOVE (30)-(35), then resampling (36)-(37) with jitter (38)-(43).

Choices the paper leaves open, documented here and nowhere improved upon:

- Prior (the paper only says "M randomly generated particles"): by default (``prior="box"``)
  the target is uniform in the paper's 20 m x 20 m search area in front of the user (x in
  [-10, 10], y in [0, 20] of the user's frame, as in section II-C), the facing direction
  uniform in [0, 2 pi), the radius uniform in [0.3, 0.7] m. ``prior="polar"`` draws the
  target's distance uniform in [0, 20] m and its bearing uniform in +-90 deg instead (more
  particles near the user); it exists to show how much the distance estimate owes to the
  prior (``comparisons/pf_montecarlo.py``).
- One frequency: the method assumes one continuous unwrapped phase per SCAN and MOVE. A SCAN
  with several channels (or gaps) uses its run with the most reads (``session.py``); ``N``
  reads are taken from it evenly spaced in time. A MOVE uses its range change stitched over
  the reader's hops (``Move.delta_range_m``), identical to ``phi_end - phi_start`` on one channel.
- No TURN between two SCANs: the headings are not updated (no jitter (29) either).
- MOVE: eq. (33) contradicts eq. (30) (see :func:`move_step`); the physics of (30) is followed.
- Root of the MOVE quadratic: see :func:`move_step`.
- A cost of exactly zero would divide by zero in (20); it is floored at the smallest positive
  float. The radius ``a`` is not constrained after jitter (42), as published.
- Weak SCANs (fewer reads than ``session.MIN_SCAN_READS``): the paper says nothing about them.
  A SCAN whose largest run holds the ``MIN_FIT_READS`` reads a single-scan fit needs is
  processed as published, its estimate only flagged weak. With fewer, eq. (21) has next to
  nothing to weigh by: there is no measurement update, the iteration is prediction only (its
  TURN and MOVE move the particles, no resampling), and the estimate (25)-(27) is read from the
  weights the last update left, flagged weak. Before any update the particles are the
  unweighted prior, which has no heaviest particle: the estimate's distance and bearing are
  null (and the target too when no SCAN of the walk could update).

The published estimator has no uncertainty. ``sigma_distance_m`` and ``sigma_bearing_deg`` of
the estimates are the weighted spread (standard deviation under the weights ``h``) of the
particles' distances and bearings: an uncertainty *report*, not part of the estimator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import ScanEstimate, TargetEstimate
from fg_rfid.handheld.scan_ls import SEARCH_BOX
from fg_rfid.handheld.session import MIN_FIT_READS, Move, Scan, Session
from fg_rfid.signal import TWO_PI, wavelength_m, wrap_deg, wrap_to_pi


@dataclass(frozen=True)
class ParticleFilterOptions:
    """Parameters of Algorithm 1; the defaults are the paper's (Tables I and II)."""

    n_particles: int = 1000  # M
    reads_per_scan: int = 20  # N
    s_xy_m: float = 0.05  # s_xy^jit, eq. (39)
    s_theta_deg: float = 3.0  # s_theta^jit, eq. (29)
    s_a_m: float = 0.05  # s_a^jit, eq. (42)
    radius_prior_m: tuple[float, float] = (0.3, 0.7)
    search_box: tuple[float, float, float, float] = SEARCH_BOX
    prior: str = "box"  # "box" or "polar", see the module's docstring
    #: Algorithm 1 stops once the estimated distance is below this; ``None`` never stops.
    distance_threshold_m: float | None = None


def subsample_scan(scan: Scan, n_reads: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(phase_rad, rot_rad, wavelength_m)`` of ``n_reads`` reads of the SCAN's largest run,
    evenly spaced (all of them when the run is shorter): the measurement set of eq. (18)."""
    idx = scan.largest_run()
    if idx.size > n_reads:
        idx = idx[np.round(np.linspace(0, idx.size - 1, n_reads)).astype(int)]
    return scan.phase_rad[idx], scan.rot_rad[idx], scan.wavelength_m[idx]


def device_positions(k_xy: NDArray[np.float64], heading_rad: NDArray[np.float64], radius_m: NDArray[np.float64],
                     rot_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Device positions ``Q_{m,n}`` (M, N, 2) of every particle during a SCAN (eq. 19)."""
    ang = heading_rad[:, None] + rot_rad[None, :]
    return np.stack([k_xy[:, 0, None] + radius_m[:, None] * np.cos(ang),
                     k_xy[:, 1, None] + radius_m[:, None] * np.sin(ang)], axis=-1)


def particle_cost(q_xy: NDArray[np.float64], phase_rad: NDArray[np.float64], wavelength: ArrayLike) -> NDArray[np.float64]:
    """``g_cost`` of eq. (21) for every particle (M,), from device positions (M, N, 2).

    ``Delta phi_ij - Delta |T_ar Q_m|_ij = e_i - e_j`` with ``e_n = phi_n - (4 pi/lambda) |Q_n|``
    (eqs. 22-23); the double sum over pairs equals ``N sum e^2 - (sum e)^2 = N sum (e - mean
    e)^2``, computed in O(N) per particle.
    """
    e = phase_rad[None, :] - 4.0 * np.pi / np.asarray(wavelength)[None, :] * np.linalg.norm(q_xy, axis=-1)
    centred = e - e.mean(axis=1, keepdims=True)
    return e.shape[1] * np.sum(centred**2, axis=1)


def normalised_weights(w: NDArray[np.float64], cost: NDArray[np.float64]) -> NDArray[np.float64]:
    """``h_m`` of eqs. (20) and (24): weight / cost, normalised to sum 1."""
    ratio = w / np.maximum(cost, np.finfo(float).tiny)
    total = ratio.sum()
    if not np.isfinite(total) or total <= 0:
        raise EstimationError("every particle has zero weight; the particle filter has collapsed")
    return ratio / total


def move_step(k_xy: NDArray[np.float64], heading_rad: NDArray[np.float64], radius_m: NDArray[np.float64],
              delta_phase_rad: float, wavelength: float) -> NDArray[np.float64]:
    """Step length of every particle from the MOVE's phase change (eqs. 30-34).

    The device starts at ``A = K + a Vu`` and walks along ``Vu`` to ``B``; the tag is at
    ``C = T_ar``. The measured change ``dphi = phi_end - phi_start`` is, by eq. (30) and the
    phase model (phase grows with distance), ``(4 pi / lambda)(|CB| - |CA|)``, so
    ``|CB| = |CA| + dphi lambda / (4 pi)``. The cosine law in triangle ABC then gives eq. (31),
    ``step^2 + R1 step + R2 = 0`` with ``R1 = -2 |CA| cos(CAB)`` (eq. 32) and
    ``R2 = |CA|^2 - |CB|^2 = -2 |CA| delta - delta^2``, ``delta = dphi lambda / (4 pi)``.
    The paper's eq. (33), ``R2 = 2 |CA| delta - delta^2``, follows only when dphi is
    ``(4 pi/lambda)(|CA| - |CB|)``, the opposite sign of its own eq. (30); we follow the
    physics, so a user walking at the tag (phase decreasing) gets a positive step.

    Root rule (the paper gives none): the smallest non-negative root, the first point along the
    heading at distance ``|CB|`` from the tag. When both roots are negative the step is 0; when
    the discriminant is negative no point on the heading is that far (or near), and the step is
    the point of closest approach ``-R1 / 2``, clipped at 0. ``|CB|`` is clipped at 0.

    Returns:
        ``step_m`` (M,), non-negative.
    """
    heading = np.stack([np.cos(heading_rad), np.sin(heading_rad)], axis=-1)
    a_xy = k_xy + radius_m[:, None] * heading  # eq. (34): A = K + a Vu, C = T_ar
    ca_norm = np.linalg.norm(a_xy, axis=-1)
    # cos(CAB) between the heading Vu and the direction A -> C = -A (eq. 34).
    cos_cab = np.sum(heading * -a_xy, axis=-1) / np.maximum(ca_norm, 1e-12)
    delta = delta_phase_rad * wavelength / (4.0 * np.pi)
    cb_norm = np.maximum(ca_norm + delta, 0.0)
    r1 = -2.0 * ca_norm * cos_cab  # eq. (32)
    r2 = ca_norm**2 - cb_norm**2  # eq. (33), physics-consistent sign
    disc = r1**2 - 4.0 * r2
    root = np.sqrt(np.maximum(disc, 0.0))
    low, high = (-r1 - root) / 2.0, (-r1 + root) / 2.0  # eq. (31)
    step = np.where(low >= 0.0, low, np.where(high >= 0.0, high, 0.0))
    return np.where(disc < 0.0, np.maximum(-r1 / 2.0, 0.0), step)


def resample_indices(h: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.int64]:
    """Indices ``t_m`` of the particles drawn by the uniform numbers ``r`` (eqs. 36-37), 0-based.

    ``C_df(m) = sum_{i<=m} h_i``; ``t = argmin_w (C_df(w) >= r)``.
    """
    cdf = np.cumsum(h)  # eq. (36)
    # eq. (37): the first index whose cumulative weight reaches r; the clip covers C_df(M) < 1
    # by rounding.
    return np.minimum(np.searchsorted(cdf, r, side="left"), h.size - 1)


class ParticleFilter:
    """Algorithm 1, one command at a time: ``scan()``, ``turn()``, ``move()``, repeated.

    Resampling (eqs. 36-43) ends each iteration: it runs at the end of ``move()``, or at the
    next ``scan()`` when an iteration had no MOVE.

    Args:
        params: the algorithm's parameters.
        seed: seed of the filter's random numbers; equal seeds give equal results.
    """

    def __init__(self, params: ParticleFilterOptions = ParticleFilterOptions(), seed: int = 0):
        self.params = params
        self.rng = np.random.default_rng(seed)
        m = params.n_particles
        x0, x1, y0, y1 = params.search_box
        # Prior: the target in the user's frame (uniform in the search box, or in distance and
        # bearing), random facing.
        if params.prior == "box":
            rel = np.stack([self.rng.uniform(x0, x1, m), self.rng.uniform(y0, y1, m)], axis=-1)
        elif params.prior == "polar":
            r, b = self.rng.uniform(0.0, y1, m), self.rng.uniform(-np.pi / 2, np.pi / 2, m)
            rel = np.stack([-r * np.sin(b), r * np.cos(b)], axis=-1)
        else:
            raise EstimationError(f"unknown particle prior {params.prior!r}: use box or polar")
        self.heading = self.rng.uniform(0.0, TWO_PI, m)
        # The user frame faces +y; rotate by (heading - pi/2) into the target frame, K = -R rel.
        c, s = np.cos(self.heading - np.pi / 2), np.sin(self.heading - np.pi / 2)
        self.k_xy = -np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]], axis=-1)
        self.radius = self.rng.uniform(*params.radius_prior_m, m)
        self.w = np.ones(m)
        self.h: NDArray[np.float64] | None = None
        self._pending_resample = False
        self.n_scans = 0
        # Each particle's pose at the first SCAN (its lineage's), to place the target in the
        # first_scan frame.
        self.k_first: NDArray[np.float64] | None = None
        self.heading_first: NDArray[np.float64] | None = None

    # -- commands ---------------------------------------------------------------------------

    def scan_measurements(self, phase_rad: ArrayLike, rot_rad: ArrayLike, wavelength: ArrayLike,
                          scan_index: int | None = None, t_ns: int = 0) -> ScanEstimate:
        """SCAN with the measurement set of eq. (18): weights (20)-(24), estimate (25)-(27).

        Args:
            phase_rad: unwrapped phase of the N reads (one channel).
            rot_rad: their rotations relative to the SCAN's start (eq. 8).
            wavelength: their wavelength (scalar or (N,)).
            scan_index: the SCAN's number for the estimate; default the count so far.
            t_ns: time of the estimate (the SCAN's end).
        """
        if self._pending_resample:
            self.resample()
        phase = np.asarray(phase_rad, dtype=float)
        rot = np.asarray(rot_rad, dtype=float)
        lam = np.broadcast_to(np.asarray(wavelength, dtype=float), phase.shape)
        if phase.size < 2:
            raise EstimationError("a SCAN needs at least 2 reads for the particle weights")
        q = device_positions(self.k_xy, self.heading, self.radius, rot)  # eq. (19)
        self.h = normalised_weights(self.w, particle_cost(q, phase, lam))  # eqs. (20)-(24)
        self._pending_resample = True
        if self.k_first is None:
            self.k_first, self.heading_first = self.k_xy.copy(), self.heading.copy()
        index = self.n_scans if scan_index is None else scan_index
        self.n_scans += 1
        return self.estimate(index, t_ns)

    def scan(self, scan: Scan) -> ScanEstimate:
        """SCAN from a session's :class:`Scan` (its largest run, ``N`` reads evenly spaced).

        A weak SCAN is weighed as published when its largest run has ``MIN_FIT_READS`` reads;
        with fewer there is no update (:meth:`scan_without_update`). Either way its estimate is
        flagged weak (see the module's docstring).
        """
        phase, rot, lam = subsample_scan(scan, self.params.reads_per_scan)
        t_ns = int(scan.t_end_ns)
        if phase.size < MIN_FIT_READS:
            estimate = self.scan_without_update(scan.index, t_ns)
        else:
            estimate = self.scan_measurements(phase, rot, lam, scan_index=scan.index, t_ns=t_ns)
        estimate.weak = scan.weak or phase.size < MIN_FIT_READS
        return estimate

    def scan_without_update(self, scan_index: int | None = None, t_ns: int = 0) -> ScanEstimate:
        """A SCAN with too few reads to weigh by: no measurement update, this iteration is
        prediction only. The estimate (25)-(27) is read from the weights the last update left
        (carried through resampling by eq. (43)); before any update its distance and bearing are
        null, since the unweighted prior has no heaviest particle.

        Args:
            scan_index: the SCAN's number for the estimate; default the count so far.
            t_ns: time of the estimate (the SCAN's end).
        """
        if self._pending_resample:
            self.resample()  # the previous iteration ends as published
        if self.k_first is None:
            self.k_first, self.heading_first = self.k_xy.copy(), self.heading.copy()
        index = self.n_scans if scan_index is None else scan_index
        self.n_scans += 1
        if self.h is None:
            return ScanEstimate(scan=int(index), t_ns=int(t_ns), distance_m=None, bearing_deg=None)
        self.h = self.w / self.w.sum()
        return self.estimate(index, t_ns)

    def turn(self, turn_rad: float) -> None:
        """TURN: ``angle(Vu) = angle(V) + turn + theta_jit`` (eqs. 28-29)."""
        jitter = self.rng.normal(0.0, np.radians(self.params.s_theta_deg), self.heading.size)
        self.heading = self.heading + turn_rad + jitter

    def move_phase(self, delta_phase_rad: float, wavelength: float) -> None:
        """MOVE from the step's phase change ``phi_end - phi_start`` (eqs. 30-35), then resample."""
        if np.isfinite(delta_phase_rad):
            step = move_step(self.k_xy, self.heading, self.radius, float(delta_phase_rad), float(wavelength))
            self.k_xy = self.k_xy + step[:, None] * np.stack([np.cos(self.heading), np.sin(self.heading)], axis=-1)  # eq. (35)
        if self._pending_resample:
            self.resample()

    def move(self, move: Move) -> None:
        """MOVE from a session's :class:`Move`.

        The phase change is the step's range change ``move.delta_range_m`` expressed at the
        wavelength of its main channel: with one channel that is exactly ``phi_end -
        phi_start``; when the reader hopped during the step it is stitched over the hops (see
        :class:`Move`), since one channel alone would cover only part of the step. A MOVE
        without two reads of the target carries no step; the particles stay put.
        """
        if not np.isfinite(move.delta_range_m):
            self.move_phase(float("nan"), float("nan"))
            return
        lam = float(wavelength_m(move.move_frequency_hz))
        self.move_phase(4.0 * np.pi / lam * move.delta_range_m, lam)

    # -- estimate ---------------------------------------------------------------------------

    def estimate(self, scan_index: int = 0, t_ns: int = 0) -> ScanEstimate:
        """The heaviest particle's distance and bearing (eqs. 25-27), with the weighted spread."""
        if self.h is None:
            raise EstimationError("no SCAN yet: the particle filter has no estimate")
        b = int(np.argmax(self.h))  # eq. (25)
        distance = np.linalg.norm(self.k_xy, axis=-1)  # eq. (26), per particle
        # eq. (27): angle(K -> T_ar) - angle(V); CCW-positive, so a target to the left is positive.
        bearing = wrap_to_pi(np.arctan2(-self.k_xy[:, 1], -self.k_xy[:, 0]) - self.heading)
        spread_d = _weighted_std(distance, self.h)
        spread_b = _weighted_std(wrap_to_pi(bearing - bearing[b]), self.h)
        return ScanEstimate(
            scan=int(scan_index), t_ns=int(t_ns), distance_m=float(distance[b]),
            bearing_deg=float(wrap_deg(np.degrees(bearing[b]))),
            sigma_distance_m=spread_d, sigma_bearing_deg=float(np.degrees(spread_b)),
        )

    def target_first_scan(self) -> TargetEstimate:
        """The target in the frame of the user at the first SCAN (user at the origin, facing +y),
        from the heaviest particle's pose at the first SCAN; sigmas are the weighted spread."""
        if self.h is None or self.k_first is None or self.heading_first is None:
            raise EstimationError("no SCAN yet: the particle filter has no estimate")
        rel = -self.k_first
        ang = self.heading_first - np.pi / 2
        c, s = np.cos(-ang), np.sin(-ang)
        x, y = c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]
        b = int(np.argmax(self.h))
        return TargetEstimate(x=float(x[b]), y=float(y[b]), sigma_x=_weighted_std(x, self.h),
                              sigma_y=_weighted_std(y, self.h), frame="first_scan")

    # -- resampling ---------------------------------------------------------------------------

    def resample(self) -> None:
        """Ends an iteration: resampling by the cumulative weights (36)-(37), jitter (38)-(42),
        ``w = h`` (43). ``move()`` calls it, and so does the next ``scan()`` after an iteration
        without a MOVE; a caller may end an iteration itself.

        Raises:
            EstimationError: no SCAN has weighed the particles yet.
        """
        if self.h is None:
            raise EstimationError("no SCAN yet: the particle filter has no weights to resample by")
        p, m = self.params, self.h.size
        t = resample_indices(self.h, self.rng.uniform(0.0, 1.0, m))
        self.k_xy = self.k_xy[t] + self.rng.normal(0.0, p.s_xy_m, (m, 2))  # eqs. (38)-(39)
        self.heading = self.heading[t]  # eq. (40)
        self.radius = self.radius[t] + self.rng.normal(0.0, p.s_a_m, m)  # eqs. (41)-(42)
        self.w = self.h[t]  # eq. (43)
        if self.k_first is not None and self.heading_first is not None:
            self.k_first, self.heading_first = self.k_first[t], self.heading_first[t]
        self._pending_resample = False

    def finished(self, estimate: ScanEstimate) -> bool:
        """Algorithm 1's stop: the estimated distance is below the threshold."""
        thr = self.params.distance_threshold_m
        return thr is not None and estimate.located and estimate.distance_m < thr


def _weighted_std(values: NDArray[np.float64], weights: NDArray[np.float64]) -> float:
    mean = np.sum(weights * values)
    return float(np.sqrt(max(np.sum(weights * (values - mean) ** 2), 0.0)))


def run_particle_filter(session: Session, params: ParticleFilterOptions = ParticleFilterOptions(),
                        seed: int = 0) -> tuple[list[ScanEstimate], TargetEstimate | None]:
    """Runs Algorithm 1 over a whole session; one estimate per SCAN.

    Every SCAN is processed (the distance threshold of Algorithm 1 only matters in a closed
    loop, where ``guide`` uses :meth:`ParticleFilter.finished`).

    Returns:
        ``(estimates, target)``: the estimate after every SCAN, relative to the user at it, and
        the target in the first SCAN's frame (``None`` when no SCAN could weigh the particles).
    """
    pf = ParticleFilter(params, seed)
    estimates = []
    for it in session.iterations:
        estimates.append(pf.scan(it.scan))
        if it.turn is not None:
            pf.turn(it.turn.turn_rad)
        if it.move is not None:
            pf.move(it.move)
    return estimates, pf.target_first_scan() if pf.h is not None else None
