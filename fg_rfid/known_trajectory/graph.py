"""Locating a static tag read by an antenna that moves on a known trajectory (rail, robot, tracker).

Model (docs/contract.md section 1), for read ``i`` on channel ``c`` (antenna port, carrier frequency)
taken at path length ``s_i`` along the antenna's trajectory::

    phase_i = (4 pi / lambda_i) ||p - a(t_i)|| + o_c + m(s_i) + e_cell + w_i     (mod 2 pi)

- ``a(t_i)``: the antenna phase centre at the read's time, interpolated from ``/device/pose``.
- ``o_c``: the unknown phase offset of the channel.
- ``m(s)``: the multipath phase error. Reflections add a phase error that depends on where the
  antenna is and hardly on the carrier (the eight channels of a reader span a few MHz, so a few
  metres of extra path change the multipath phase by a fraction of a radian across them), and
  that varies smoothly along the path. It is a stationary first-order Gauss-Markov
  (Ornstein-Uhlenbeck) process along ``s``, shared by the channels of one antenna port: states
  at knots every ``knot_spacing_m`` joined by a chain of priors (``fg_rfid.factors``). The
  estimate is then the generalised least-squares one under correlated errors, and its
  covariance counts that correlation instead of treating thousands of reads as independent.
  On the AdaRF rail recordings this is what makes the difference (median error 0.09 m without
  it, about 0.055 m with it).
- ``e_cell``: an error shared by the reads of one *cell* (one channel at one knot), standard
  deviation ``sigma_cell``; ``w_i``: read noise, ``sigma_read``. A cell enters the graph as the
  circular mean of its reads' residuals, with variance ``sigma_cell^2 + sigma_read^2 / n``.

A *look* is one factor: the cells of one knot (what the antenna saw from one place, on every
channel). Its reads share their multipath, so a look wrecked by a deep fade is downweighted as a
whole by a Huber kernel whose threshold is a chi-square quantile for the look's cell count.

Phase residuals are wrapped (``wrap_to_pi``), not unwrapped per channel: wrapping assumes
nothing about how far the antenna moved between two reads of a channel (a gap, a hop sequence
that comes back to a channel seconds later, a fast pass), and where an unwrap goes wrong it
leaves a 2 pi step over the rest of the channel that no offset absorbs, while a wrapped
residual is only wrong where the data are. On the AdaRF rail (stops 2 cm apart, under an
eighth of a wavelength) unwrapping would be safe too; the choice is for the trajectories where
it is not.

Noise, all from the data: ``sigma_read`` is the pooled scatter of reads about their cell's
circular mean; the multipath standard deviation is the evidence (type-II likelihood) fixed
point ``sigma_m^2 u'K^-1u / gamma`` of the fitted states; ``sigma_cell`` makes the robust
chi-square of the cells equal its degrees of freedom; and since what the multipath process
leaves is still correlated along the path on real recordings, ``sigma_cell`` is widened to the
long-run variance of an AR(1) with the residuals' lag-one correlation.

Pipeline: (1) seeds: where ``/device/pose`` carries the antenna's boresight (a robot), the
reads far below their port's strongest are dropped and a beam-weighted coherence search in the
strongest reads' beam gives the seeds (``fg_rfid.known_trajectory.coherence.beam_search``);
otherwise (a rail) a grid search over the setup's ``area`` of the phase coherence
``sum_c |sum_cells S exp(-j k d)|`` (the channel offsets eliminated analytically), where
``area`` settles the mirror ambiguity of a straight aperture; (2) with a boresight, the reads
taken with the seed outside the beam are dropped; (3) GTSAM Levenberg-Marquardt from the best
few seeds, keeping the lowest cost inside the area; (4) the noise estimated and the graph
re-solved, twice; (5) the tag's marginal covariance from ``gtsam.Marginals``; (6) with a
boresight, the other side of the pass as a second hypothesis
(``fg_rfid.known_trajectory.mirror``).

Height: an antenna on a straight line only sees a tag's distance from that line, so a rail
cannot tell a tag's height from its distance: a Point3 tag is unobservable along the circle
around the rail. A tag is a Point2 at the antenna's mean height (or ``tag_z_m``, when it is
known) unless the antennas read it from heights at least ``min_height_span_m`` apart (several
antennas on one platform, docs/contract.md section 4): then it is a Point3 with a weak prior on z,
and one offset per antenna port and carrier keeps each antenna's own phase centre and cable.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import O, T, U
from numpy.typing import NDArray
from scipy.optimize import brentq
from scipy.stats import chi2

from fg_rfid.errors import EstimationError
from fg_rfid.factors import make_gauss_markov_factor, make_phase_factor
from fg_rfid.known_trajectory.coherence import (
    beam_search,
    coherence_grid,
    coherence_peaks,
    read_amplitude,
    strong_reads,
)
from fg_rfid.known_trajectory.looks import Looks, group_looks, scaled_phase, usable_reads
from fg_rfid.known_trajectory.mirror import (
    STRAIGHT_RMS_M,
    SideHypothesis,
    mirror_across,
    mixture_covariance,
    side_log_odds,
    straight_line,
)
from fg_rfid.known_trajectory.options import MIN_CELL_SIGMA_RAD, KnownTrajectoryOptions, NoiseLevels, RobustKernel
from fg_rfid.known_trajectory.track import AntennaTrack
from fg_rfid.recording import DevicePoses, TagReads
from fg_rfid.signal import TWO_PI, wavelength_m, wrap_to_pi

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass
class KnownTrajectoryFit:
    """What the estimator found.

    Attributes:
        position: the tag, ``(2,)``, or ``(3,)`` with ``free_z``.
        covariance: its marginal covariance, ``(2, 2)`` or ``(3, 3)``.
        noise: the estimated noise levels.
        offsets_rad: (port, frequency_hz) -> estimated phase offset.
        starts: the coherence peaks the solver started from.
        cost: the graph's final error.
        n_reads: reads used.
        n_cells: cells (independent measurements) used.
        downweighted_looks: looks the robust kernel gave a weight below 1.
        other_side: the mirror image across a straight pass, with its probability, where the
            poses carry the boresight and the pass is straight.
        ambiguous: the other side's probability exceeds ``ambiguous_probability``;
            ``covariance`` is then the two places' mixture.
    """

    position: FloatArray
    covariance: FloatArray
    noise: NoiseLevels
    offsets_rad: dict[tuple[int, float], float]
    starts: list[FloatArray]
    cost: float
    n_reads: int
    n_cells: int
    downweighted_looks: int
    other_side: SideHypothesis | None = None
    ambiguous: bool = False


# -- the factor graph -------------------------------------------------------------------------------


def _cell_sigmas(size: FloatArray, noise: NoiseLevels) -> FloatArray:
    return np.maximum(np.sqrt(noise.cell_rad**2 + noise.read_rad**2 / size), MIN_CELL_SIGMA_RAD)


def _look_noise(size: FloatArray, noise: NoiseLevels, options: KnownTrajectoryOptions) -> gtsam.noiseModel.Base:
    base = gtsam.noiseModel.Diagonal.Sigmas(_cell_sigmas(size, noise))
    if options.robust is RobustKernel.NONE:
        return base
    threshold = float(np.sqrt(chi2.ppf(options.robust_quantile, size.size)))
    mest = gtsam.noiseModel.mEstimator
    kernel = (mest.Huber if options.robust is RobustKernel.HUBER else mest.Cauchy).Create(threshold)
    return gtsam.noiseModel.Robust.Create(kernel, base)


@dataclass
class _Graph:
    graph: gtsam.NonlinearFactorGraph
    look_factors: list[gtsam.CustomFactor]
    look_noise: list[gtsam.noiseModel.Base]
    chain_factors: list[gtsam.CustomFactor]
    noise: NoiseLevels


def _build_graph(looks: Looks, noise: NoiseLevels, options: KnownTrajectoryOptions) -> _Graph:
    dim = 3 if options.free_z else 2
    graph = gtsam.NonlinearFactorGraph()
    look_factors, look_noise = [], []
    for j, reads in enumerate(looks.reads):
        present = np.unique(looks.read_channel[j])
        keys = [O(int(c)) for c in present]
        coefficients: list[float | FloatArray] = [(looks.read_channel[j] == c).astype(float) for c in present]
        if options.multipath:
            # m(s) = multipath_rad * u(s), with u a unit Gauss-Markov chain.
            keys.append(U(j))
            coefficients.append(noise.multipath_rad)
        model = _look_noise(looks.cell_size[j], noise, options)
        factor = make_phase_factor(T(0), keys, reads, model, coefficients, dim, cell=looks.read_cell[j])
        graph.add(factor)
        look_factors.append(factor)
        look_noise.append(model)
    chain_factors = []
    if options.multipath:
        for port in np.unique(looks.knot_port):
            knots = np.flatnonzero(looks.knot_port == port)
            knots = knots[np.argsort(looks.knot_s[knots])]
            decay = np.exp(-np.diff(looks.knot_s[knots]) / options.multipath_length_m)
            chain_factors.append(make_gauss_markov_factor([U(int(j)) for j in knots], decay))
            graph.add(chain_factors[-1])
    if options.free_z:
        loose = 1e3  # no information on x and y: only the height has a prior
        sigmas = np.array([loose, loose, options.z_prior_sigma_m])
        graph.add(
            gtsam.PriorFactorPoint3(
                T(0), gtsam.Point3(0.0, 0.0, looks.tag_z_m), gtsam.noiseModel.Diagonal.Sigmas(sigmas)
            )
        )
    return _Graph(graph, look_factors, look_noise, chain_factors, noise)


def _initial_values(looks: Looks, start: FloatArray, options: KnownTrajectoryOptions) -> gtsam.Values:
    values = gtsam.Values()
    z = float(start[2]) if start.size == 3 else looks.tag_z_m
    if options.free_z:
        values.insert(T(0), gtsam.Point3(start[0], start[1], z))
    else:
        z = looks.tag_z_m
        values.insert(T(0), gtsam.Point2(start[0], start[1]))
    a = looks.cell_antenna_xyz
    d = np.sqrt((start[0] - a[:, 0]) ** 2 + (start[1] - a[:, 1]) ** 2 + (z - a[:, 2]) ** 2)
    rotated = looks.cell_phasor * np.exp(-1j * looks.cell_wavenumber * d)
    for c in range(len(looks.channels)):
        # The offset that maximises channel c's coherence at the start point.
        values.insert(O(c), float(np.angle(rotated[looks.cell_channel == c].sum())))
    if options.multipath:
        for j in range(looks.knot_s.size):
            values.insert(U(j), 0.0)
    return values


def _solve(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, max_iterations: int) -> gtsam.Values:
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-7)
    params.setAbsoluteErrorTol(1e-9)
    return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()


def _tag(values: gtsam.Values, options: KnownTrajectoryOptions) -> FloatArray:
    return np.asarray(values.atPoint3(T(0)) if options.free_z else values.atPoint2(T(0)), dtype=float)


# -- the noise, from the residuals ------------------------------------------------------------------


def _read_sigma(looks: Looks, tag: FloatArray | None) -> float:
    """Pooled scatter of reads about their cell's circular mean.

    Offsets and multipath are constant within a cell, so the scatter only needs the range term
    (at ``tag``; before the first solve, with ``tag=None``, the raw phases, which is the same
    when the antenna stands still during a cell).
    """
    squares, dof = 0.0, 0.0
    for reads, cell, size in zip(looks.reads, looks.read_cell, looks.cell_size):
        r = reads.phase_rad
        if tag is not None:
            p = np.append(tag, looks.tag_z_m)[:3]
            r = r - reads.wavenumber_rad_m * np.linalg.norm(p - reads.antenna_xyz, axis=1)
        z = np.exp(1j * r)
        mean = np.angle(np.bincount(cell, z.real, size.size) + 1j * np.bincount(cell, z.imag, size.size))
        squares += float(np.sum(wrap_to_pi(r - mean[cell]) ** 2))
        dof += float(np.sum(size - 1.0))
    return float(np.sqrt(squares / dof)) if dof > 0 else 0.0


def _cell_sigma(g: _Graph, looks: Looks, values: gtsam.Values, read_rad: float, n_params: float) -> float:
    """``sigma_cell`` that makes the robust chi-square of the cells equal its degrees of freedom.

    The degrees of freedom are the cells, each look counted with its robust weight (so that a
    look wrecked by a fade does not inflate the noise), less the parameters, the multipath
    states counted by how much the data moved them (:func:`_multipath_evidence`).
    """
    squares: list[FloatArray] = []
    weights: list[float] = []
    for factor, model, size in zip(g.look_factors, g.look_noise, looks.cell_size):
        r = factor.unwhitenedError(values)
        norm = float(np.linalg.norm(r / _cell_sigmas(size, g.noise)))
        weights.append(float(model.robust().weight(norm)) if isinstance(model, gtsam.noiseModel.Robust) else 1.0)
        squares.append(r**2)
    dof = sum(w * q.size for w, q in zip(weights, squares)) - n_params
    if dof <= 0:
        return g.noise.cell_rad

    def excess(log_sigma: float) -> float:
        s2 = np.exp(2.0 * log_sigma)
        chi2_sum = sum(w * float(np.sum(q / (s2 + read_rad**2 / n))) for w, q, n in zip(weights, squares, looks.cell_size))
        return chi2_sum - dof

    lo, hi = np.log(MIN_CELL_SIGMA_RAD / 10.0), np.log(10.0)
    if excess(lo) <= 0.0:
        return float(np.exp(lo))
    if excess(hi) >= 0.0:
        return float(np.exp(hi))
    return float(np.exp(brentq(excess, lo, hi, xtol=1e-4)))


def _cell_correlation(g: _Graph, looks: Looks, values: gtsam.Values) -> float:
    """Lag-one correlation, between neighbouring knots, of each channel's cell residuals.

    What the multipath process leaves is still correlated along the path on real recordings
    (each channel's own reflections; 0.75 at 2 cm on the AdaRF rail data); independent cells
    would then count that error many times over. Pooled over channels, each pair weighted by
    its looks' robust weights, clipped to ``[0, 0.9]``.
    """
    residual: dict[tuple[int, int], tuple[float, float]] = {}
    for j, (factor, model, size) in enumerate(zip(g.look_factors, g.look_noise, looks.cell_size)):
        r = factor.unwhitenedError(values)
        sigma = _cell_sigmas(size, g.noise)
        w = float(model.robust().weight(np.linalg.norm(r / sigma))) if isinstance(model, gtsam.noiseModel.Robust) else 1.0
        channel_of_cell = np.zeros(size.size, dtype=np.int64)
        channel_of_cell[looks.read_cell[j]] = looks.read_channel[j]
        for c, rc, sc in zip(channel_of_cell, r, sigma):
            residual[(j, int(c))] = (rc / sc, w)
    lagged, total = 0.0, 0.0
    for port in np.unique(looks.knot_port):
        knots = np.flatnonzero(looks.knot_port == port)
        knots = knots[np.argsort(looks.knot_s[knots])]
        for a, b in zip(knots[:-1], knots[1:]):
            for c in range(len(looks.channels)):
                if (a, c) in residual and (b, c) in residual:
                    (ra, wa), (rb, wb) = residual[(a, c)], residual[(b, c)]
                    lagged += wa * wb * ra * rb
                    total += 0.5 * wa * wb * (ra * ra + rb * rb)
    return float(np.clip(lagged / total, 0.0, 0.9)) if total > 0 else 0.0


def _multipath_evidence(g: _Graph, values: gtsam.Values) -> tuple[float, float]:
    """``(u' K^-1 u, J - tr(K^-1 Sigma_u))`` of the unit multipath states, over all chains.

    ``K`` is the chain's prior covariance and ``Sigma_u`` the states' posterior covariance; the
    second number is how many of the ``J`` states the data determine (MacKay's gamma), and
    ``sigma_m^2 * u' K^-1 u / gamma`` is the evidence fixed point for the multipath variance.
    """
    marginals = gtsam.Marginals(g.graph, values)
    quadratic, determined = 0.0, 0.0
    for chain in g.chain_factors:
        keys = chain.keys()
        A, _ = chain.linearize(values).jacobian()  # whitened: A' A = K^-1
        posterior = marginals.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix()
        quadratic += 2.0 * chain.error(values)
        determined += len(keys) - float(np.trace(A.T @ A @ posterior))
    return quadratic, determined


def _rescaled_states(values: gtsam.Values, looks: Looks, old: NoiseLevels, new: NoiseLevels) -> gtsam.Values:
    """``values`` with the unit multipath states rescaled so that ``m(s)`` stays where it was."""
    out = gtsam.Values(values)
    if old.multipath_rad > 0 and new.multipath_rad > 0:
        for j in range(looks.knot_s.size):
            out.update(U(j), out.atDouble(U(j)) * old.multipath_rad / new.multipath_rad)
    return out


def _inside(area: dict[str, float], p: FloatArray, margin: float) -> bool:
    return bool(
        area["x_min"] - margin <= p[0] <= area["x_max"] + margin
        and area["y_min"] - margin <= p[1] <= area["y_max"] + margin
    )



# -- the estimator ----------------------------------------------------------------------------------


def _seeds(
    r: TagReads, track: AntennaTrack, looks: Looks, area: dict[str, float], wrap: float, options: KnownTrajectoryOptions
) -> list[FloatArray]:
    """The coherence peaks the solver starts from (see the module docstring, step 1)."""
    shortest = float(np.min(wavelength_m(np.array([f for _, f in looks.channels]))))
    step = options.grid_step_m or shortest / 16.0
    if not track.has_boresight:
        gx, gy, cost = coherence_grid(looks, area, step)
        return coherence_peaks(gx, gy, cost, options.n_starts, window_m=shortest / 4.0)
    phase, k = scaled_phase(r, wrap)
    channel_keys = {ch: c for c, ch in enumerate(looks.channels)}
    channel = np.array([channel_keys[(int(p), float(f))] for p, f in zip(r.antenna, np.round(r.frequency_hz))])
    phasor = read_amplitude(r.rssi_dbm, r.antenna) * np.exp(1j * phase)
    if options.free_z:
        low, high = float(track.xyz[:, 2].min()) - 0.5, float(track.xyz[:, 2].max()) + 0.5
        heights = np.arange(low, high + 1e-9, options.search_height_step_m)
    else:
        heights = np.array([looks.tag_z_m])
    return beam_search(
        phasor,
        k,
        channel,
        len(looks.channels),
        track,
        half_width_rad=np.radians(options.beam_half_width_deg),
        range_m=options.search_range_m,
        along_m=options.search_along_m,
        step_m=step,
        heights_m=heights,
        n_peaks=options.n_starts,
        window_m=shortest / 4.0,
    )


def _graph_solution(
    looks: Looks, starts: list[FloatArray], area: dict[str, float], options: KnownTrajectoryOptions, n_params: int
) -> tuple[_Graph, gtsam.Values]:
    """Steps 3 and 4: the best start's optimum, with the noise estimated from its residuals."""
    multipath_rad = options.initial_multipath_rad if options.multipath else 0.0
    noise = NoiseLevels(options.initial_cell_sigma_rad, _read_sigma(looks, None), multipath_rad)
    g = _build_graph(looks, noise, options)
    candidates = []
    for start in starts:
        solved = _solve(g.graph, _initial_values(looks, start, options), options.start_iterations)
        candidates.append((g.graph.error(solved), solved))
    margin = 0.1 * max(area["x_max"] - area["x_min"], area["y_max"] - area["y_min"])
    inside = [c for c in candidates if _inside(area, _tag(c[1], options), margin)]
    result = min(inside or candidates, key=lambda c: c[0])[1]

    for _ in range(options.noise_iterations):
        read_rad = _read_sigma(looks, _tag(result, options))
        multipath_rad, determined = 0.0, 0.0
        if options.multipath:
            quadratic, determined = _multipath_evidence(g, result)
            ratio = np.sqrt(quadratic / determined) if determined > 1e-9 else 0.0
            multipath_rad = max(g.noise.multipath_rad * ratio, MIN_CELL_SIGMA_RAD)
        # Correlated cells weigh as fewer independent ones: AR(1) long-run variance.
        rho = _cell_correlation(g, looks, result)
        cell_rad = _cell_sigma(g, looks, result, read_rad, n_params + determined) * np.sqrt((1 + rho) / (1 - rho))
        new = NoiseLevels(cell_rad, read_rad, float(multipath_rad), rho)
        result = _rescaled_states(result, looks, g.noise, new)
        g = _build_graph(looks, new, options)
        result = _solve(g.graph, result, options.max_iterations)
    return g, result


def _marginal(g: _Graph, values: gtsam.Values) -> FloatArray:
    try:
        return np.asarray(gtsam.Marginals(g.graph, values).marginalCovariance(T(0)), dtype=float)
    except RuntimeError as exc:
        raise EstimationError(f"these reads do not determine the tag's position ({exc})") from None


def _other_side(
    g: _Graph,
    values: gtsam.Values,
    looks: Looks,
    r: TagReads,
    track: AntennaTrack,
    options: KnownTrajectoryOptions,
) -> tuple[SideHypothesis, FloatArray, gtsam.Values] | None:
    """The mirror image across a straight pass, scored by phase and beam, with its covariance
    and the graph's values at its optimum."""
    centre, direction, rms = straight_line(track.xyz[:, :2])
    if rms > STRAIGHT_RMS_M:
        return None
    position = _tag(values, options)
    start = mirror_across(position, centre, direction)
    mirrored = _solve(g.graph, _initial_values(looks, start, options), options.max_iterations)
    # Graph error is -log likelihood (up to a constant), so its difference is a log-odds.
    phase_odds = float(g.graph.error(mirrored) - g.graph.error(values))
    other = _tag(mirrored, options)
    half_width = np.radians(options.beam_half_width_deg)
    beam_odds = side_log_odds(position, other, track, half_width, options.back_gain_db)
    odds = phase_odds + beam_odds
    probability = float(1.0 / (1.0 + np.exp(np.clip(odds, -700.0, 700.0))))
    try:
        covariance = _marginal(g, mirrored) + options.systematic_sigma_m**2 * np.eye(other.size)
    except EstimationError:
        covariance = np.zeros((other.size, other.size))
    return SideHypothesis(other, probability, phase_odds, beam_odds), covariance, mirrored


def fit_known_trajectory(
    reads: TagReads,
    poses: DevicePoses,
    area: dict[str, float] | None,
    *,
    phase_wrap_rad: float = TWO_PI,
    antennas: list[dict[str, object]] | None = None,
    options: KnownTrajectoryOptions | None = None,
) -> KnownTrajectoryFit:
    """Locates one static tag from its reads and the antenna trajectory.

    Args:
        reads: the tag's reads (any antenna ports and carrier frequencies).
        poses: ``/device/pose``: the antenna phase centre over time, or the platform's pose
            when ``antennas`` are in the device frame.
        area: where the tag can be, in the world frame; ``options.area`` overrides it.
        phase_wrap_rad: the reader's phase wrap (2 pi, or pi for pi-ambiguous readers).
        antennas: the setup's ``antennas`` (docs/contract.md section 4, ``"frame": "device"``).
        options: estimator settings.

    Raises:
        EstimationError: no usable reads, no aperture, too few measurements, or no area.
    """
    options = options or KnownTrajectoryOptions()
    area = options.area or area
    if area is None:
        raise EstimationError(
            "the recording's setup gives no area: say where the tag can be (KnownTrajectoryOptions.area); "
            "it also tells the two sides of a straight trajectory apart"
        )
    r, track = usable_reads(reads, poses, antennas)
    if track.has_boresight:
        keep = strong_reads(r.rssi_dbm, r.antenna, options.rssi_window_db)
        r, track = r.select(keep), track.select(keep)
    looks = group_looks(r, track, phase_wrap_rad, options.knot_spacing_m, options.tag_z_m)
    free_z = options.free_z if options.free_z is not None else looks.height_span_m >= options.min_height_span_m
    options = dataclasses.replace(options, free_z=free_z)
    starts = _seeds(r, track, looks, area, phase_wrap_rad, options)
    if track.has_boresight:
        # Reads taken facing away from the seed are mostly multipath: drop them before the graph.
        in_beam = track.off_boresight_rad(starts[0]) <= np.radians(options.beam_half_width_deg)
        if np.count_nonzero(in_beam) > 0:
            r, track = r.select(in_beam), track.select(in_beam)
            looks = group_looks(r, track, phase_wrap_rad, options.knot_spacing_m, options.tag_z_m)
    n_params = (3 if free_z else 2) + len(looks.channels)
    if looks.n_cells <= n_params:
        raise EstimationError(
            f"only {looks.n_cells} distinct (place, channel) measurements for {n_params} unknowns: "
            "read the tag from more places along the path"
        )
    g, result = _graph_solution(looks, starts, area, options, n_params)
    systematic = options.systematic_sigma_m**2 * np.eye(3 if free_z else 2)
    covariance = _marginal(g, result) + systematic
    position = _tag(result, options)
    other_side, ambiguous = None, False
    if track.has_boresight:
        found = _other_side(g, result, looks, r, track, options)
        if found is not None:
            other_side, other_covariance, mirrored = found
            if other_side.probability > 0.5:
                # The mirror image is likelier: report it, and this place as the other side.
                other_side, other_covariance, position, covariance, result = (
                    SideHypothesis(position, 1.0 - other_side.probability, -other_side.log_odds_phase, -other_side.log_odds_beam),
                    covariance,
                    other_side.position,
                    other_covariance,
                    mirrored,
                )
            ambiguous = other_side.probability > options.ambiguous_probability
            if ambiguous:
                covariance = mixture_covariance(position, covariance, other_side.position, other_covariance, other_side.probability)
    downweighted = 0
    for factor, model, size in zip(g.look_factors, g.look_noise, looks.cell_size):
        if isinstance(model, gtsam.noiseModel.Robust):
            norm = float(np.linalg.norm(factor.unwhitenedError(result) / _cell_sigmas(size, g.noise)))
            downweighted += int(model.robust().weight(norm) < 1.0)
    return KnownTrajectoryFit(
        position=position,
        covariance=covariance,
        noise=g.noise,
        offsets_rad={ch: float(wrap_to_pi(result.atDouble(O(c)))) for c, ch in enumerate(looks.channels)},
        starts=starts,
        cost=float(g.graph.error(result)),
        n_reads=looks.n_reads,
        n_cells=looks.n_cells,
        downweighted_looks=downweighted,
        other_side=other_side,
        ambiguous=ambiguous,
    )
