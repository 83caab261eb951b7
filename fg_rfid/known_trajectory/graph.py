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
  at knots every ``knot_spacing_m`` joined by a chain of priors (``fg_rfid.factors.gauss_markov``). The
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
taken with the seed outside the beam are dropped; (3) Levenberg-Marquardt from the best few
seeds, keeping the lowest cost inside the area; (4) the noise estimated and the graph
re-solved, twice; (5) the tag's marginal covariance from the information matrix at the
optimum; (6) with a boresight, the other side of the pass as a second hypothesis
(``fg_rfid.known_trajectory.mirror``); (7) where the height is estimated and a platform's RSSI
model is given (``options.rssi_height``), the height combined with the RSSI's
(``fg_rfid.known_trajectory.rssi_height``).

Solver: the graph is a GTSAM one (its factors wrap ``fg_rfid.known_trajectory.residuals``),
solved by the dense Levenberg-Marquardt of ``fg_rfid.dense_lm``, which evaluates every look in
one vectorised call instead of one Python callback per look and iteration, and whose
information matrix gives the marginals (a few dozen unknowns: the tag, one offset per channel
and, with multipath, one state per knot).

Height: an antenna on a straight line only sees a tag's distance from that line, so a rail
cannot tell a tag's height from its distance: a Point3 tag is unobservable along the circle
around the rail. A tag is a Point2 at the antenna's mean height (or ``tag_z_m``, when it is
known) unless the antennas read it from heights at least ``min_height_span_m`` apart (several
antennas on one platform, docs/contract.md section 4): then it is a Point3 with a weak prior on z,
and one offset per antenna port and carrier keeps each antenna's own phase centre and cable.
Those offsets leave the height to the antennas' slant ranges alone, so it is the weakest
coordinate; the RSSI of the antennas at their different heights (step 7) adds a measurement
of it that no phase offset touches.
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

from fg_rfid import dense_lm
from fg_rfid.dense_lm import DenseSolution, NativeFactor, ValueReader, custom_factor
from fg_rfid.errors import EstimationError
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
from fg_rfid.known_trajectory.options import MIN_CELL_SIGMA_RAD, KnownTrajectoryOptions, NoiseLevels
from fg_rfid.known_trajectory.residuals import LookFactor, MultipathPrior
from fg_rfid.known_trajectory.rssi_height import fuse_height
from fg_rfid.known_trajectory.track import AntennaTrack
from fg_rfid.recording import DevicePoses, TagReads
from fg_rfid.signal import TWO_PI, wavelength_m, wrap_to_pi

FloatArray = NDArray[np.float64]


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
        phase_position, phase_covariance: the phase's own solution (systematic error
            included) where ``position`` combines it with the RSSI's height
            (``options.rssi_height``); ``None`` otherwise.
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
    phase_position: FloatArray | None = None
    phase_covariance: FloatArray | None = None


# -- the factor graph -------------------------------------------------------------------------------


def _cell_sigmas(size: FloatArray, noise: NoiseLevels) -> FloatArray:
    return np.maximum(np.sqrt(noise.cell_rad**2 + noise.read_rad**2 / size), MIN_CELL_SIGMA_RAD)


@dataclass
class _Graph:
    """The graph (GTSAM's, for its keys and error) and the native factors the dense solver
    evaluates directly, one entry per factor of ``graph`` (``None`` for GTSAM's own)."""

    graph: gtsam.NonlinearFactorGraph
    natives: list[NativeFactor | None]
    looks: LookFactor
    multipath: MultipathPrior | None
    noise: NoiseLevels


def _build_graph(looks: Looks, noise: NoiseLevels, options: KnownTrajectoryOptions) -> _Graph:
    dim = 3 if options.free_z else 2
    n_cells = np.bincount(looks.cell_look, minlength=looks.n_looks)
    threshold = np.sqrt(chi2.ppf(options.robust_quantile, n_cells))
    look_factor = LookFactor(
        looks, T(0), O(0), U(0), dim, noise.multipath_rad if options.multipath else 0.0,
        _cell_sigmas(looks.cell_size, noise), threshold, options.robust,
    )
    graph = gtsam.NonlinearFactorGraph()
    graph.add(custom_factor(look_factor))
    natives: list[NativeFactor | None] = [look_factor]
    prior = None
    if options.multipath:
        # m(s) = multipath_rad * u(s), with u a unit Gauss-Markov chain per antenna port.
        prior = MultipathPrior(looks, U(0), options.multipath_length_m)
        graph.add(custom_factor(prior))
        natives.append(prior)
    if options.free_z:
        loose = 1e3  # no information on x and y: only the height has a prior
        sigmas = np.array([loose, loose, options.z_prior_sigma_m])
        graph.add(
            gtsam.PriorFactorPoint3(
                T(0), gtsam.Point3(0.0, 0.0, looks.tag_z_m), gtsam.noiseModel.Diagonal.Sigmas(sigmas)
            )
        )
        natives.append(None)
    return _Graph(graph, natives, look_factor, prior, noise)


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
    # The offset that maximises each channel's coherence at the start point.
    per_channel = np.bincount(looks.cell_channel, rotated.real, len(looks.channels)) + 1j * np.bincount(
        looks.cell_channel, rotated.imag, len(looks.channels)
    )
    values.insert(O(0), np.angle(per_channel))
    if options.multipath:
        values.insert(U(0), np.zeros(looks.n_looks))
    return values


def _solve(g: _Graph, values: gtsam.Values, max_iterations: int) -> DenseSolution:
    try:
        return dense_lm.solve(
            g.graph, values, max_iterations, relative_tolerance=1e-7, absolute_tolerance=1e-9, natives=g.natives
        )
    except RuntimeError as exc:
        raise EstimationError(f"the phase residuals are not finite at the start ({exc})") from None


def _tag(values: gtsam.Values, options: KnownTrajectoryOptions) -> FloatArray:
    return np.asarray(values.atPoint3(T(0)) if options.free_z else values.atPoint2(T(0)), dtype=float)


# -- the noise, from the residuals ------------------------------------------------------------------


def _read_sigma(looks: Looks, tag: FloatArray | None) -> float:
    """Pooled scatter of reads about their cell's circular mean.

    Offsets and multipath are constant within a cell, so the scatter only needs the range term
    (at ``tag``; before the first solve, with ``tag=None``, the raw phases, which is the same
    when the antenna stands still during a cell).
    """
    r = looks.read_phase
    if tag is not None:
        p = np.append(tag, looks.tag_z_m)[:3]
        r = r - looks.read_wavenumber * np.linalg.norm(p - looks.read_antenna_xyz, axis=1)
    z = np.exp(1j * r)
    cell, n = looks.read_cell, looks.n_cells
    mean = np.angle(np.bincount(cell, z.real, n) + 1j * np.bincount(cell, z.imag, n))
    dof = float(np.sum(looks.cell_size - 1.0))
    return float(np.sqrt(np.sum(wrap_to_pi(r - mean[cell]) ** 2) / dof)) if dof > 0 else 0.0


def _cell_sigma(g: _Graph, looks: Looks, values: gtsam.Values, read_rad: float, n_params: float) -> float:
    """``sigma_cell`` that makes the robust chi-square of the cells equal its degrees of freedom.

    The degrees of freedom are the cells, each look counted with its robust weight (so that a
    look wrecked by a fade does not inflate the noise), less the parameters, the multipath
    states counted by how much the data moved them (:func:`_multipath_evidence`).
    """
    reader = ValueReader(values)
    r, _ = g.looks.cell_residuals(reader)
    weight = g.looks.look_weights(reader)[looks.cell_look]
    dof = float(np.sum(weight)) - n_params
    if dof <= 0:
        return g.noise.cell_rad
    squares = weight * r**2

    def excess(log_sigma: float) -> float:
        return float(np.sum(squares / (np.exp(2.0 * log_sigma) + read_rad**2 / looks.cell_size))) - dof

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
    reader = ValueReader(values)
    r, _ = g.looks.cell_residuals(reader)
    normalised = r / g.looks.cell_sigma
    weight = g.looks.look_weights(reader)
    cell_at = np.full((looks.n_looks, len(looks.channels)), -1)
    cell_at[looks.cell_look, looks.cell_channel] = np.arange(looks.n_cells)
    lagged, total = 0.0, 0.0
    for port in np.unique(looks.knot_port):
        knots = np.flatnonzero(looks.knot_port == port)
        knots = knots[np.argsort(looks.knot_s[knots])]
        a, b = cell_at[knots[:-1]], cell_at[knots[1:]]  # (pairs, channels)
        both = (a >= 0) & (b >= 0)
        wab = (weight[knots[:-1], None] * weight[knots[1:], None] * np.ones_like(a))[both]
        ra, rb = normalised[a[both]], normalised[b[both]]
        lagged += float(np.sum(wab * ra * rb))
        total += float(np.sum(0.5 * wab * (ra * ra + rb * rb)))
    return float(np.clip(lagged / total, 0.0, 0.9)) if total > 0 else 0.0


def _multipath_evidence(g: _Graph, solution: DenseSolution) -> tuple[float, float]:
    """``(u' K^-1 u, J - tr(K^-1 Sigma_u))`` of the unit multipath states, over all chains.

    ``K`` is the chains' prior covariance and ``Sigma_u`` the states' posterior covariance; the
    second number is how many of the ``J`` states the data determine (MacKay's gamma), and
    ``sigma_m^2 * u' K^-1 u / gamma`` is the evidence fixed point for the multipath variance.
    """
    assert g.multipath is not None
    u = np.asarray(solution.values.atVector(U(0)), dtype=float)
    A = g.multipath.whitened  # A' A = K^-1
    try:
        posterior = solution.covariance([U(0)])
    except RuntimeError as exc:
        raise EstimationError(f"these reads do not determine the tag's position and the offsets ({exc})") from None
    quadratic = float(np.sum((A @ u) ** 2))
    return quadratic, float(u.size - np.trace(A.T @ A @ posterior))


def _rescaled_states(values: gtsam.Values, old: NoiseLevels, new: NoiseLevels) -> gtsam.Values:
    """``values`` with the unit multipath states rescaled so that ``m(s)`` stays where it was."""
    out = gtsam.Values(values)
    if old.multipath_rad > 0 and new.multipath_rad > 0:
        out.update(U(0), np.asarray(out.atVector(U(0))) * old.multipath_rad / new.multipath_rad)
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
) -> tuple[_Graph, DenseSolution]:
    """Steps 3 and 4: the best start's optimum, with the noise estimated from its residuals."""
    multipath_rad = options.initial_multipath_rad if options.multipath else 0.0
    noise = NoiseLevels(options.initial_cell_sigma_rad, _read_sigma(looks, None), multipath_rad)
    g = _build_graph(looks, noise, options)
    candidates = []
    for start in starts:
        candidates.append(_solve(g, _initial_values(looks, start, options), options.start_iterations))
    margin = 0.1 * max(area["x_max"] - area["x_min"], area["y_max"] - area["y_min"])
    inside = [c for c in candidates if _inside(area, _tag(c.values, options), margin)]
    result = min(inside or candidates, key=lambda c: c.error)

    for _ in range(options.noise_iterations):
        read_rad = _read_sigma(looks, _tag(result.values, options))
        multipath_rad, determined = 0.0, 0.0
        if options.multipath:
            quadratic, determined = _multipath_evidence(g, result)
            ratio = np.sqrt(quadratic / determined) if determined > 1e-9 else 0.0
            multipath_rad = max(g.noise.multipath_rad * ratio, MIN_CELL_SIGMA_RAD)
        # Correlated cells weigh as fewer independent ones: AR(1) long-run variance.
        rho = _cell_correlation(g, looks, result.values)
        cell_rad = _cell_sigma(g, looks, result.values, read_rad, n_params + determined) * np.sqrt((1 + rho) / (1 - rho))
        new = NoiseLevels(cell_rad, read_rad, float(multipath_rad), rho)
        rescaled = _rescaled_states(result.values, g.noise, new)
        g = _build_graph(looks, new, options)
        result = _solve(g, rescaled, options.max_iterations)
    return g, result


def _systematic(options: KnownTrajectoryOptions) -> FloatArray:
    """The systematic error's covariance added to the tag's marginal (``systematic_sigma_m``
    in the horizontal, ``height_systematic_sigma_m`` in the height)."""
    sigmas = [options.systematic_sigma_m] * 2
    if options.free_z:
        height = options.height_systematic_sigma_m
        sigmas.append(options.systematic_sigma_m if height is None else height)
    return np.diag(np.square(sigmas))


def _marginal(solution: DenseSolution) -> FloatArray:
    try:
        return solution.covariance([T(0)])
    except RuntimeError as exc:
        raise EstimationError(f"these reads do not determine the tag's position ({exc})") from None


def _other_side(
    g: _Graph,
    solution: DenseSolution,
    looks: Looks,
    track: AntennaTrack,
    options: KnownTrajectoryOptions,
) -> tuple[SideHypothesis, FloatArray, DenseSolution] | None:
    """The mirror image across a straight pass, scored by phase and beam, with its covariance
    and the graph's optimum there."""
    centre, direction, rms = straight_line(track.xyz[:, :2])
    if rms > STRAIGHT_RMS_M:
        return None
    position = _tag(solution.values, options)
    start = mirror_across(position, centre, direction)
    mirrored = _solve(g, _initial_values(looks, start, options), options.max_iterations)
    # Graph error is -log likelihood (up to a constant), so its difference is a log-odds.
    phase_odds = float(mirrored.error - solution.error)
    other = _tag(mirrored.values, options)
    half_width = np.radians(options.beam_half_width_deg)
    beam_odds = side_log_odds(position, other, track, half_width, options.back_gain_db)
    odds = phase_odds + beam_odds
    probability = float(1.0 / (1.0 + np.exp(np.clip(odds, -700.0, 700.0))))
    try:
        covariance = _marginal(mirrored) + _systematic(options)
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
    r, track = usable_reads(reads, poses, antennas)
    return fit_tracked_reads(r, track, area, phase_wrap_rad=phase_wrap_rad, options=options)


def fit_tracked_reads(
    r: TagReads,
    track: AntennaTrack,
    area: dict[str, float] | None,
    *,
    phase_wrap_rad: float = TWO_PI,
    options: KnownTrajectoryOptions | None = None,
) -> KnownTrajectoryFit:
    """:func:`fit_known_trajectory` on reads already put against their antenna
    (``fg_rfid.known_trajectory.looks.usable_reads``): ``locate --all-tags`` interpolates the
    trajectory once for every tag's reads.

    Raises:
        EstimationError: no reads, no aperture, too few measurements, or no area.
    """
    options = options or KnownTrajectoryOptions()
    area = options.area or area
    if area is None:
        raise EstimationError(
            "the recording's setup gives no area: say where the tag can be (KnownTrajectoryOptions.area); "
            "it also tells the two sides of a straight trajectory apart"
        )
    # The RSSI height takes every read near boresight: dropping the weak ones would bias each
    # port's mean RSSI up by how many of its reads fell below the cut.
    every_read, every_track = r, track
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
    covariance = _marginal(result) + _systematic(options)
    position = _tag(result.values, options)
    other_side, ambiguous = None, False
    if track.has_boresight:
        found = _other_side(g, result, looks, track, options)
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
    phase_position, phase_covariance = None, None
    if free_z and track.has_boresight and options.rssi_height is not None:
        phase_position, phase_covariance = position, covariance
        position, covariance = fuse_height(options.rssi_height, every_read, every_track, position, covariance)
    if other_side is not None:
        ambiguous = other_side.probability > options.ambiguous_probability
        if ambiguous:
            # The other side keeps the phase's own height: its RSSI window would be another one.
            covariance = mixture_covariance(position, covariance, other_side.position, other_covariance, other_side.probability)
    downweighted = int(np.count_nonzero(g.looks.look_weights(ValueReader(result.values)) < 1.0))
    offsets = np.asarray(result.values.atVector(O(0)), dtype=float)
    return KnownTrajectoryFit(
        position=position,
        covariance=covariance,
        noise=g.noise,
        offsets_rad={ch: float(wrap_to_pi(offsets[c])) for c, ch in enumerate(looks.channels)},
        starts=starts,
        cost=float(result.error),
        n_reads=looks.n_reads,
        n_cells=looks.n_cells,
        downweighted_looks=downweighted,
        other_side=other_side,
        ambiguous=ambiguous,
        phase_position=phase_position,
        phase_covariance=phase_covariance,
    )
