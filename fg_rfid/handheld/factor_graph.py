"""Handheld factor graph: GTSAM smoothing over every SCAN, TURN and MOVE of a session.

The published particle filter (``particle_filter.py``, paper section II-E) keeps only the last
SCAN's cost in its weights and a fixed jitter for everything it does not model. Here every read
of the session is a measurement of one joint problem, solved after each SCAN (the estimate the
device shows) and smoothed at the end.

Variables (keys)
    ``t0`` the target (Point2 in the frame of the user at the first SCAN; Point3 with
    ``estimate_height``); ``x*`` a Pose2 of the user (position = arc centre, theta = facing) at
    every SCAN's start and at the end of every TURN and MOVE; ``a*`` the arc radius of every
    SCAN (Vector1); ``n*`` one nuisance vector per segment: the phase offset of each unwrapped
    run (one channel, no gap; FCC hopping makes a run per dwell), the spline coefficients of
    the hand's wobble of the range and of the IMU's slow heading error; ``p0`` the RSSI level
    at 1 m.

Factors
    - Reads of a SCAN, TURN or MOVE: ``fg_rfid.factors.ArcPhase``, one vector factor
      per segment; the device at ``c + a [cos psi, sin psi]``, ``psi = theta + rot_i`` + heading
      error, ``rot_i`` from the smoothed IMU yaw (paper eq. 19), the centre walking from pose to
      pose during a MOVE (eq. 30 generalised to every read, on a smooth start-stop profile).
      Per-read sigma: the reader's phase noise, multipath (shared by the reads within a
      quarter wavelength of path) and the yaw noise through ``(d phi / d rot)^2 sigma_rot^2``;
      a Huber loss per read.
    - TURN, pauses and MOVE: ``BetweenFactorPose2`` with the IMU's heading change (its slow
      wander grows with the time between the poses); a TURN or a pause barely moves the user,
      a MOVE goes forward (large sigma along the facing from a walking-speed prior, small
      lateral).
    - RSSI: per SCAN, the level of the reads pointing at the tag against the radar equation
      (40 dB a decade from the unknown ``p0``), which tells how much closer the user got when
      the walk, straight at the tag, leaves the phase blind to the distance.
    - Priors: the first SCAN's pose at the origin facing +y (the gauge), every radius about
      0.45 m (sigma 0.15 m, soft bounds of an arm) with a slow random walk between SCANs, the
      nuisances' priors, a weak prior keeping the target within reading range.

Inference
    One SCAN barely observes a far target's distance, so a small bank of hypotheses spans it
    (a range-parameterised bank: each hypothesis adds a log-normal prior on the first SCAN's
    distance), weighted by its Laplace evidence; hypotheses merge when they converge together
    and are dropped when the data rule them out. Each is solved by Levenberg-Marquardt,
    warm-started, after every SCAN, on dense normal equations (``fg_rfid.dense_lm``: a window of
    a few dozen variables, where GTSAM's sparse machinery and its Python callbacks cost more than
    the arithmetic; the phase factors' inner loops are compiled, ``fg_rfid._kernels``); once one
    is left, factors older than the last
    ``window_scans`` iterations are summarised by their marginal, so an update costs the same
    however long the walk, and ``smooth()`` re-solves everything at the end. Sigmas come from
    the joint marginal of the target and the current pose through the Jacobian of (distance,
    bearing). An iSAM2 smoother was measured in place of the warm-started LM: one Gauss-Newton
    step per update, relinearising only what moved, did not converge on these robust, wrapped
    phase factors (its errors several times LM's), so it is not used.

Phase is unwrapped here, not taken from ``session.py``: a walking user's phase moves by up to
~55 rad/s, more than half a wrap between Poisson-spaced reads, so each run is tracked read by
read around every hypothesis's prediction (:func:`track_unwrap`) and split where the wrap
cannot be told.

Conventions: CONTRACT.md section 1 (bearing CCW positive, target to the left positive); the
Pose2 tangent-space convention of the Jacobians is written once in ``fg_rfid/factors.py``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import A, N, P, T, X
from numpy.typing import ArrayLike, NDArray

from fg_rfid import _kernels, dense_lm
from fg_rfid.errors import EstimationError, SessionError
from fg_rfid.estimate import LocateResult, ScanEstimate, TargetEstimate
from fg_rfid.factors import (
    ArcPhase,
    ArcReads,
    Bounds,
    LogRangePrior,
    RssiRange,
    arc_device_positions,
    arc_phase_residual,
    rssi_range_residual,
)
from fg_rfid.handheld.scan_ls import fit_scan
from fg_rfid.signal import wrap_deg
from fg_rfid.handheld.session import Move, Scan, Session, Turn, session_from_recording
from fg_rfid.recording.types import YawSamples
from fg_rfid.signal import SPEED_OF_LIGHT_M_S, TWO_PI, wrap_to_pi


@dataclass(frozen=True)
class HandheldGraphOptions:
    """The noise model and the solver's settings. The noise values are physical quantities of
    a COTS reader, an IMU and a person; none is tuned per scenario.

    Attributes:
        phase_sigma_rad: the reader's phase noise (paper section II-C: 0.1 rad).
        multipath_rad: rms phase error of multipath indoors (reflections some 10 dB below the
            direct path bend the round-trip phase by a few tenths of a radian).
        multipath_length_m: how far the device moves before the multipath error changes (about
            a quarter wavelength): reads closer together along the device's path share it, so
            each read's multipath variance is scaled by the reads within this length.
        imu_noise_deg: white noise of one IMU yaw sample; ``None`` measures it from the
            recording's yaw (second differences), which is what a deployed device would do.
        yaw_bandwidth_s: kernel width of the local-quadratic smoother of the IMU yaw.
        wobble_m: one-sigma wobble of the device's range during a SCAN or TURN: a hand held
            out at arm's length drifts by a couple of centimetres.
        walk_wobble_m: the same during a MOVE (sway of the body, a step profile that is not
            the assumed smooth start and stop), plus ``walk_wobble_frac`` of the step.
        wobble_knot_s: knot spacing of the wobble spline (tremor and sway are below ~2 Hz).
        radius_prior_m: mean and sigma of the arc radius (forearm plus device).
        radius_bounds_m: a sweep radius outside this range is not a person's arm (soft
            bounds, 2 cm sigma beyond them).
        radius_walk_m: change of the radius from one SCAN to the next (one sigma): a person
            holds the device out about the same way each time.
        turn_shift_m: how far a person drifts while turning on the spot or pausing.
        walk_speed_m_s: mean and sigma of the walking speed that gives a MOVE's length prior.
        walk_lateral_frac: sideways error of a step as a fraction of its length (walking a few
            degrees off the facing), plus ``turn_shift_m``.
        imu_wander_deg: the slow error of an orientation filter's yaw (magnetic disturbances,
            gyro integration): the paper's measured 2 deg, changing over seconds. It cancels in
            a rotation measured over a short time and adds up over a longer one, so it enters
            the heading change between two poses as ``2 s^2 (1 - exp(-dt / tau))`` and every
            segment's device headings as a slowly varying error (a spline per SCAN, an offset
            per TURN or MOVE) whose sweep out and back lets the phase see it.
        imu_wander_time_s: ``tau``, how long the wander takes to change.
        imu_wander_knot_s: knot spacing of a SCAN's heading-error spline.
        heading_drift_deg_per_sqrt_s: random walk of the IMU heading between two poses.
        robust_loss: ``huber``, ``cauchy`` or ``gaussian``, applied per read.
        wrap_residuals: wrap phase residuals into half a wrap either side, so that a read a
            whole wrap off (an unwrapping slip, multipath winding the phase round a deep fade)
            costs nothing. Off by default: over a long run (one channel for a whole SCAN) a
            geometry still off by a few centimetres aliases into a wrong minimum; the tracker's
            splits and the robust loss handle slips instead (measured on the Monte Carlo).
        robust_threshold: the robust loss's threshold in sigmas.
        rssi_sigma_db: the part of a SCAN's RSSI error (reads pointing at the tag, about the
            radar equation: 40 dB a decade of distance from an unknown level) that the reads'
            scatter cannot show: the tag's orientation and the user's body shift the level of a
            whole SCAN. The scatter's share is measured per SCAN. ``None`` ignores RSSI.
        rssi_beam_deg: reads within this angle of the device pointing at the tag give the
            SCAN's RSSI (inside the main lobe, the antenna gain is within a dB or two).
        rssi_level_prior_dbm: mean and sigma of the RSSI 1 m from a tag: the link budget of a
            30 dBm reader, a patch antenna and a passive tag's backscatter puts it near -40 dBm,
            give or take the tag's make and orientation.
        target_range_m: sigma of a weak prior on the target around the first SCAN's user: the
            reading range of passive UHF tags.
        range_hypotheses_m: the bank's target distances at the first SCAN, geometrically spaced
            over a passive tag's reading range (up to about 10 m).
        range_sigma_log: sigma of each hypothesis's log-normal range prior; about half the log
            of the spacing ratio, so the bank together is flat in log distance.
        max_hypotheses: the bank's size cap.
        prune_log_weight: a hypothesis this much less likely (log) than the best is dropped.
        merge_mahalanobis: hypotheses whose targets are closer than this many sigmas have
            converged together; the less likely one is dropped.
        report: ``mean`` reports the mixture's mean, ``mode`` the most likely hypothesis.
        min_run_reads: runs with fewer reads carry nothing but their own offset; skipped.
        estimate_height: estimate the tag's height above the device plane (Point3 target; the
            sign of the height is not observable, its size is, so it is taken positive).
        height_prior_m: mean and sigma of that height's prior (the range depends on the height
            squared, flat at zero, so a prior at zero would pin it there).
        max_iterations: Levenberg-Marquardt iterations per solve.
        relative_tolerance: Levenberg-Marquardt stops after a step whose predicted decrease is
            below this fraction of the cost (5e-3 of a cost of a few tens: about a tenth, a few
            tenths of a sigma in the worst direction; the next SCAN's update and the final
            smoothing continue from there). Measured on the Monte Carlo of
            ``comparisons/handheld_fg.py``: 1e-3 gave the same errors and coverage.
        window_scans: factors older than the last this many iterations are summarised by
            their marginal (``None`` keeps every factor live) once the target is known to
            ``linear_fraction`` of its distance.
        linear_fraction: see ``window_scans``.
    """

    phase_sigma_rad: float = 0.1
    multipath_rad: float = 0.3
    multipath_length_m: float = 0.08
    imu_noise_deg: float | None = None
    yaw_bandwidth_s: float = 0.1
    wobble_m: float = 0.02
    walk_wobble_m: float = 0.025
    walk_wobble_frac: float = 0.04
    wobble_knot_s: float = 0.3
    radius_prior_m: tuple[float, float] = (0.45, 0.15)
    radius_bounds_m: tuple[float, float] = (0.25, 0.8)
    radius_walk_m: float = 0.03
    turn_shift_m: float = 0.03
    walk_speed_m_s: tuple[float, float] = (0.9, 0.35)
    walk_lateral_frac: float = 0.05
    imu_wander_deg: float = 2.0
    imu_wander_time_s: float = 3.0
    imu_wander_knot_s: float = 1.0
    heading_drift_deg_per_sqrt_s: float = 0.1
    robust_loss: str = "huber"
    wrap_residuals: bool = False
    robust_threshold: float = 2.0
    rssi_sigma_db: float | None = 1.0
    rssi_beam_deg: float = 25.0
    rssi_level_prior_dbm: tuple[float, float] = (-40.0, 10.0)
    target_range_m: float = 15.0
    range_hypotheses_m: tuple[float, ...] = (0.8, 1.8, 4.0, 9.0)
    range_sigma_log: float = 0.4
    max_hypotheses: int = 5
    prune_log_weight: float = 7.0
    merge_mahalanobis: float = 0.5
    report: str = "mean"
    min_run_reads: int = 3
    estimate_height: bool = False
    height_prior_m: tuple[float, float] = (0.5, 0.5)
    max_iterations: int = 30
    relative_tolerance: float = 5e-3
    window_scans: int | None = 2
    linear_fraction: float = 0.1

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> HandheldGraphOptions:
        """``HandheldGraphOptions`` from keyword options (``params=`` or field names)."""
        base = options.pop("params", None) or cls()
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - names)
        if unknown:
            raise EstimationError(f"unknown factor-graph option(s) {', '.join(unknown)}; options are {', '.join(sorted(names))}")
        return replace(base, **options)


# -- the IMU yaw ------------------------------------------------------------------------------


class YawTrack:
    """The IMU yaw, smoothed piecewise between command markers.

    The device's yaw is smooth within a command, but kinks where one starts (a SCAN sweeps off
    from rest), so yaw is smoothed only with samples of the same interval: a local-quadratic
    kernel fit (``yaw_bandwidth_s``) for reads, and the mean of the still pause before a SCAN
    for the facing the SCAN starts with (the contract: the device points straight ahead there).

    Args:
        yaw: unwrapped IMU yaw samples (``Session.yaw``).
        bandwidth_s: kernel width of the local fit.
        noise_rad: white noise of one sample; ``None`` measures it from second differences.
    """

    def __init__(self, yaw: YawSamples, bandwidth_s: float = 0.1, noise_rad: float | None = None):
        if len(yaw) < 2:
            raise SessionError("the session has fewer than 2 IMU yaw samples: rotations cannot be measured")
        self.t_s = (yaw.t_ns - yaw.t_ns[0]).astype(float) * 1e-9
        self.t0_ns = int(yaw.t_ns[0])
        self.yaw = np.asarray(yaw.yaw_rad, dtype=float)
        self.bandwidth_s = float(bandwidth_s)
        self.rate_hz = (len(yaw) - 1) / max(self.t_s[-1] - self.t_s[0], 1e-9)
        if noise_rad is None:
            # White noise e gives second differences of variance 6 sigma^2; the motion's own
            # curvature (a few rad/s^2 times dt^2) is far below that at IMU rates.
            d2 = np.diff(self.yaw, 2)
            mad = np.median(np.abs(d2 - np.median(d2))) if d2.size else 0.0
            noise_rad = 1.4826 * mad / math.sqrt(6.0)
        self.noise_rad = max(float(noise_rad), math.radians(0.05))

    def _sec(self, t_ns: ArrayLike) -> NDArray[np.float64]:
        return (np.asarray(t_ns, dtype=np.int64) - self.t0_ns).astype(float) * 1e-9

    def _interval(self, lo_ns: int, hi_ns: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        lo, hi = self._sec(lo_ns), self._sec(hi_ns)
        i0, i1 = np.searchsorted(self.t_s, [lo, hi], side="left")
        i1 = np.searchsorted(self.t_s, hi, side="right")
        return self.t_s[i0:i1], self.yaw[i0:i1]

    def fit(self, t_ns: ArrayLike, lo_ns: int, hi_ns: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Smoothed yaw and its one-sigma error at ``t_ns``, from the samples in ``[lo, hi]``.

        Local quadratic regression with a Gaussian kernel; ``sigma = noise * ||l||`` with ``l``
        the equivalent kernel, so one-sided fits at an interval's ends come out less certain.
        """
        q = self._sec(t_ns)
        ts, ys = self._interval(lo_ns, hi_ns)
        if ts.size < 4:
            ts, ys = self._interval(lo_ns - int(0.5e9), hi_ns + int(0.5e9))
        if ts.size < 2:
            return np.interp(q, self.t_s, self.yaw), np.full(q.shape, self.noise_rad)
        h = max(self.bandwidth_s, 2.5 / self.rate_hz)
        mean = float(ys.mean())
        fitted, norm = _kernels.local_quadratic(np.ascontiguousarray(q, dtype=float), ts, ys - mean, h)
        return fitted + mean, self.noise_rad * norm

    def still(self, lo_ns: int, hi_ns: int, longest_s: float = 0.6) -> tuple[float, float] | None:
        """Mean yaw of a still interval (its last ``longest_s``) and its sigma; ``None`` if it
        holds fewer than 5 samples."""
        ts, ys = self._interval(max(lo_ns, hi_ns - int(longest_s * 1e9)), hi_ns)
        if ts.size < 5:
            return None
        return float(ys.mean()), self.noise_rad / math.sqrt(ts.size)

    def white_equivalent_sigma(self, read_t_ns: ArrayLike, smoothed_sigma: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per-read rotation sigma that carries the right information when the smoothed errors
        of neighbouring reads are correlated: reads denser than IMU samples share them, so each
        read is worth the IMU samples in its share of time, and never more than its own fit."""
        t = self._sec(read_t_ns)
        if t.size < 2:
            return smoothed_sigma
        spacing = np.gradient(t) if t.size > 2 else np.full(t.size, np.diff(t)[0])
        share = np.maximum(spacing, 1e-4) * self.rate_hz
        return np.maximum(smoothed_sigma, self.noise_rad / np.sqrt(np.maximum(share, 1e-3)))


# -- the wobble spline ------------------------------------------------------------------------


def wobble_basis(t_s: ArrayLike, duration_s: float, knot_s: float) -> NDArray[np.float64]:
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
_BSPLINE_MEAN_SQUARE = float(np.mean(np.sum(wobble_basis(np.linspace(0, 1, 2001)[:-1], 1.0, 1.0) ** 2, axis=1)))


#: Prior sigma of a phase offset: free (any offset is possible), yet keeps the prior proper.
_FREE_SIGMA = 1e4


def _reads_within(device_xy: NDArray[np.float64], length_m: float) -> NDArray[np.float64]:
    """For every read, how many reads (itself included) lie within ``length_m / 2`` of it along
    the device's path: they see the same multipath, so they count as one measurement of it."""
    step = np.linalg.norm(np.diff(device_xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(step)])
    lo = np.searchsorted(s, s - 0.5 * length_m, side="left")
    hi = np.searchsorted(s, s + 0.5 * length_m, side="right")
    return (hi - lo).astype(float)


def _ease(tau: NDArray[np.float64]) -> NDArray[np.float64]:
    """Fraction of a step done at normalised time tau: people start and stop smoothly."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(tau, 0.0, 1.0))


# -- phase unwrapping ------------------------------------------------------------------------


def track_unwrap(t_s: NDArray[np.float64], wrapped: NDArray[np.float64], wrap_rad: float,
                 model_aided: bool = False, phase_sigma_rad: float = 0.3) -> tuple[NDArray[np.float64], NDArray[np.bool_], float]:
    """Unwraps one run of phase by tracking its value and rate (a constant-rate Kalman filter).

    ``np.unwrap`` assumes consecutive reads differ by less than half a wrap; a walking user's
    phase changes by up to ~55 rad/s, which Poisson read gaps of a few tens of ms break. The
    rate changes slowly (people start and stop smoothly), so each read's wrap is the one
    nearest the tracked prediction. Where the prediction is too uncertain to tell the wrap
    (a long gap) or a read lands far from it, the run is split: ``starts[i]`` marks reads that
    begin a new run.

    Args:
        t_s: read times (s), increasing.
        wrapped: phase in ``[0, wrap_rad)`` (or a wrapped difference from a model's prediction).
        wrap_rad: the wrap, 2 pi or pi.
        model_aided: the phase is a difference from a model's prediction, whose rate and
            acceleration are small; otherwise the raw phase, which starts from rest.
        phase_sigma_rad: per-read noise of the tracked phase.

    Returns:
        ``(unwrapped, starts, score)``: ``score`` is the sum of the squared normalised
        innovations plus a penalty per split, lower for a better-fitting track.
    """
    return _kernels.track_unwrap(np.ascontiguousarray(t_s, dtype=float), np.ascontiguousarray(wrapped, dtype=float),
                                 float(wrap_rad), bool(model_aided), float(phase_sigma_rad), _SPLIT_SCORE)


#: Score of splitting a run (a new offset): worth a few sigma of innovation.
_SPLIT_SCORE = 9.0


# -- the graph --------------------------------------------------------------------------------


@dataclass
class _Pose:
    """A user pose variable: its key, the time its facing refers to, and the IMU yaw there."""

    key: int
    t_ns: int
    yaw_rad: float
    yaw_sigma_rad: float


@dataclass
class _ScanRecord:
    """A SCAN's index, end time, pose and radius, and where its factors start in the graph."""

    index: int
    t_end_ns: int
    pose: _Pose
    radius_key: int
    first_factor: int


@dataclass
class _SegmentReads:
    """A segment's reads before unwrapping: times from the segment's start, reported phase,
    the session's runs, wavenumbers, device rotations and their sigma, MOVE fraction, basis."""

    t_s: NDArray[np.float64]
    reported_rad: NDArray[np.float64]
    session_phase_rad: NDArray[np.float64]
    run: NDArray[np.int64]
    wavenumber: NDArray[np.float64]
    rot_rad: NDArray[np.float64]
    rot_sigma_rad: NDArray[np.float64]
    fraction: NDArray[np.float64] | None
    basis: NDArray[np.float64]
    heading_basis: NDArray[np.float64]
    heading_sigma: NDArray[np.float64]


@dataclass
class _Hypothesis:
    """One member of the bank: a range hypothesis for the first SCAN (its anchor prior) and its
    own solution of the shared graph, with its evidence weight and joint covariance of the
    target and the latest SCAN's pose."""

    values: gtsam.Values
    anchor: LogRangePrior
    range_m: float
    prior_cost: float = 0.0
    graph: gtsam.NonlinearFactorGraph = field(default_factory=gtsam.NonlinearFactorGraph)
    #: For every factor of ``graph``, its native factor or None (see ``HandheldGraph.natives``).
    natives: list[Any] = field(default_factory=list)
    n_factors: int = 0
    summary: list[Any] = field(default_factory=list)
    summary_error: float = 0.0
    window_start: int = 0
    error: float = 0.0
    log_weight: float = 0.0
    weight: float = 1.0
    covariance: NDArray[np.float64] = field(default_factory=lambda: np.zeros((5, 5)))


def _pose_vec(pose: gtsam.Pose2) -> NDArray[np.float64]:
    return np.array([pose.x(), pose.y(), pose.theta()])


def distance_bearing_jacobian(target_xy: NDArray[np.float64], pose: gtsam.Pose2) -> tuple[float, float, NDArray[np.float64]]:
    """``(distance, bearing_rad, J)``: the target's distance and bearing from a user pose and
    their Jacobian (2, 5) with respect to ``[T (2), pose (3, local tangent space)]``."""
    c = np.array([pose.x(), pose.y()])
    r = np.array([[math.cos(pose.theta()), -math.sin(pose.theta())], [math.sin(pose.theta()), math.cos(pose.theta())]])
    v = target_xy[:2] - c
    dist = float(np.hypot(v[0], v[1]))
    bearing = float(wrap_to_pi(math.atan2(v[1], v[0]) - pose.theta()))
    dd = v / max(dist, 1e-9)
    db = np.array([-v[1], v[0]]) / max(dist**2, 1e-12)
    jac = np.zeros((2, 5))
    jac[0, :2], jac[0, 2:4] = dd, -dd @ r
    jac[1, :2], jac[1, 2:4], jac[1, 4] = db, -db @ r, -1.0
    return dist, bearing, jac


def user_frame_jacobian(target_xy: NDArray[np.float64], pose: gtsam.Pose2) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The target in the user's frame (user at the origin facing +y) and its Jacobian (2, 5)
    with respect to ``[T (2), pose (3, local)]``."""
    phi = math.pi / 2 - pose.theta()
    rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    v = target_xy[:2] - np.array([pose.x(), pose.y()])
    p = rot @ v
    jac = np.zeros((2, 5))
    jac[:, :2] = rot
    jac[:, 2:4] = -rot @ np.array([[math.cos(pose.theta()), -math.sin(pose.theta())], [math.sin(pose.theta()), math.cos(pose.theta())]])
    jac[:, 4] = -np.array([-p[1], p[0]])
    return p, jac


class HandheldGraph:
    """The streaming estimator: feed segments in time order, read the estimate after a SCAN.

    ``add_scan`` returns the estimate available once the SCAN ended (the device's display);
    ``target()`` is the smoothed target in the first SCAN's frame. TURN and MOVE segments need
    the session's IMU yaw (``Session.yaw``, given once here or with each segment) to turn
    reads into device headings.

    Args:
        params: the noise model and solver settings.
        phase_wrap_rad: the reader's phase wrap (pi or 2 pi).
        yaw: the session's unwrapped IMU yaw; a streaming caller passes it, grown, with each
            segment instead.

    Example::

        graph = HandheldGraph()
        for it in session:
            estimate = graph.add_scan(it.scan, session.yaw)
            if it.turn: graph.add_turn(it.turn, session.yaw)
            if it.move: graph.add_move(it.move, session.yaw)
        target = graph.target()
    """

    def __init__(self, params: HandheldGraphOptions | None = None, phase_wrap_rad: float = TWO_PI,
                 yaw: YawSamples | None = None):
        self.params = params or HandheldGraphOptions()
        self.phase_wrap_rad = float(phase_wrap_rad)
        self.graph = gtsam.NonlinearFactorGraph()
        #: For every factor of ``graph``, the native factor it wraps (``dense_lm``), or None.
        self.natives: list[Any] = []
        self.hypotheses: list[_Hypothesis] = []
        self.scans: list[_ScanRecord] = []
        self.estimates: list[ScanEstimate] = []
        self.update_times_s: list[float] = []
        #: The reads of every phase factor, in the order the factors were added.
        self.phase_reads: list[ArcReads] = []
        self._poses: list[_Pose] = []
        self._last_end_ns: int | None = None
        self._yaw: YawTrack | None = None
        self._target_dim = 3 if self.params.estimate_height else 2
        self._rssi_started = False
        self._smoothed_at = -1
        self._yaw_track(yaw)

    # -- inputs ---------------------------------------------------------------------------

    def _yaw_track(self, yaw: YawSamples | None) -> YawTrack | None:
        if yaw is not None and (self._yaw is None or len(yaw) != self._yaw.yaw.size):
            noise = None if self.params.imu_noise_deg is None else math.radians(self.params.imu_noise_deg)
            self._yaw = YawTrack(yaw, self.params.yaw_bandwidth_s, noise)
        return self._yaw

    def _add(self, factor: gtsam.NonlinearFactor | Any) -> None:
        """Adds a GTSAM factor, or a native one (``fg_rfid.dense_lm.NativeFactor``) wrapped."""
        if isinstance(factor, gtsam.NonlinearFactor):
            self.graph.add(factor)
            self.natives.append(None)
        else:
            self.graph.add(dense_lm.custom_factor(factor))
            self.natives.append(factor)

    def _new_pose(self, t_ns: int, yaw_rad: float, yaw_sigma: float) -> _Pose:
        pose = _Pose(X(len(self._poses)), int(t_ns), float(yaw_rad), float(yaw_sigma))
        self._poses.append(pose)
        return pose

    def _link(self, prev: _Pose, new: _Pose, forward_m: float, sigma_forward: float, sigma_lateral: float) -> None:
        """BetweenFactorPose2 prev -> new: ``forward_m`` along the facing, the IMU's heading change."""
        p = self.params
        dt = abs(new.t_ns - prev.t_ns) * 1e-9
        sigma_heading = math.sqrt(prev.yaw_sigma_rad**2 + new.yaw_sigma_rad**2 + self._wander_var(dt)
                                  + math.radians(p.heading_drift_deg_per_sqrt_s) ** 2 * dt)
        measured = gtsam.Pose2(forward_m, 0.0, new.yaw_rad - prev.yaw_rad)
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_forward, sigma_lateral, sigma_heading]))
        self._add(gtsam.BetweenFactorPose2(prev.key, new.key, measured, noise))

    def _wander_var(self, dt_s: float) -> float:
        """Variance of the IMU wander's change over ``dt_s`` (rad^2)."""
        p = self.params
        return 2.0 * math.radians(p.imu_wander_deg) ** 2 * (1.0 - math.exp(-dt_s / p.imu_wander_time_s))

    def _segment_reads(self, seg: Scan | Turn | Move, anchor: _Pose, yaw: YawTrack | None,
                       rot_rad: NDArray[np.float64] | None, moving: bool) -> _SegmentReads | None:
        """The segment's reads with device rotations, their sigma, the MOVE fraction and the
        wobble basis; ``None`` when the segment has no read."""
        if len(seg) == 0:
            return None
        t_ns = seg.t_ns
        if yaw is None:
            # No IMU samples: the SCAN's own rotations, or a device held straight ahead.
            rot = np.zeros(len(seg)) if rot_rad is None else rot_rad
            rot_sigma = np.full(len(seg), math.radians(self.params.imu_wander_deg))
        else:
            smoothed, sigma = yaw.fit(t_ns, seg.t_start_ns, seg.t_end_ns)
            rot = smoothed - anchor.yaw_rad
            rot_sigma = yaw.white_equivalent_sigma(t_ns, sigma)
        t_rel = (t_ns - seg.t_start_ns).astype(float) * 1e-9
        duration = max(seg.duration_s, 1e-3)
        heading_basis, heading_sigma = self._heading_basis(t_rel, duration, (anchor.t_ns - seg.t_start_ns) * 1e-9)
        return _SegmentReads(
            t_s=t_rel,
            reported_rad=np.asarray(seg.reads.phase_rad, dtype=float),
            session_phase_rad=np.asarray(seg.phase_rad, dtype=float),
            run=np.asarray(seg.run),
            wavenumber=4.0 * np.pi * seg.frequency_hz / SPEED_OF_LIGHT_M_S,
            rot_rad=rot,
            rot_sigma_rad=rot_sigma,
            fraction=_ease(t_rel / duration) if moving else None,
            basis=wobble_basis(t_rel, duration, self.params.wobble_knot_s),
            heading_basis=heading_basis,
            heading_sigma=heading_sigma,
        )

    def _heading_basis(self, t_rel: NDArray[np.float64], duration: float,
                       anchor_rel: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Basis and prior sigmas of the IMU's heading error since the anchor pose's facing.

        A SCAN's anchor is its own start, where the error is zero by definition: a spline
        ``V(t) = B(t) - B(0)``, its coefficients sized so the error's variance at the end is
        the wander's over the SCAN. A TURN's or MOVE's anchor lies before it: the error is then
        about constant over the segment, one offset sized by the wander since the anchor.
        """
        p = self.params
        if anchor_rel >= -1e-6:
            knots = wobble_basis(np.concatenate([[0.0], [duration], t_rel]), duration, p.imu_wander_knot_s)
            basis = knots[2:] - knots[0]
            spread = float(np.sum((knots[1] - knots[0]) ** 2))
            sigma = math.sqrt(self._wander_var(duration) / max(spread, 1e-9))
            return basis, np.full(basis.shape[1], sigma)
        mid = 0.5 * duration - anchor_rel
        return np.ones((t_rel.size, 1)), np.array([math.sqrt(self._wander_var(mid))])

    def _unwrap(self, seg: _SegmentReads, anchor: _Pose, radius_key: int,
                end: _Pose | None) -> tuple[ArcReads, NDArray[np.float64]] | None:
        """Unwraps the segment's phase and splits it into runs: the reads of the runs long
        enough to keep (sigma still to be set) and their rotation sigma; ``None`` if none is.

        The phase is tracked read by read (:func:`track_unwrap`), around the prediction of each
        hypothesis in turn and around none: what is tracked is the slow difference between
        the phase and a model that roughly knows the motion (a walking user's phase can move by
        more than half a wrap between two reads). The track with the best innovation score
        wins, so a wrong hypothesis cannot corrupt the data. Wherever the next read's wrap
        cannot be told, a new run (a new offset) starts.
        """
        p = self.params
        n = seg.t_s.size
        arc = ArcReads(phase_rad=seg.reported_rad, wavenumber=seg.wavenumber, rot_rad=seg.rot_rad,
                       run=np.zeros(n, dtype=np.int64), sigma_rad=np.ones(n), fraction=seg.fraction, basis=seg.basis,
                       heading_basis=seg.heading_basis)
        predictions: list[tuple[NDArray[np.float64], bool]] = [(np.zeros(n), False)]
        for h in self.hypotheses:
            v = h.values
            if not v.exists(anchor.key):
                continue
            pose_b = _pose_vec(v.atPose2(end.key)) if end is not None else None
            r, _ = arc_phase_residual(_pose_vec(v.atPose2(anchor.key)), float(v.atVector(radius_key)[0]),
                                      self._target_of(v), np.zeros(1), arc, pose_b=pose_b)
            predictions.append((seg.reported_rad - r, True))
        best: tuple[float, NDArray[np.float64], NDArray[np.int64]] | None = None
        for predicted, aided in predictions:
            phase = np.empty(n)
            run = np.empty(n, dtype=np.int64)
            next_run, score = 0, 0.0
            for r_id in np.unique(seg.run):
                idx = np.flatnonzero(seg.run == r_id)
                x = np.mod(seg.reported_rad[idx] - predicted[idx], self.phase_wrap_rad)
                tracked, starts, sc = track_unwrap(seg.t_s[idx], x, self.phase_wrap_rad, model_aided=aided)
                phase[idx] = tracked + predicted[idx]
                run[idx] = next_run + np.cumsum(starts)
                next_run = int(run[idx].max()) + 1
                score += sc
            if best is None or score < best[0]:
                best = (score, phase, run)
        assert best is not None
        _, phase, run = best
        counts = np.bincount(run)
        keep = counts[run] >= p.min_run_reads
        # Sparse reads of a far tag can leave the tracker unsure of every wrap (a pi-ambiguous
        # reader halves its margin); the session's plain unwrapping then keeps more of them.
        session_keep = np.bincount(seg.run)[seg.run] >= p.min_run_reads
        if session_keep.sum() > 2 * keep.sum():
            phase, run, keep = seg.session_phase_rad, seg.run, session_keep
        if not keep.any():
            return None
        _, local = np.unique(run[keep], return_inverse=True)
        reads = ArcReads(phase_rad=phase[keep], wavenumber=seg.wavenumber[keep], rot_rad=seg.rot_rad[keep],
                         run=local.ravel().astype(np.int64), sigma_rad=np.ones(int(keep.sum())),
                         fraction=None if seg.fraction is None else seg.fraction[keep], basis=seg.basis[keep],
                         heading_basis=seg.heading_basis[keep])
        return reads, seg.rot_sigma_rad[keep]

    def _phase_factor(self, unwrapped: tuple[ArcReads, NDArray[np.float64]], seg: _SegmentReads, anchor: _Pose,
                      radius_key: int, wobble_sigma_m: float, end: _Pose | None, reference: _Hypothesis) -> None:
        """Adds the segment's phase factor and its nuisance vector (the runs' offsets, free,
        the range wobble's and the heading error's coefficients, under their priors), and
        initialises it everywhere.

        Per-read sigmas come from the reference hypothesis's geometry: the rotation noise's
        effect depends on the bearing, which every hypothesis shares.
        """
        reads, rot_sigma = unwrapped
        p = self.params
        nuisance_key = N(len(self.phase_reads))
        v = reference.values
        pose_a = _pose_vec(v.atPose2(anchor.key))
        pose_b = _pose_vec(v.atPose2(end.key)) if end is not None else None
        radius = float(v.atVector(radius_key)[0])
        _, jac = arc_phase_residual(pose_a, radius, self._target_of(v), np.zeros(reads.n_runs), reads, pose_b=pose_b)
        sharing = _reads_within(arc_device_positions(pose_a, radius, reads, pose_b), p.multipath_length_m)
        # Per-read variance: reader noise, multipath (shared by reads close along the path) and
        # the IMU's rotation error through d phi / d rot.
        sigma = np.sqrt(p.phase_sigma_rad**2 + sharing * p.multipath_rad**2 + (jac.pose_a[:, 2] * rot_sigma) ** 2)
        reads = replace(reads, sigma_rad=sigma)
        self.phase_reads.append(reads)
        self._add(ArcPhase(
            reads, anchor.key, radius_key, T(0), nuisance_key, pose_b_key=None if end is None else end.key,
            target_dim=self._target_dim, loss=p.robust_loss, threshold=p.robust_threshold,
            wrap_rad=self.phase_wrap_rad if p.wrap_residuals else None,
        ))
        m, k, n_heading = reads.n_runs, reads.basis.shape[1], seg.heading_sigma.size
        coef_sigma = wobble_sigma_m / math.sqrt(_BSPLINE_MEAN_SQUARE)
        sigmas = np.concatenate([np.full(m, _FREE_SIGMA), np.full(k, coef_sigma), seg.heading_sigma])
        self._add(gtsam.PriorFactorVector(nuisance_key, np.zeros(sigmas.size), gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
        for h in self.hypotheses:
            hv = h.values
            pb = _pose_vec(hv.atPose2(end.key)) if end is not None else None
            r, _ = arc_phase_residual(_pose_vec(hv.atPose2(anchor.key)), float(hv.atVector(radius_key)[0]),
                                      self._target_of(hv), np.zeros(m), reads, pose_b=pb)
            offsets = [_circular_mean(r[reads.run == j], self.phase_wrap_rad) for j in range(m)]
            hv.insert(nuisance_key, np.concatenate([offsets, np.zeros(k + n_heading)]))

    def _rssi_factor(self, scan: Scan, seg: _SegmentReads, pose: _Pose, radius_key: int) -> None:
        """Adds the SCAN's RSSI against the radar equation (:func:`rssi_range_residual`): the
        median RSSI of the reads taken with the device pointing at the tag. One SCAN says little
        (the level at 1 m is unknown); across SCANs it measures how much closer the user got,
        which the phase of a walk straight at the tag cannot."""
        p = self.params
        rssi = np.asarray(scan.reads.rssi_dbm, dtype=float)
        if p.rssi_sigma_db is None or not np.isfinite(rssi).any():
            return
        v = self.hypotheses[0].values
        centre = v.atPose2(pose.key)
        target = self._target_of(v)
        positions = ArcReads(seg.reported_rad, seg.wavenumber, seg.rot_rad, seg.run, np.ones(seg.t_s.size))
        device = arc_device_positions(_pose_vec(centre), float(v.atVector(radius_key)[0]), positions)
        heading = centre.theta() + seg.rot_rad
        off = wrap_to_pi(np.arctan2(target[1] - device[:, 1], target[0] - device[:, 0]) - heading)
        pointing = (np.abs(off) < math.radians(p.rssi_beam_deg)) & np.isfinite(rssi)
        if pointing.sum() < 5:
            return
        level = float(np.median(rssi[pointing]))
        # The level's sigma: the reads' own scatter (fading, reader noise) over the independent
        # fades the device passed (about one per multipath length of its path), and a floor for
        # what scatter cannot show (the tag's orientation, the user's body).
        path = device[pointing]
        independent = max(1.0, float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))) / p.multipath_length_m)
        independent = min(independent, float(pointing.sum()))
        scatter = 1.4826 * float(np.median(np.abs(rssi[pointing] - level)))
        # A median's variance is pi/2 times a mean's.
        sigma_db = math.sqrt(0.5 * math.pi * scatter**2 / independent + p.rssi_sigma_db**2)
        self._add(RssiRange(pose.key, radius_key, T(0), P(0), level, sigma_db, self._target_dim))
        for h in self.hypotheses:
            if not h.values.exists(P(0)):
                r, _ = rssi_range_residual(_pose_vec(h.values.atPose2(pose.key)), float(h.values.atVector(radius_key)[0]),
                                           self._target_of(h.values), 0.0, level, 1.0)
                h.values.insert(P(0), np.array([float(r[0])]))
        if not self._rssi_started:
            self._rssi_started = True
            mean, spread = p.rssi_level_prior_dbm
            self._add(gtsam.PriorFactorVector(P(0), np.array([mean]), gtsam.noiseModel.Isotropic.Sigma(1, spread)))

    def _target_of(self, values: gtsam.Values) -> NDArray[np.float64]:
        return np.asarray(values.atPoint2(T(0)) if self._target_dim == 2 else values.atPoint3(T(0)), dtype=float)

    # -- segments -----------------------------------------------------------------------------

    def add_scan(self, scan: Scan, yaw: YawSamples | None = None) -> ScanEstimate:
        """Adds a SCAN, solves, and returns the estimate relative to the user at this SCAN.

        Args:
            scan: the SCAN (``session.py``).
            yaw: the session's unwrapped IMU yaw; without it the SCAN's own ``rot_rad`` is used
                (unsmoothed, 2 deg per read assumed).

        Raises:
            EstimationError: the SCAN has no run with enough reads, or the solver fails.
        """
        start = time.perf_counter()
        p = self.params
        first_factor = self.graph.size()
        track = self._yaw_track(yaw)
        if len(scan) == 0:
            raise EstimationError(f"SCAN {scan.index} has no reads of the target: nothing to estimate")
        facing, facing_sigma = scan.yaw_start_rad, math.radians(2.0)
        if track is not None:
            lo = self._last_end_ns if self._last_end_ns is not None else scan.t_start_ns - int(1e9)
            still = track.still(lo, scan.t_start_ns)
            if still is None:
                fitted, sig = track.fit(np.array([scan.t_start_ns]), scan.t_start_ns, scan.t_end_ns)
                still = (float(fitted[0]), float(sig[0]))
            facing, facing_sigma = still
        prev = self._poses[-1] if self._poses else None
        pose = self._new_pose(scan.t_start_ns, facing, facing_sigma)
        radius_key = A(len(self.scans))
        seg = self._segment_reads(scan, pose, track, scan.rot_rad, moving=False)
        assert seg is not None
        first = prev is None
        unwrapped = self._unwrap(seg, pose, radius_key, None) if first else None
        if first and unwrapped is None:
            raise EstimationError(f"SCAN {scan.index} has no channel run with {p.min_run_reads} or more reads: nothing to fit")
        if first:
            self._add(gtsam.PriorFactorPose2(pose.key, gtsam.Pose2(0.0, 0.0, math.pi / 2),
                                                  gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
            if self._target_dim == 2:
                self._add(gtsam.PriorFactorPoint2(T(0), np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, p.target_range_m)))
            else:
                # Only the height's size is observable (the range depends on its square), so
                # the height is taken positive, about a shelf's from a hand's.
                mean, sigma = p.height_prior_m
                self._add(gtsam.PriorFactorPoint3(T(0), np.array([0.0, 0.0, mean]), gtsam.noiseModel.Diagonal.Sigmas(
                    np.array([p.target_range_m, p.target_range_m, sigma]))))
        else:
            self._link(prev, pose, 0.0, p.turn_shift_m, p.turn_shift_m)
        self._add(gtsam.PriorFactorVector(radius_key, np.array([p.radius_prior_m[0]]),
                                               gtsam.noiseModel.Isotropic.Sigma(1, p.radius_prior_m[1])))
        self._add(Bounds(radius_key, *p.radius_bounds_m, sigma=0.02))
        if self.scans:
            self._add(gtsam.BetweenFactorVector(self.scans[-1].radius_key, radius_key, np.zeros(1),
                                                     gtsam.noiseModel.Isotropic.Sigma(1, p.radius_walk_m)))
        if first:
            assert unwrapped is not None
            self._start_bank(pose, radius_key, unwrapped[0])
        else:
            for h in self.hypotheses:
                prev_pose = h.values.atPose2(prev.key)
                h.values.insert(pose.key, prev_pose.compose(gtsam.Pose2(0.0, 0.0, pose.yaw_rad - prev.yaw_rad)))
                h.values.insert(radius_key, np.array([float(h.values.atVector(self.scans[-1].radius_key)[0])]))
            unwrapped = self._unwrap(seg, pose, radius_key, None)
            if unwrapped is None:
                raise EstimationError(f"SCAN {scan.index} has no channel run with {p.min_run_reads} or more reads: nothing to fit")
        self.scans.append(_ScanRecord(scan.index, int(scan.t_end_ns), pose, radius_key, first_factor))
        self._phase_factor(unwrapped, seg, pose, radius_key, p.wobble_m, None, self.hypotheses[0])
        self._rssi_factor(scan, seg, pose, radius_key)
        self._last_end_ns = int(scan.t_end_ns)
        self._solve()
        estimate = self.estimate()
        self.estimates.append(estimate)
        self.update_times_s.append(time.perf_counter() - start)
        return estimate

    def _start_bank(self, pose: _Pose, radius_key: int, reads: ArcReads) -> None:
        """The hypotheses after the first SCAN: the single-scan fit's bearing at every distance
        of ``range_hypotheses_m``, each held there by a log-normal range prior (a
        range-parameterised bank: one SCAN barely observes a far target's distance)."""
        p = self.params
        try:
            fit = fit_scan(reads.phase_rad, reads.rot_rad, 4.0 * np.pi / reads.wavenumber,
                           radius_m=p.radius_prior_m[0], run=reads.run)
            bearing = math.radians(fit.bearing_deg)
        except EstimationError:
            bearing = 0.0
        for d in p.range_hypotheses_m:
            values = gtsam.Values()
            values.insert(pose.key, gtsam.Pose2(0.0, 0.0, math.pi / 2))
            values.insert(radius_key, np.array([p.radius_prior_m[0]]))
            xy = np.array([-d * math.sin(bearing), d * math.cos(bearing)])
            values.insert(T(0), xy if self._target_dim == 2 else np.array([xy[0], xy[1], p.height_prior_m[0]]))
            # Each hypothesis is a proper prior on the target's position: log-normal in range and
            # uniform in bearing, p(T) = N(log r; log d, s) / (2 pi r^2). Its -log is
            # 0.5 ((log r - log d + 2 s^2) / s)^2 + 2 log d + const: a log-normal factor centred
            # at d exp(-2 s^2), plus a constant that enters the hypothesis's weight.
            centre = d * math.exp(-2.0 * p.range_sigma_log**2)
            anchor = LogRangePrior(T(0), np.zeros(2), centre, p.range_sigma_log, self._target_dim)
            hypothesis = _Hypothesis(values, anchor, d, prior_cost=2.0 * math.log(d))
            hypothesis.graph.add(dense_lm.custom_factor(anchor))
            hypothesis.natives.append(anchor)
            self.hypotheses.append(hypothesis)

    def _anchor(self) -> _Pose:
        if not self._poses:
            raise SessionError("a TURN or MOVE came before the first SCAN: a session starts with a SCAN")
        return self._poses[-1]

    def add_turn(self, turn: Turn, yaw: YawSamples | None = None) -> None:
        """Adds a TURN: the IMU's heading change, and its reads (the device swings with the body).

        Args:
            turn: the TURN (``session.py``).
            yaw: the session's unwrapped IMU yaw (or the one given before); without any, the
                TURN's angle links the poses and its reads, whose headings are unknown, are left out.
        """
        p = self.params
        track = self._yaw_track(yaw)
        prev = self._anchor()
        if track is not None:
            end_yaw, end_sigma = track.fit(np.array([turn.t_end_ns]), turn.t_start_ns, turn.t_end_ns)
            pose = self._new_pose(turn.t_end_ns, float(end_yaw[0]), float(end_sigma[0]))
        else:
            pose = self._new_pose(turn.t_end_ns, prev.yaw_rad + turn.turn_rad, math.radians(p.imu_wander_deg))
        self._link(prev, pose, 0.0, p.turn_shift_m, p.turn_shift_m)
        for h in self.hypotheses:
            h.values.insert(pose.key, h.values.atPose2(prev.key).compose(gtsam.Pose2(0.0, 0.0, pose.yaw_rad - prev.yaw_rad)))
        radius_key = self.scans[-1].radius_key
        seg = self._segment_reads(turn, prev, track, None, moving=False) if track is not None else None
        unwrapped = None if seg is None else self._unwrap(seg, prev, radius_key, None)
        if unwrapped is not None:
            self._phase_factor(unwrapped, seg, prev, radius_key, p.wobble_m, None, self.hypotheses[0])
        self._last_end_ns = int(turn.t_end_ns)

    def add_move(self, move: Move, yaw: YawSamples | None = None) -> None:
        """Adds a MOVE: a forward step of unknown length, measured by the phase of its reads.

        Args:
            move: the MOVE (``session.py``).
            yaw: the session's unwrapped IMU yaw (or the one given before); without any, the
                device is taken as held straight ahead and the step's heading change as measured.
        """
        p = self.params
        track = self._yaw_track(yaw)
        prev = self._anchor()
        if track is not None:
            end_yaw, end_sigma = track.fit(np.array([move.t_end_ns]), move.t_start_ns, move.t_end_ns)
            pose = self._new_pose(move.t_end_ns, float(end_yaw[0]), float(end_sigma[0]))
        else:
            pose = self._new_pose(move.t_end_ns, prev.yaw_rad + move.heading_change_rad, math.radians(p.imu_wander_deg))
        step_prior = p.walk_speed_m_s[0] * move.duration_s
        sigma_step = p.walk_speed_m_s[1] * move.duration_s + 0.1
        self._link(prev, pose, step_prior, sigma_step, p.walk_lateral_frac * step_prior + p.turn_shift_m)
        turn = gtsam.Pose2(step_prior, 0.0, pose.yaw_rad - prev.yaw_rad)
        for h in self.hypotheses:
            h.values.insert(pose.key, h.values.atPose2(prev.key).compose(turn))
        radius_key = self.scans[-1].radius_key
        seg = self._segment_reads(move, prev, track, None, moving=True)
        unwrapped = None if seg is None else self._unwrap(seg, prev, radius_key, pose)
        if unwrapped is not None:
            for h in self.hypotheses:
                step = self._step_search(h, prev, pose, radius_key, unwrapped[0], step_prior)
                h.values.update(pose.key, h.values.atPose2(prev.key).compose(
                    gtsam.Pose2(step, 0.0, pose.yaw_rad - prev.yaw_rad)))
            wobble = math.hypot(p.walk_wobble_m, p.walk_wobble_frac * step_prior)
            self._phase_factor(unwrapped, seg, prev, radius_key, wobble, pose, self.hypotheses[0])
        self._last_end_ns = int(move.t_end_ns)

    def _step_search(self, h: _Hypothesis, prev: _Pose, end: _Pose, radius_key: int, reads: ArcReads,
                     step_prior: float) -> float:
        """Initial step length for a hypothesis: the one that best explains the MOVE's
        unwrapped phase within each run (eq. 30, with every read of the step), on a grid."""
        pose_a = h.values.atPose2(prev.key)
        radius = float(h.values.atVector(radius_key)[0])
        target = self._target_of(h.values)
        steps = np.linspace(0.0, max(2.5 * step_prior, 1.5), 76)
        facing = np.array([math.cos(pose_a.theta()), math.sin(pose_a.theta())])
        heading = pose_a.theta() + reads.rot_rad
        device = (np.array([pose_a.x(), pose_a.y()]) + radius * np.stack([np.cos(heading), np.sin(heading)], axis=1))
        # (steps, reads, 2): the centre walks along the facing by step * fraction.
        assert reads.fraction is not None
        walked = device[None, :, :] + (steps[:, None, None] * reads.fraction[None, :, None]) * facing
        d = np.linalg.norm(target[:2] - walked, axis=2)
        r = reads.phase_rad[None, :] - reads.wavenumber[None, :] * d
        counts = np.bincount(reads.run).astype(float)
        onehot = np.zeros((reads.run.size, counts.size))
        onehot[np.arange(reads.run.size), reads.run] = 1.0
        centred = r - ((r @ onehot) / counts) @ onehot.T
        return float(steps[int(np.argmin(np.sum(centred**2, axis=1)))])

    # -- inference ------------------------------------------------------------------------------

    def _solve(self) -> None:
        """Brings every hypothesis up to date with the new factors, weighs the hypotheses by
        their evidence, drops the ruled-out and merges the coinciding.

        Each hypothesis is solved with Levenberg-Marquardt (``fg_rfid.dense_lm``), warm-started
        from its previous solution, on its active graph: every factor of the last ``window_scans`` iterations, and
        a linear prior (a marginal, ``LinearContainerFactor``) summarising the older ones once
        the bank has settled on one hypothesis. That keeps a SCAN's update at a few factors
        however long the walk; ``smooth()`` re-solves the whole graph at the end. (An iSAM2
        smoother was measured too: its one Gauss-Newton step per update, relinearising only
        what moved, did not converge on this problem's robust, wrapped phase factors.)
        """
        p = self.params
        keys = [T(0), self.scans[-1].pose.key]
        for h in self.hypotheses:
            try:
                h.covariance = self._update(h).covariance(keys)
                # Laplace evidence, exp(-error) sqrt(det Sigma), with the full covariance's
                # determinant approximated by the target's: the rest of the graph is alike in
                # every hypothesis.
                sign, logdet = np.linalg.slogdet(h.covariance[: self._target_dim, : self._target_dim])
                h.log_weight = -(h.error + h.summary_error) - h.prior_cost + 0.5 * logdet if sign > 0 else -math.inf
            except RuntimeError:
                # An indeterminate system or a failed solve rules the hypothesis out.
                h.log_weight = -math.inf
        alive = [h for h in self.hypotheses if math.isfinite(h.log_weight)]
        if not alive:
            raise EstimationError("the factor graph did not converge for any hypothesis")
        alive.sort(key=lambda h: -h.log_weight)
        best = alive[0].log_weight
        kept: list[_Hypothesis] = []
        for h in alive:
            if h.log_weight < best - p.prune_log_weight:
                continue
            t = self._target_of(h.values)[:2]
            if any(self._same_mode(t, h.covariance[:2, :2], self._target_of(k.values)[:2], k.covariance[:2, :2])
                   for k in kept):
                continue
            kept.append(h)
        self.hypotheses = kept[: p.max_hypotheses]
        total = np.logaddexp.reduce([h.log_weight for h in self.hypotheses])
        for h in self.hypotheses:
            h.weight = float(math.exp(h.log_weight - total))
        if p.window_scans is not None and len(self.scans) > p.window_scans:
            for h in self.hypotheses:
                # Summarise old factors only once the target is known well enough for their
                # linearisation to hold (a tenth of its distance).
                spread = math.sqrt(max(np.linalg.eigvalsh(h.covariance[:2, :2])[-1], 0.0))
                if spread < p.linear_fraction * max(float(np.linalg.norm(self._target_of(h.values)[:2])), 0.5):
                    self._marginalize(h, self.scans[-p.window_scans].first_factor)

    def _same_mode(self, a: NDArray[np.float64], cov_a: NDArray[np.float64], b: NDArray[np.float64],
                   cov_b: NDArray[np.float64]) -> bool:
        """Two hypotheses found the same solution: each target lies within the other's sigma."""
        limit = self.params.merge_mahalanobis**2
        return _mahalanobis2(a - b, cov_a) < limit and _mahalanobis2(a - b, cov_b) < limit

    def _lm_params(self) -> gtsam.LevenbergMarquardtParams:
        lm = gtsam.LevenbergMarquardtParams()
        lm.setMaxIterations(self.params.max_iterations)
        lm.setRelativeErrorTol(self.params.relative_tolerance)
        return lm

    def _active_values(self, h: _Hypothesis) -> gtsam.Values:
        """The hypothesis's values of the variables its active graph holds."""
        out = gtsam.Values()
        for key in _graph_keys(h.graph):
            _copy_value(h.values, out, key)
        return out

    def _update(self, h: _Hypothesis) -> dense_lm.DenseSolution:
        """Adds the new factors to the hypothesis's active graph and solves it, warm-started
        (:func:`fg_rfid.dense_lm.solve`: the window is a few dozen variables, where dense
        algebra beats GTSAM's sparse elimination and gives the covariance for free); keeps the
        solution and its error."""
        for i in range(h.n_factors, self.graph.size()):
            h.graph.add(self.graph.at(i))
            h.natives.append(self.natives[i])
        h.n_factors = self.graph.size()
        solution = dense_lm.solve(h.graph, self._active_values(h), self.params.max_iterations,
                                  self.params.relative_tolerance, natives=h.natives)
        h.error = solution.error
        h.values.update(solution.values)
        return solution

    def _marginalize(self, h: _Hypothesis, boundary: int) -> None:
        """Replaces the hypothesis's factors older than ``boundary`` (an index into the shared
        graph) by their marginal on the variables the newer factors share with them."""
        if boundary <= h.window_start:
            return
        old = gtsam.NonlinearFactorGraph()
        for factor in h.summary:
            old.add(factor)
        for i in range(h.window_start, boundary):
            old.add(self.graph.at(i))
        recent = gtsam.NonlinearFactorGraph()
        recent.add(dense_lm.custom_factor(h.anchor))
        for i in range(boundary, self.graph.size()):
            recent.add(self.graph.at(i))
        recent_keys = set(_graph_keys(recent))
        old_keys = _graph_keys(old)
        keep = [key for key in old_keys if key in recent_keys]
        linearization = gtsam.Values()
        for key in old_keys:
            _copy_value(h.values, linearization, key)
        at_keep = gtsam.Values()
        for key in keep:
            _copy_value(h.values, at_keep, key)
        marginal = old.linearize(linearization).marginal(keep)
        summary = [gtsam.LinearContainerFactor(marginal.at(i), at_keep) for i in range(marginal.size())]
        # The summary keeps the old factors' shape, not their level: carry the level so that
        # hypotheses stay comparable.
        h.summary_error += float(old.error(linearization)) - sum(float(f.error(at_keep)) for f in summary)
        h.summary = summary
        h.window_start = boundary
        h.graph = gtsam.NonlinearFactorGraph(recent)
        for factor in h.summary:
            h.graph.add(factor)
        h.natives = [h.anchor] + self.natives[boundary:] + [None] * len(h.summary)

    def smooth(self) -> None:
        """Re-solves every hypothesis on the whole graph (every read of the session), from its
        current estimate: the smoothed solution that ``target()`` reports."""
        if self._smoothed_at == self.graph.size():
            return
        for h in self.hypotheses:
            full = gtsam.NonlinearFactorGraph(self.graph)
            full.add(dense_lm.custom_factor(h.anchor))
            h.values = gtsam.LevenbergMarquardtOptimizer(full, h.values, self._lm_params()).optimize()
            h.graph, h.summary, h.window_start, h.n_factors = full, [], 0, self.graph.size()
            h.natives = self.natives + [h.anchor]
            h.summary_error = 0.0
        self._smoothed_at = self.graph.size()

    def _hypothesis_estimate(self, h: _Hypothesis, record: _ScanRecord) -> tuple[float, float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(distance, bearing, cov (distance, bearing), target in the user frame, its cov)``
        of one hypothesis relative to the user at ``record``'s SCAN."""
        pose = h.values.atPose2(record.pose.key)
        target = self._target_of(h.values)
        dist, bearing, jac = distance_bearing_jacobian(target, pose)
        p_user, jac_user = user_frame_jacobian(target, pose)
        cov = h.covariance if self._target_dim == 2 else np.delete(np.delete(h.covariance, 2, 0), 2, 1)
        facing_var = record.pose.yaw_sigma_rad**2
        cov_db = jac @ cov @ jac.T + np.diag([0.0, facing_var])
        tangential = np.array([-p_user[1], p_user[0]])
        cov_user = jac_user @ cov @ jac_user.T + facing_var * np.outer(tangential, tangential)
        return dist, bearing, cov_db, p_user, cov_user

    def estimate(self) -> ScanEstimate:
        """The current estimate relative to the user at the latest SCAN, with its sigmas.

        The hypotheses form a Gaussian mixture; the estimate is the mixture's mean and its
        sigmas the mixture's spread (each hypothesis's marginal plus the spread between them).
        ``sigma_bearing_deg`` includes the uncertainty of the facing itself (the IMU yaw the
        SCAN started with), which the phase data cannot see.
        """
        if not self.scans or not self.hypotheses:
            raise EstimationError("no SCAN yet: the factor graph has no estimate")
        record = self.scans[-1]
        parts = [self._hypothesis_estimate(h, record) for h in self.hypotheses]
        w = np.array([h.weight for h in self.hypotheses])
        ref_bearing = parts[0][1]
        db = np.array([[d, ref_bearing + float(wrap_to_pi(b - ref_bearing))] for d, b, *_ in parts])
        mean_db = w @ db
        cov_db = sum(wi * (c + np.outer(x - mean_db, x - mean_db)) for wi, x, (_, _, c, _, _) in zip(w, db, parts))
        users = np.array([pu for *_, pu, _ in parts])
        mean_user = w @ users
        cov_user = sum(wi * (c + np.outer(x - mean_user, x - mean_user)) for wi, x, (*_, c) in zip(w, users, parts))
        if self.params.report == "mode":
            mean_db = db[0]
        return ScanEstimate(
            scan=record.index, t_ns=record.t_end_ns, distance_m=float(mean_db[0]),
            bearing_deg=float(wrap_deg(math.degrees(mean_db[1]))),
            sigma_distance_m=math.sqrt(max(cov_db[0, 0], 0.0)),
            sigma_bearing_deg=math.degrees(math.sqrt(max(cov_db[1, 1], 0.0))), covariance=cov_user,
        )

    def target(self) -> TargetEstimate:
        """The smoothed target in the frame of the user at the first SCAN (the mixture's mean
        and covariance; the first facing's own uncertainty included)."""
        if not self.hypotheses:
            raise EstimationError("no SCAN yet: the factor graph has no estimate")
        self.smooth()
        w = np.array([h.weight for h in self.hypotheses])
        targets = np.array([self._target_of(h.values) for h in self.hypotheses])
        mean = w @ targets
        covs = [gtsam.Marginals(h.graph, h.values).marginalCovariance(T(0)) for h in self.hypotheses]
        cov = sum(wi * (c + np.outer(x - mean, x - mean)) for wi, x, c in zip(w, targets, covs))
        tangential = np.array([-mean[1], mean[0]])
        cov[:2, :2] += self._poses[0].yaw_sigma_rad**2 * np.outer(tangential, tangential)
        return TargetEstimate(
            x=float(mean[0]), y=float(mean[1]), z=float(mean[2]) if mean.size == 3 else None,
            sigma_x=math.sqrt(cov[0, 0]), sigma_y=math.sqrt(cov[1, 1]), frame="first_scan", covariance=cov[:2, :2],
        )


def _graph_keys(graph: gtsam.NonlinearFactorGraph) -> list[int]:
    """The graph's keys as a list. (Iterating the temporary KeySet that ``keys()`` returns
    crashes the interpreter: the set dies while it is being iterated.)"""
    keys = graph.keys()
    return list(keys)


def _copy_value(src: gtsam.Values, dst: gtsam.Values, key: int) -> None:
    """Copies one variable; its type follows from the key's symbol (see the module docstring)."""
    kind = chr(gtsam.Symbol(key).chr())
    if kind == "x":
        dst.insert(key, src.atPose2(key))
    elif kind == "t":
        dst.insert(key, src.atPoint2(key) if src.atVector(key).size == 2 else src.atPoint3(key))
    else:
        dst.insert(key, src.atVector(key))


def _circular_mean(angles: NDArray[np.float64], period: float) -> float:
    """Mean of values known modulo ``period``, near the plain mean (so unwrapped offsets stay)."""
    z = np.exp(2j * np.pi * angles / period)
    circ = float(np.angle(z.mean())) * period / (2 * np.pi)
    mean = float(np.mean(angles))
    return circ + period * round((mean - circ) / period)


def _mahalanobis2(delta: NDArray[np.float64], cov: NDArray[np.float64]) -> float:
    try:
        return float(delta @ np.linalg.solve(cov, delta))
    except np.linalg.LinAlgError:
        return math.inf


def run_session(session: Session, params: HandheldGraphOptions | None = None) -> HandheldGraph:
    """Runs the factor graph over a whole session; returns the graph with its estimates."""
    if not session.iterations:
        raise SessionError("the session has no SCAN: a handheld session starts with a SCAN")
    graph = HandheldGraph(params, session.phase_wrap_rad)
    for it in session.iterations:
        graph.add_scan(it.scan, session.yaw)
        if it.turn is not None:
            graph.add_turn(it.turn, session.yaw)
        if it.move is not None:
            graph.add_move(it.move, session.yaw)
    return graph


def locate_factor_graph(recording: Any, epc: str | None = None, **options: Any) -> LocateResult:
    """Method ``fg`` of ``fg-rfid locate`` on a handheld recording.

    Args:
        recording: a :class:`Session`, an open ``Recording`` or a path to one.
        epc: the target (default: the setup's ``target_epc`` or the only EPC read).
        **options: :class:`HandheldGraphOptions` fields, or ``params=HandheldGraphOptions(...)``.

    Returns:
        ``LocateResult`` (method ``fg``, mode ``handheld``): one estimate per SCAN, each the
        estimate available once that SCAN ended, and the smoothed target in the
        ``first_scan`` frame; ``runtime_s`` is the estimator's own time.

    Raises:
        RecordingError, SessionError: the recording cannot be split into segments.
        EstimationError: a SCAN without usable reads, or the solver fails.
    """
    params = HandheldGraphOptions.from_options(dict(options))
    if isinstance(recording, Session):
        session = recording
    else:
        if isinstance(recording, (str, os.PathLike)):
            from fg_rfid.recording import open_recording

            recording = open_recording(recording)
        session = session_from_recording(recording, epc)
    start = time.perf_counter()
    graph = run_session(session, params)
    target = graph.target()
    runtime = time.perf_counter() - start
    return LocateResult(method="fg", mode="handheld", epc=session.epc, runtime_s=runtime,
                        estimates=list(graph.estimates), target=target)
