"""Locating a static tag read by an antenna that moves on a known trajectory (rail, robot, tracker).

Model (CONTRACT.md section 1), for read ``i`` on channel ``c`` (antenna port, carrier frequency)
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

Pipeline: (1) a vectorised grid search over the setup's ``area`` of the phase coherence
``sum_c |sum_cells S exp(-j k d)|`` (the channel offsets eliminated analytically), which also
settles the mirror ambiguity of a straight aperture, since ``area`` names the side; (2) GTSAM
Levenberg-Marquardt from the best few coherence peaks, keeping the lowest cost inside the area;
(3) the noise estimated and the graph re-solved, twice; (4) the tag's marginal covariance from
``gtsam.Marginals``.

Height: an antenna on a straight line only sees a tag's distance from that line, so a rail
cannot tell a tag's height from its distance: a Point3 tag is unobservable along the circle
around the rail. By default the tag is a Point2 at the antenna's mean height (or ``tag_z_m``,
when it is known); ``free_z`` estimates z too, against a prior, which only informs it when the
trajectory is not a straight line.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from enum import Enum

import gtsam
import numpy as np
from gtsam.symbol_shorthand import O, T, U
from numpy.typing import NDArray
from scipy.ndimage import maximum_filter
from scipy.optimize import brentq
from scipy.stats import chi2

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import LocateResult, TargetEstimate
from fg_rfid.factors import PhaseReads, make_gauss_markov_factor, make_phase_factor
from fg_rfid.recording import DevicePoses, Recording, TagReads, open_recording
from fg_rfid.signal import TWO_PI, wavelength_m, wrap_to_pi

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Grid-point x cell products evaluated per block of the coherence search (~100 MB).
GRID_BLOCK_CELLS = 4_000_000
#: Upper bound on grid points; a larger area is searched on a coarser grid.
MAX_GRID_POINTS = 250_000
#: Smallest per-cell phase sigma (radians): Impinj phase is quantised to 2 pi / 4096.
MIN_CELL_SIGMA_RAD = 1e-3


class RobustKernel(str, Enum):
    """The m-estimator applied to each look."""

    HUBER = "huber"
    CAUCHY = "cauchy"
    NONE = "none"


@dataclass(frozen=True)
class KnownTrajectoryOptions:
    """Settings of the known-trajectory estimator; the defaults serve every recording.

    The defaults were chosen once for all the AdaRF files (none per file): the multipath length
    matches the correlation of the phase error along the rail (0.95 between stops 2 cm apart),
    and 0.2 m or 0.8 m change the median error by about a centimetre
    (``comparisons/results/known_trajectory``).

    Attributes:
        multipath: model the multipath phase as a Gauss-Markov process along the path.
        multipath_length_m: its correlation length along the path.
        knot_spacing_m: spacing of the multipath states, and so of looks and cells, along the path.
        robust: the m-estimator on each look.
        robust_quantile: a look whose chi-square exceeds this quantile (of a chi-square with as
            many degrees of freedom as the look has cells) is downweighted.
        noise_iterations: re-estimations of the noise after the first solve.
        n_starts: coherence peaks refined by Levenberg-Marquardt.
        grid_step_m: coherence grid step; default a sixteenth of the shortest wavelength.
        area: ``{"x_min", "x_max", "y_min", "y_max"}`` overriding the setup's.
        tag_z_m: the tag's height; default the antenna's mean height.
        free_z: estimate the height too (a Point3 tag), with a prior of ``z_prior_sigma_m``
            around ``tag_z_m``.
        z_prior_sigma_m: see ``free_z``.
        initial_cell_sigma_rad: ``sigma_cell`` before it is estimated.
        initial_multipath_rad: the multipath standard deviation before it is estimated.
        start_iterations: Levenberg-Marquardt iterations from each start (a start in a poor
            basin crawls; the best one is iterated further while the noise is estimated).
        max_iterations: Levenberg-Marquardt iterations of each later solve.
    """

    multipath: bool = True
    multipath_length_m: float = 0.4
    knot_spacing_m: float = 0.02
    robust: RobustKernel = RobustKernel.HUBER
    robust_quantile: float = 0.95
    noise_iterations: int = 2
    n_starts: int = 3
    grid_step_m: float | None = None
    area: dict[str, float] | None = None
    tag_z_m: float | None = None
    free_z: bool = False
    z_prior_sigma_m: float = 0.5
    initial_cell_sigma_rad: float = 0.1
    initial_multipath_rad: float = 1.0
    start_iterations: int = 10
    max_iterations: int = 100


@dataclass(frozen=True)
class NoiseLevels:
    """The phase noise of the model, in radians."""

    cell_rad: float  # error shared by the reads of one cell (long-run, see cell_correlation)
    read_rad: float  # noise of each read about its cell
    multipath_rad: float  # standard deviation of the multipath process
    cell_correlation: float = 0.0  # lag-one correlation of a channel's cell errors along the path


@dataclass
class Looks:
    """The reads, grouped for the factor graph: looks (one per knot) made of cells.

    ``phase`` and ``wavenumber`` are scaled to a 2 pi wrap (a pi-ambiguous reader's phase is
    doubled, and its wavenumber with it), so the factors see one convention.
    """

    reads: list[PhaseReads]  # per look
    read_cell: list[IntArray]  # per look: the look-local cell of each read
    read_channel: list[IntArray]  # per look: channel of each read
    cell_size: list[FloatArray]  # per look: reads in each of its cells
    cell_channel: IntArray  # (C,) channel of every cell, all looks
    cell_phasor: NDArray[np.complex128]  # (C,) sum of exp(j phase) over the cell's reads
    cell_wavenumber: FloatArray  # (C,)
    cell_antenna_xyz: FloatArray  # (C, 3) mean antenna position of the cell
    knot_port: IntArray  # (J,) antenna port of each knot (= look)
    knot_s: FloatArray  # (J,) mean path length of each knot's reads
    channels: list[tuple[int, float]]  # (port, frequency_hz) of each channel
    n_reads: int
    tag_z_m: float
    aperture_m: float

    @property
    def n_cells(self) -> int:
        return int(self.cell_channel.size)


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


# -- preparing the reads ---------------------------------------------------------------------------


def _path_length(poses: DevicePoses) -> FloatArray:
    xyz = np.column_stack([poses.x, poses.y, poses.z])
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])


def group_looks(
    reads: TagReads,
    poses: DevicePoses,
    phase_wrap_rad: float = TWO_PI,
    knot_spacing_m: float = 0.02,
    tag_z_m: float | None = None,
) -> Looks:
    """Puts every usable read against its antenna position and groups the reads into looks.

    Raises:
        EstimationError: no reads, none within the trajectory's time span, or an antenna that
            hardly moved (no aperture to locate from).
    """
    if len(reads) == 0:
        raise EstimationError("no reads of the tag: nothing to locate it from")
    if len(poses) == 0:
        raise EstimationError("the recording has no /device/pose: the antenna trajectory is unknown")
    usable = (reads.t_ns >= poses.t_ns[0]) & (reads.t_ns <= poses.t_ns[-1]) & np.isfinite(reads.phase_rad)
    usable &= np.isfinite(reads.frequency_hz) & (reads.frequency_hz > 0)
    if not np.any(usable):
        raise EstimationError(
            "none of the tag's reads lies within the time span of /device/pose: the antenna position "
            "of every read is unknown"
        )
    r = reads.select(usable)
    antenna_xyz = poses.position_at(r.t_ns)
    path_s = np.interp(r.t_ns.astype(float), poses.t_ns.astype(float), _path_length(poses))
    extent = float(np.max(np.ptp(antenna_xyz, axis=0)))
    shortest = float(np.min(wavelength_m(r.frequency_hz)))
    if extent < shortest / 2:
        raise EstimationError(
            f"the antenna moved only {extent:.3f} m while reading the tag; locating it needs an aperture "
            f"of at least half a wavelength ({shortest / 2:.2f} m)"
        )
    scale = TWO_PI / phase_wrap_rad
    phase = r.phase_rad * scale
    k = scale * 4.0 * np.pi / wavelength_m(r.frequency_hz)
    chan_keys, channel = np.unique(
        np.column_stack([r.antenna, np.round(r.frequency_hz).astype(np.int64)]), axis=0, return_inverse=True
    )
    channel = channel.ravel()
    knot_index = np.round(path_s / knot_spacing_m).astype(np.int64)
    knot_keys, knot = np.unique(np.column_stack([r.antenna, knot_index]), axis=0, return_inverse=True)
    knot = knot.ravel()
    n_knots = knot_keys.shape[0]
    # Cells are numbered knot-major, so each look's cells are one contiguous run.
    cell_keys, cell = np.unique(np.column_stack([knot, channel]), axis=0, return_inverse=True)
    cell = cell.ravel()
    n_cells = cell_keys.shape[0]
    size = np.bincount(cell, minlength=n_cells).astype(float)
    first_cell = np.searchsorted(cell_keys[:, 0], np.arange(n_knots))
    z = tag_z_m if tag_z_m is not None else float(np.mean(antenna_xyz[:, 2]))
    order = np.argsort(knot, kind="stable")
    bounds = np.searchsorted(knot[order], np.arange(n_knots + 1))
    look_reads, look_cell, look_channel, look_size = [], [], [], []
    for j in range(n_knots):
        idx = order[bounds[j] : bounds[j + 1]]
        local = cell[idx] - first_cell[j]
        look_reads.append(PhaseReads(phase[idx], k[idx], antenna_xyz[idx], tag_z_m=z))
        look_cell.append(local)
        look_channel.append(channel[idx])
        look_size.append(size[first_cell[j] : first_cell[j] + local.max() + 1])

    def cell_mean(values: FloatArray) -> FloatArray:
        return np.bincount(cell, values, n_cells) / size

    return Looks(
        reads=look_reads,
        read_cell=look_cell,
        read_channel=look_channel,
        cell_size=look_size,
        cell_channel=cell_keys[:, 1].astype(np.int64),
        cell_phasor=np.bincount(cell, np.cos(phase), n_cells) + 1j * np.bincount(cell, np.sin(phase), n_cells),
        cell_wavenumber=cell_mean(k),
        cell_antenna_xyz=np.column_stack([cell_mean(antenna_xyz[:, i]) for i in range(3)]),
        knot_port=knot_keys[:, 0].astype(np.int64),
        knot_s=np.bincount(knot, path_s, n_knots) / np.bincount(knot, minlength=n_knots),
        channels=[(int(p), float(f)) for p, f in chan_keys],
        n_reads=int(r.t_ns.size),
        tag_z_m=z,
        aperture_m=extent,
    )


# -- initial values: coherence grid -----------------------------------------------------------------


def coherence_grid(looks: Looks, area: dict[str, float], step_m: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Phase coherence ``sum_c |sum_b S_b exp(-j k_b d_b)|`` on a grid over ``area``.

    ``S_b`` is a cell's phasor sum; maximising ``sum_c Re(exp(-j o_c) sum_b ...)`` over the
    channel offsets ``o_c`` gives the modulus, so the offsets drop out.

    Returns:
        ``(gx, gy, cost)``: the grid axes and the cost, shape ``(len(gx), len(gy))``.
    """
    width = float(area["x_max"]) - float(area["x_min"])
    height = float(area["y_max"]) - float(area["y_min"])
    step = max(step_m, np.sqrt(width * height / MAX_GRID_POINTS))
    gx = np.arange(float(area["x_min"]), float(area["x_max"]) + 0.5 * step, step)
    gy = np.arange(float(area["y_min"]), float(area["y_max"]) + 0.5 * step, step)
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    points = np.column_stack([X.ravel(), Y.ravel()])
    a = looks.cell_antenna_xyz
    one_hot = (looks.cell_channel[:, None] == np.arange(len(looks.channels))[None, :]).astype(complex)
    dz2 = (looks.tag_z_m - a[:, 2]) ** 2
    cost = np.empty(points.shape[0])
    block = max(1, GRID_BLOCK_CELLS // looks.n_cells)
    for start in range(0, points.shape[0], block):
        p = points[start : start + block]
        d = np.sqrt((p[:, 0:1] - a[None, :, 0]) ** 2 + (p[:, 1:2] - a[None, :, 1]) ** 2 + dz2)
        terms = looks.cell_phasor[None, :] * np.exp(-1j * looks.cell_wavenumber[None, :] * d)
        cost[start : start + block] = np.abs(terms @ one_hot).sum(axis=1)
    return gx, gy, cost.reshape(X.shape)


def coherence_peaks(gx: FloatArray, gy: FloatArray, cost: FloatArray, n: int, window_m: float) -> list[FloatArray]:
    """The ``n`` highest local maxima of a coherence grid, each the highest within ``window_m``."""
    step = gx[1] - gx[0] if gx.size > 1 else window_m
    size = max(3, int(round(window_m / step)) | 1)
    is_peak = cost == maximum_filter(cost, size=size, mode="nearest")
    idx = np.flatnonzero(is_peak.ravel())
    idx = idx[np.argsort(-cost.ravel()[idx])][:n]
    i, j = np.unravel_index(idx, cost.shape)
    return [np.array([gx[a], gy[b]]) for a, b in zip(i, j)]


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
    if options.free_z:
        values.insert(T(0), gtsam.Point3(start[0], start[1], looks.tag_z_m))
    else:
        values.insert(T(0), gtsam.Point2(start[0], start[1]))
    a = looks.cell_antenna_xyz
    d = np.sqrt((start[0] - a[:, 0]) ** 2 + (start[1] - a[:, 1]) ** 2 + (looks.tag_z_m - a[:, 2]) ** 2)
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


def fit_known_trajectory(
    reads: TagReads,
    poses: DevicePoses,
    area: dict[str, float] | None,
    *,
    phase_wrap_rad: float = TWO_PI,
    options: KnownTrajectoryOptions | None = None,
) -> KnownTrajectoryFit:
    """Locates one static tag from its reads and the antenna trajectory.

    Args:
        reads: the tag's reads (any antenna ports and carrier frequencies).
        poses: the antenna phase centre over time (``/device/pose``).
        area: where the tag can be, in the world frame; ``options.area`` overrides it.
        phase_wrap_rad: the reader's phase wrap (2 pi, or pi for pi-ambiguous readers).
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
    looks = group_looks(reads, poses, phase_wrap_rad, options.knot_spacing_m, options.tag_z_m)
    n_params = (3 if options.free_z else 2) + len(looks.channels)
    if looks.n_cells <= n_params:
        raise EstimationError(
            f"only {looks.n_cells} distinct (place, channel) measurements for {n_params} unknowns: "
            "read the tag from more places along the path"
        )
    shortest = float(np.min(wavelength_m(np.array([f for _, f in looks.channels]))))
    gx, gy, cost = coherence_grid(looks, area, options.grid_step_m or shortest / 16.0)
    starts = coherence_peaks(gx, gy, cost, options.n_starts, window_m=shortest / 4.0)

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

    try:
        covariance = np.asarray(gtsam.Marginals(g.graph, result).marginalCovariance(T(0)), dtype=float)
    except RuntimeError as exc:
        raise EstimationError(f"these reads do not determine the tag's position ({exc})") from None
    downweighted = 0
    for factor, model, size in zip(g.look_factors, g.look_noise, looks.cell_size):
        if isinstance(model, gtsam.noiseModel.Robust):
            norm = float(np.linalg.norm(factor.unwhitenedError(result) / _cell_sigmas(size, g.noise)))
            downweighted += int(model.robust().weight(norm) < 1.0)
    return KnownTrajectoryFit(
        position=_tag(result, options),
        covariance=covariance,
        noise=g.noise,
        offsets_rad={ch: float(wrap_to_pi(result.atDouble(O(c)))) for c, ch in enumerate(looks.channels)},
        starts=starts,
        cost=float(g.graph.error(result)),
        n_reads=looks.n_reads,
        n_cells=looks.n_cells,
        downweighted_looks=downweighted,
    )


def locate_known_trajectory(
    recording_or_path: Recording | str | os.PathLike[str],
    epc: str | None = None,
    *,
    options: KnownTrajectoryOptions | None = None,
) -> LocateResult:
    """Finds the static tag ``epc`` of a known_trajectory recording (``fg-rfid locate``).

    Args:
        recording_or_path: an open :class:`Recording`, or the path of one.
        epc: the tag; default the setup's ``target_epc``, or the only EPC read.
        options: estimator settings (:class:`KnownTrajectoryOptions`).

    Returns:
        A :class:`LocateResult` with method ``fg``, mode ``known_trajectory``, no per-scan
        estimates, and the target in the world frame of ``/device/pose`` with its 2x2
        covariance (``z`` is set only with ``free_z``).

    Raises:
        RecordingError: not a known_trajectory recording, or the EPC is never read.
        EstimationError: the reads cannot locate the tag (see :func:`fit_known_trajectory`).
    """
    recording = recording_or_path if isinstance(recording_or_path, Recording) else open_recording(recording_or_path)
    recording.require_mode("known_trajectory")
    chosen = recording.resolve_epc(epc)
    reads = recording.reads(chosen)
    poses = recording.device_poses()
    started = time.perf_counter()
    fit = fit_known_trajectory(
        reads, poses, recording.setup.area, phase_wrap_rad=recording.setup.phase_wrap_rad, options=options
    )
    runtime = time.perf_counter() - started
    cov_xy = fit.covariance[:2, :2]
    target = TargetEstimate(
        x=float(fit.position[0]),
        y=float(fit.position[1]),
        z=float(fit.position[2]) if fit.position.size == 3 else None,
        sigma_x=float(np.sqrt(cov_xy[0, 0])),
        sigma_y=float(np.sqrt(cov_xy[1, 1])),
        frame="world",
        covariance=cov_xy,
    )
    return LocateResult(method="fg", mode="known_trajectory", epc=chosen, runtime_s=runtime, estimates=[], target=target)
