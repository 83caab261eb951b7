"""The published fixed-antenna tracker: hyperbola network + candidate rejection + Kalman filter.

Megalou et al., "Passive UHF-RFID Hyperbolic Positioning of Moving Tags by Exploiting Neural
Networks", sections II-A, III-B, IV-A and IV-B, implemented as published (a baseline):

1. align the antennas' phases on a common time base, difference them per pair, correct the
   2 pi jumps, form the candidate sequences (``fg_rfid.fixed.pairs``);
2. filter the phase differences (II-A4, IV-A): a second-order Savitzky-Golay filter when
   the only deterioration is Gaussian noise (the paper's simulations), the average of the
   phase differences in consecutive 5 s windows against multipath (the paper's experiments);
3. pass every combination of candidate sequences (four for two narrow pairs) through the
   trained network, eq. (11): ``F_NN(dphi_12, dphi_34) = A_tag``;
4. reject the trajectories that leave the area, take steps no person could take (II-A3,
   Fig. 3 and 13e) or hold "non-logical" positions (II-C), keeping one;
5. refine it with a constant-velocity Kalman filter (IV-B), optionally followed by a
   Rauch-Tung-Striebel smoother (not in the paper; off by default).

Choices where the paper is silent (each documented where it is made):

- ``smoothing=None`` takes the paper's choice for the data: ``savgol`` for a simulated
  recording (its setup names a ``simulator``), ``average`` for real data.
- The Savitzky-Golay window is 1.5 s (the paper gives none). Chosen on simulator seeds
  100-102 of the four paths in a twin-free geometry, which the comparison does not report:
  windows of 0.5, 1, 1.5 and 2 s gave mean errors of 9.9, 7.8, 7.0 and 6.9 cm; longer
  windows start to cut corners. The averaging window is 5 s (paper IV-A), block averages
  over windows aligned at the first read.
- A person is taken to move at most ``max_speed_m_s = 2 m/s`` (a brisk walk is 1.5 m/s);
  a step is impossible when it is longer than ``max_speed_m_s * dt + step_tolerance_m``.
  The tolerance (0.15 m) absorbs the network's position noise between estimates 50 ms
  apart, which alone would make the true trajectory "impossible" now and then.
- "Rejected" means at least one point outside the area (grown by ``area_margin_m`` for
  estimation noise at the walls), one impossible step, or one "non-logical" position. The
  paper counts on the overfitted network to send wrong inputs to non-logical positions
  (II-C: the network "is used as an outliers' finder") and on the area test to catch them;
  that holds for a network that fits its area closely (the twin-free arrangement D of
  ``nn_init.geometry``, 1.4 cm: there the area and step tests alone always keep
  the true trajectory, and the test below changes nothing). A network that cannot fit its
  area, as where the geometry has twin points (``nn_init.ambiguity``; the ``D-inward``
  layout of ``comparisons/fixed_nn_kf.py``, 15 cm), sends wrong inputs to a small blob inside the
  area instead: on the simulator's four paths the two combinations with the first pair's
  other reading then always survived, standing almost still, while the true one had a few
  fast steps where the network's output is steep, and was rejected. We read "non-logical"
  literally: a position is non-logical when it does not produce the distance differences
  it came from, ``max_k |dd_k(position) - dd_k| > consistency_tolerance_m`` (5 mm; the true
  trajectories measure 0.1-2 mm on average, the wrong ones 5-240 mm). When more than one
  candidate survives, or none does, the one with the fewest violations is kept, ties going
  to the smallest mean mismatch. Each trust interval (segment) chooses on its own.
- The Kalman filter's noises are not given in the paper; the defaults below are stated
  with their reasons. Positions are reported at every filtered estimate and, where those
  are sparser (5 s averages, gaps), at extra prediction times so that every second in which
  the tag was read holds at least one position (CONTRACT.md, ``track``). Times before the
  first estimate get the filter's initial state.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import TrackPoint, TrackResult
from fg_rfid.fixed import pairs as pairs_mod
from fg_rfid.fixed.inputs import FixedRecording, HyperbolaMap
from fg_rfid.options import with_overrides
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import TWO_PI
from nn_init.geometry import Area, Geometry

Smoothing = Literal["savgol", "average"]
SMOOTHING_METHODS = ("savgol", "average")
METHOD = "nn-kf"
_NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class NnKfOptions:
    """Every knob of the pipeline; the defaults are the paper's where it gives one.

    Attributes:
        smoothing: ``savgol`` (paper III-B, simulations) or ``average`` (paper IV-A, real
            data); ``None`` chooses by the recording (simulated -> ``savgol``).
        savgol_window_s: Savitzky-Golay window (the paper's filter is second order).
        average_window_s: averaging window for real data (5 s, paper IV-A).
        max_speed_m_s: fastest a tagged person moves; longer steps reject a trajectory.
        step_tolerance_m: allowance for position noise on top of ``max_speed_m_s * dt``.
        consistency_tolerance_m: a network position whose distance differences miss the
            input by more than this is non-logical.
        area_margin_m: tolerance on the area's walls for the rejection.
        kf_position_sigma_m: standard deviation of one network position (measurement noise).
        kf_accel_sigma_m_s2: white-noise acceleration of the constant-velocity model.
        kf_initial_speed_sigma_m_s: prior on the speed when the filter starts.
        rts: follow the filter with a Rauch-Tung-Striebel smoother (not in the paper).
        dt_s, window_s, min_reads_per_window, max_gap_s, segment_gap_s, phase_interpolation,
            burst_gap_s, jump_reference_samples, bound_margin_m: alignment, jump-correction and
            candidate settings, see ``fg_rfid.fixed.pairs``.
    """

    smoothing: Smoothing | None = None
    savgol_window_s: float = 1.5
    average_window_s: float = 5.0
    max_speed_m_s: float = 2.0
    step_tolerance_m: float = 0.15
    consistency_tolerance_m: float = 0.005
    area_margin_m: float = 0.1
    # a network position is good to a few cm near the antennas and a few dm at the far
    # wall (paper Fig. 10); 0.15 m is a middle value
    kf_position_sigma_m: float = 0.15
    # a walking person starts, stops and turns with accelerations of about 1 m/s^2
    kf_accel_sigma_m_s2: float = 1.0
    kf_initial_speed_sigma_m_s: float = 1.0
    rts: bool = False
    dt_s: float = pairs_mod.DEFAULT_DT_S
    window_s: float = pairs_mod.DEFAULT_WINDOW_S
    min_reads_per_window: int = pairs_mod.DEFAULT_MIN_READS_PER_WINDOW
    max_gap_s: float = pairs_mod.DEFAULT_MAX_GAP_S
    segment_gap_s: float = pairs_mod.DEFAULT_SEGMENT_GAP_S
    phase_interpolation: str = "rate"
    burst_gap_s: float = pairs_mod.DEFAULT_BURST_GAP_S
    jump_reference_samples: int = pairs_mod.DEFAULT_JUMP_REFERENCE_SAMPLES
    bound_margin_m: float = pairs_mod.DEFAULT_BOUND_MARGIN_M

    def __post_init__(self) -> None:
        if self.smoothing is not None and self.smoothing not in SMOOTHING_METHODS:
            raise EstimationError(f"smoothing {self.smoothing!r} is not one of {', '.join(SMOOTHING_METHODS)}")
        if self.phase_interpolation not in pairs_mod.PHASE_INTERPOLATIONS:
            raise EstimationError(
                f"phase_interpolation {self.phase_interpolation!r} is not one of "
                f"{', '.join(pairs_mod.PHASE_INTERPOLATIONS)}"
            )
        for f in fields(self):
            value = getattr(self, f.name)
            may_be_zero = f.name in ("area_margin_m", "bound_margin_m", "step_tolerance_m")
            if isinstance(value, float) and not value > 0 and not may_be_zero:
                raise EstimationError(f"option {f.name} must be positive, not {value!r}")


# -- step 2: filtering of the phase differences ----------------------------------------


def savgol_smooth(values: NDArray[np.float64], window: int) -> NDArray[np.float64]:
    """Second-order Savitzky-Golay filter along axis 0 (paper II-A4, Fig. 4).

    The window is shortened (kept odd) for sequences shorter than it; sequences of fewer than
    three samples are returned as they are.
    """
    n = values.shape[0]
    w = min(int(window) | 1, n if n % 2 else n - 1)
    if w < 3:
        return values.copy()
    return savgol_filter(values, window_length=w, polyorder=2, axis=0)


def block_average(
    t_ns: NDArray[np.int64], values: NDArray[np.float64], window_s: float, origin_ns: int
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Averages of consecutive values in windows of ``window_s`` (paper IV-A, Fig. 13d).

    Windows start at ``origin_ns + k * window_s``; each non-empty window gives one value at
    the mean time of its samples.
    """
    block = (t_ns - origin_ns) // int(round(window_s * 1e9))
    _, first, inverse = np.unique(block, return_index=True, return_inverse=True)
    counts = np.bincount(inverse)
    t_out = (np.bincount(inverse, weights=(t_ns - t_ns[0]).astype(float)) / counts).round().astype(np.int64) + t_ns[0]
    v_out = np.stack([np.bincount(inverse, weights=values[:, k]) / counts for k in range(values.shape[1])], axis=1)
    return t_out, v_out


# -- step 4: rejection of candidate trajectories ------------------------------------------


@dataclass
class CandidateTrajectory:
    """One combination of candidate sequences passed through the network.

    Attributes:
        shifts: the whole-step shift of every pair's sequence (``pairs.PairDifference``).
        xy: the network's positions, shape (n, 2).
        outside: points outside the area (grown by the margin).
        impossible_steps: steps faster than the maximum speed.
        non_logical: positions that do not produce their distance differences.
        path_length_m: total length of the steps.
        mismatch_m: mean over the points of the largest ``|dd_k(position) - dd_k|``: how
            badly the positions reproduce the distance differences they came from.
    """

    shifts: tuple[int, ...]
    xy: NDArray[np.float64]
    outside: int
    impossible_steps: int
    path_length_m: float
    non_logical: int = 0
    mismatch_m: float = 0.0

    @property
    def violations(self) -> int:
        return self.outside + self.impossible_steps + self.non_logical

    @property
    def rejected(self) -> bool:
        """Section II-A3 (and II-C): points outside the area, abnormal steps or non-logical
        positions reject a trajectory."""
        return self.violations > 0


def score_trajectory(
    t_ns: NDArray[np.int64],
    xy: NDArray[np.float64],
    area: Area,
    max_speed_m_s: float,
    area_margin_m: float,
    shifts: tuple[int, ...] = (),
    step_tolerance_m: float = 0.0,
    mismatch_m: NDArray[np.float64] | None = None,
    consistency_tolerance_m: float = np.inf,
) -> CandidateTrajectory:
    """Counts a trajectory's points outside the area, impossible steps and non-logical points.

    Args:
        t_ns, xy: the trajectory's times (n,) and positions (n, 2).
        area: where the tag can be.
        max_speed_m_s, step_tolerance_m: a step longer than ``max_speed * dt + tolerance``
            is impossible.
        area_margin_m: tolerance on the area's walls.
        shifts: the candidate's whole-step shifts, kept for reference.
        mismatch_m: per point, ``max_k |dd_k(xy) - dd_k|`` (:func:`hyperbola_mismatch`).
        consistency_tolerance_m: a larger mismatch makes a point non-logical.
    """
    finite = np.all(np.isfinite(xy), axis=1)
    inside = finite & area.contains(xy[:, 0], xy[:, 1], margin_m=area_margin_m)
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    dt = np.diff(t_ns).astype(float) * 1e-9
    impossible = ~(step <= max_speed_m_s * dt + step_tolerance_m)
    mismatch = np.zeros(xy.shape[0]) if mismatch_m is None else np.asarray(mismatch_m, dtype=float)
    return CandidateTrajectory(
        shifts=tuple(shifts),
        xy=xy,
        outside=int(np.sum(~inside)),
        impossible_steps=int(np.sum(impossible)),
        path_length_m=float(np.sum(np.where(np.isfinite(step), step, 0.0))),
        non_logical=int(np.sum(~(mismatch <= consistency_tolerance_m))),
        mismatch_m=float(np.mean(mismatch)) if mismatch.size else 0.0,
    )


def hyperbola_mismatch(geometry: Geometry, xy: NDArray[np.float64], dd: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per point, ``max_k |dd_k(xy) - dd_k|``: eqs. (9)-(10) evaluated at the network's output
    (infinite for non-finite positions)."""
    finite = np.all(np.isfinite(xy), axis=1)
    out = np.full(xy.shape[0], np.inf)
    if np.any(finite):
        back = geometry.distance_differences(xy[finite, 0], xy[finite, 1])
        out[finite] = np.max(np.abs(back - dd[finite]), axis=1)
    return out


def select_trajectory(candidates: Sequence[CandidateTrajectory]) -> int:
    """Index of the trajectory kept: fewest violations, then smallest mismatch (see above)."""
    if not candidates:
        raise EstimationError("no candidate trajectory to choose from")
    return min(range(len(candidates)), key=lambda i: (candidates[i].violations, candidates[i].mismatch_m))


# -- step 5: constant-velocity Kalman filter and RTS smoother -----------------------------


class ConstantVelocityKalman:
    """A 2-D constant-velocity Kalman filter, state ``x = [x, y, vx, vy]``.

    The process is white-noise acceleration with spectral density ``q = accel_sigma^2``
    (Bar-Shalom, "Estimation with Applications to Tracking and Navigation", 6.2.2); the
    measurement is the position, ``z = H x + v``, ``v ~ N(0, R)``.
    """

    H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])

    def __init__(self, position_sigma_m: float, accel_sigma_m_s2: float, initial_speed_sigma_m_s: float):
        self.R = np.eye(2) * position_sigma_m**2
        self.q = accel_sigma_m_s2**2
        self.initial_speed_sigma = initial_speed_sigma_m_s
        self.x = np.zeros(4)
        self.P = np.eye(4)

    def initialize(self, z: NDArray[np.float64]) -> None:
        """Starts at the first measured position, at rest, with a speed prior."""
        self.x = np.array([z[0], z[1], 0.0, 0.0])
        self.P = np.diag([self.R[0, 0], self.R[1, 1], self.initial_speed_sigma**2, self.initial_speed_sigma**2])

    @staticmethod
    def transition(dt: float) -> NDArray[np.float64]:
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        return F

    def process_noise(self, dt: float) -> NDArray[np.float64]:
        block = self.q * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        Q = np.zeros((4, 4))
        Q[np.ix_([0, 2], [0, 2])] = block
        Q[np.ix_([1, 3], [1, 3])] = block
        return Q

    def predict(self, dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Propagates by ``dt`` seconds; returns the ``(F, Q)`` used."""
        F, Q = self.transition(dt), self.process_noise(dt)
        self.x = F @ self.x  # x = F x
        self.P = F @ self.P @ F.T + Q  # P = F P F' + Q
        return F, Q

    def update(self, z: NDArray[np.float64]) -> None:
        H, R = self.H, self.R
        y = z - H @ self.x  # y = z - H x
        S = H @ self.P @ H.T + R  # S = H P H' + R
        K = self.P @ H.T @ np.linalg.inv(S)  # K = P H' S^-1
        self.x = self.x + K @ y  # x = x + K y
        I_KH = np.eye(4) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T  # P = (I-KH) P (I-KH)' + K R K' (Joseph form)


def rts_smooth(
    xs: NDArray[np.float64], Ps: NDArray[np.float64], Fs: NDArray[np.float64], Qs: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rauch-Tung-Striebel smoother over filtered states.

    Args:
        xs, Ps: filtered states (n, 4) and covariances (n, 4, 4).
        Fs, Qs: ``Fs[k], Qs[k]`` took state ``k - 1`` to ``k`` (``Fs[0]`` is unused).

    Returns:
        Smoothed states and covariances.
    """
    xs_s, Ps_s = xs.copy(), Ps.copy()
    for k in range(xs.shape[0] - 2, -1, -1):
        F, Q = Fs[k + 1], Qs[k + 1]
        x_pred = F @ xs[k]  # x- = F x
        P_pred = F @ Ps[k] @ F.T + Q  # P- = F P F' + Q
        C = Ps[k] @ F.T @ np.linalg.inv(P_pred)  # C = P F' (P-)^-1
        xs_s[k] = xs[k] + C @ (xs_s[k + 1] - x_pred)  # xs = x + C (xs+ - x-)
        Ps_s[k] = Ps[k] + C @ (Ps_s[k + 1] - P_pred) @ C.T  # Ps = P + C (Ps+ - P-) C'
    return xs_s, Ps_s


def kalman_track(
    t_ns: NDArray[np.int64],
    xy: NDArray[np.float64],
    output_t_ns: NDArray[np.int64] | None = None,
    *,
    position_sigma_m: float = 0.15,
    accel_sigma_m_s2: float = 1.0,
    initial_speed_sigma_m_s: float = 1.0,
    rts: bool = False,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Filters positions with the constant-velocity model, reporting at measurement and extra times.

    Args:
        t_ns: measurement times (increasing), shape (n,).
        xy: measured positions, shape (n, 2).
        output_t_ns: extra times to report (predictions between measurements).
        position_sigma_m, accel_sigma_m_s2, initial_speed_sigma_m_s: see
            :class:`ConstantVelocityKalman`.
        rts: smooth the filtered states backwards.

    Returns:
        ``(t_ns, xy, cov)``: report times (sorted union), positions (k, 2), position
        covariances (k, 2, 2). Times before the first measurement get the initial state.
    """
    extra = np.asarray(output_t_ns if output_t_ns is not None else [], dtype=np.int64)
    times = np.union1d(np.asarray(t_ns, dtype=np.int64), extra)
    measured = {int(t): z for t, z in zip(np.asarray(t_ns, dtype=np.int64), np.asarray(xy, dtype=float))}
    kf = ConstantVelocityKalman(position_sigma_m, accel_sigma_m_s2, initial_speed_sigma_m_s)
    first = int(np.searchsorted(times, int(np.min(t_ns))))
    n = times.size
    xs, Ps = np.zeros((n, 4)), np.zeros((n, 4, 4))
    Fs, Qs = np.tile(np.eye(4), (n, 1, 1)), np.zeros((n, 4, 4))
    kf.initialize(measured[int(times[first])])
    xs[first], Ps[first] = kf.x, kf.P
    for k in range(first + 1, n):
        Fs[k], Qs[k] = kf.predict((times[k] - times[k - 1]) * 1e-9)
        z = measured.get(int(times[k]))
        if z is not None:
            kf.update(z)
        xs[k], Ps[k] = kf.x, kf.P
    if rts:
        xs[first:], Ps[first:] = rts_smooth(xs[first:], Ps[first:], Fs[first:], Qs[first:])
    xs[:first], Ps[:first] = xs[first], Ps[first]
    return times, xs[:, :2], Ps[:, :2, :2]


# -- the pipeline ---------------------------------------------------------------------------


@dataclass
class SegmentEstimate:
    """One trust interval: its estimation times, the candidates and the one kept."""

    t_ns: NDArray[np.int64]
    candidates: list[CandidateTrajectory]
    chosen: int

    @property
    def xy(self) -> NDArray[np.float64]:
        return self.candidates[self.chosen].xy


@dataclass
class NnKfTrack:
    """Everything the pipeline computed, for plots and comparisons.

    Attributes:
        smoothing: the filter used on the phase differences.
        segments: per trust interval, the candidate trajectories and the kept one.
        t_ns, xy: the kept network positions of all segments in time order ("initial
            estimations", paper Table III).
        kf_t_ns, kf_xy, kf_cov: the Kalman (or RTS) output: times, positions, covariances.
    """

    smoothing: str
    segments: list[SegmentEstimate] = field(default_factory=list)
    t_ns: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    xy: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    kf_t_ns: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    kf_xy: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    kf_cov: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2, 2)))


def seconds_to_cover(read_t_ns: NDArray[np.int64], report_t_ns: NDArray[np.int64]) -> NDArray[np.int64]:
    """Extra report times so that every second holding a read also holds a report.

    Seconds are counted both from the first read and on the absolute clock; a second that
    holds a read but no report gets one at its first read.
    """
    reads = np.sort(np.asarray(read_t_ns, dtype=np.int64))
    extra = np.zeros(0, dtype=np.int64)
    if reads.size == 0:
        return extra
    reports = np.asarray(report_t_ns, dtype=np.int64)
    for origin in (int(reads[0]), 0):
        covered = np.unique((np.concatenate([reports, extra]) - origin) // _NS_PER_S)
        bins, first = np.unique((reads - origin) // _NS_PER_S, return_index=True)
        extra = np.concatenate([extra, reads[first[~np.isin(bins, covered)]]])
    return np.unique(extra)


def estimate_segments(
    t_ns: NDArray[np.int64],
    segment: NDArray[np.int64],
    differences: Sequence[pairs_mod.PairDifference],
    geometry: Geometry,
    model: HyperbolaMap,
    config: NnKfOptions,
    smoothing: str,
    origin_ns: int,
) -> list[SegmentEstimate]:
    """Steps 2-4 for every trust interval: filter, candidates, network, rejection."""
    out = []
    for s in np.unique(segment):
        idx = np.flatnonzero(segment == s)
        # the filters are linear, so filtering dd and its step gives every candidate filtered
        columns = np.stack([c for d in differences for c in (d.dd_m[idx], d.step_m[idx])], axis=1)
        t_seg = t_ns[idx]
        if smoothing == "savgol":
            window = int(round(config.savgol_window_s / config.dt_s)) + 1
            filtered = savgol_smooth(columns, window)
        else:
            t_seg, filtered = block_average(t_seg, columns, config.average_window_s, origin_ns)
        base, step = filtered[:, 0::2], filtered[:, 1::2]
        shift_lists = [
            pairs_mod.candidate_shifts(base[:, k], step[:, k], d.bound_m, config.bound_margin_m)
            for k, d in enumerate(differences)
        ]
        candidates = []
        for shifts in itertools.product(*shift_lists):
            dd = base + np.asarray(shifts)[None, :] * step
            # eq. (11), fed distance differences (eq. 8) so any carrier frequency fits
            xy = np.asarray(model.predict_distance_differences(dd), dtype=float)
            candidates.append(
                score_trajectory(
                    t_seg,
                    xy,
                    geometry.area,
                    config.max_speed_m_s,
                    config.area_margin_m,
                    shifts,
                    config.step_tolerance_m,
                    hyperbola_mismatch(geometry, xy, dd),
                    config.consistency_tolerance_m,
                )
            )
        out.append(SegmentEstimate(t_ns=t_seg, candidates=candidates, chosen=select_trajectory(candidates)))
    return out


def run_nn_kf(
    reads: TagReads,
    geometry: Geometry,
    model: HyperbolaMap,
    config: NnKfOptions | None = None,
    *,
    smoothing: str = "savgol",
    wrap_rad: float = TWO_PI,
    offsets_rad: Mapping[tuple[int, float], float] | None = None,
) -> NnKfTrack:
    """The whole pipeline on one tag's reads.

    Args:
        reads: the tag's reads.
        geometry: antennas, pairs and area of the installation.
        model: the trained hyperbola network (``nn_init.model.HyperbolaModel``, or any map
            with ``predict_distance_differences``).
        config: the pipeline's settings; ``config.smoothing`` overrides ``smoothing``.
        smoothing: the filter when ``config.smoothing`` is ``None``.
        wrap_rad: the reader's phase wrap.
        offsets_rad: per (port, frequency) phase offsets to remove (``pairs.reference_offsets``).

    Returns:
        The pipeline's intermediate and final results.

    Raises:
        EstimationError: too few reads on some antenna to align the pairs.
    """
    config = config or NnKfOptions()
    smoothing = config.smoothing or smoothing
    if smoothing not in SMOOTHING_METHODS:
        raise EstimationError(f"smoothing {smoothing!r} is not one of {', '.join(SMOOTHING_METHODS)}")
    ports = sorted({p for pair in geometry.pairs for p in pair})
    aligned = pairs_mod.align_reads(
        reads,
        geometry.pairs,
        wrap_rad=wrap_rad,
        dt_s=config.dt_s,
        window_s=config.window_s,
        min_reads_per_window=config.min_reads_per_window,
        max_gap_s=config.max_gap_s,
        segment_gap_s=config.segment_gap_s,
        phase_interpolation=config.phase_interpolation,
        burst_gap_s=config.burst_gap_s,
    )
    differences = pairs_mod.pair_differences(
        aligned, geometry.pairs, geometry.antennas, offsets_rad, config.jump_reference_samples
    )
    origin = int(np.min(reads.t_ns))
    segments = estimate_segments(
        aligned.t_ns, aligned.segment, differences, geometry, model, config, smoothing, origin
    )
    t = np.concatenate([s.t_ns for s in segments])
    xy = np.concatenate([s.xy for s in segments])
    usable = np.all(np.isfinite(xy), axis=1)
    if not np.any(usable):
        raise EstimationError("the network returned no finite position for any candidate")
    kept_reads = reads.t_ns[np.isin(reads.antenna, ports)]
    extra = seconds_to_cover(kept_reads, t[usable])
    kf_t, kf_xy, kf_cov = kalman_track(
        t[usable],
        xy[usable],
        extra,
        position_sigma_m=config.kf_position_sigma_m,
        accel_sigma_m_s2=config.kf_accel_sigma_m_s2,
        initial_speed_sigma_m_s=config.kf_initial_speed_sigma_m_s,
        rts=config.rts,
    )
    return NnKfTrack(smoothing=smoothing, segments=segments, t_ns=t, xy=xy, kf_t_ns=kf_t, kf_xy=kf_xy, kf_cov=kf_cov)


def default_smoothing(setup: Any) -> str:
    """The paper's filter for a recording: ``savgol`` when its setup names a ``simulator``
    (the paper's simulations, section III-B), ``average`` for real data (section IV-A).

    Only the setup is consulted, never the truth topics.
    """
    extra = getattr(setup, "extra", None) or {}
    return "savgol" if extra.get("simulator") else "average"


def run_recording(recording: FixedRecording, config: NnKfOptions | None = None) -> tuple[NnKfTrack, float]:
    """The pipeline on a fixed-mode recording, with everything it computed.

    The phases are calibrated from the setup's ``reference_tags`` when it lists any
    (``pairs.reference_offsets``), else taken as calibrated; the smoothing defaults to the
    paper's for the kind of recording (:func:`default_smoothing`).

    Args:
        recording: the recording, its tag, geometry and checked network
            (``fg_rfid.fixed.inputs.open_fixed``).
        config: the pipeline's settings.

    Returns:
        ``(track, runtime_s)``: the pipeline's results and its own time, without reading the file.

    Raises:
        EstimationError: too few reads to align the pairs.
    """
    config = config or NnKfOptions()
    rec, geometry = recording.recording, recording.geometry
    reads = rec.reads(recording.epc)
    setup = rec.setup
    reference_reads = rec.reads(None) if setup.reference_tags else None
    start = time.perf_counter()
    offsets = None
    if reference_reads is not None:
        offsets = pairs_mod.reference_offsets(
            reference_reads, setup.reference_tags, geometry.antennas, setup.phase_wrap_rad
        )
    result = run_nn_kf(
        reads,
        geometry,
        recording.model,
        config,
        smoothing=default_smoothing(setup),
        wrap_rad=setup.phase_wrap_rad,
        offsets_rad=offsets,
    )
    return result, time.perf_counter() - start


def track_nn_kf(recording: FixedRecording, **options: Any) -> TrackResult:
    """The published pipeline on a fixed-mode recording, as a :class:`TrackResult`.

    Args:
        recording: the recording, its tag, geometry and checked network
            (``fg_rfid.fixed.inputs.open_fixed``).
        **options: fields of :class:`NnKfOptions`.

    Returns:
        Positions in the antennas' frame, in time order, with one-sigma uncertainties from the
        Kalman filter; ``runtime_s`` excludes reading the file.

    Raises:
        EstimationError: an unknown or bad option, or too few reads to align the pairs.
    """
    config = with_overrides(NnKfOptions, None, options, "nn-kf", EstimationError)
    result, runtime = run_recording(recording, config)
    positions = [
        TrackPoint(
            t_ns=int(t),
            x=float(p[0]),
            y=float(p[1]),
            sigma_x=float(np.sqrt(c[0, 0])),
            sigma_y=float(np.sqrt(c[1, 1])),
            covariance=c,
        )
        for t, p, c in zip(result.kf_t_ns, result.kf_xy, result.kf_cov)
    ]
    return TrackResult(method=METHOD, epc=recording.epc, runtime_s=runtime, positions=positions)
