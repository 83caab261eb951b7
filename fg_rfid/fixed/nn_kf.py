"""The published fixed-antenna tracker: hyperbola network + candidate rejection + Kalman filter.

[P2] (``docs/references.md``), sections II-A, III-B, IV-A and IV-B, implemented as published (a
baseline); "the paper" below is [P2]:

1. align the antennas' phases on a common time base, difference them per pair, correct the
   2 pi jumps, form the candidate sequences (``fg_rfid.fixed.pairs``);
2. filter the phase differences (II-A4, IV-A): a second-order Savitzky-Golay filter when
   the only deterioration is Gaussian noise (the paper's simulations), the average of the
   phase differences in consecutive 5 s windows against multipath (the paper's experiments);
3. pass every combination of candidate sequences (four for two narrow pairs) through the
   trained network, eq. (11): ``F_NN(dphi_12, dphi_34) = A_tag``;
4. reject the trajectories that leave the area, take steps no person could take (II-A3,
   Fig. 3 and 13e) or hold "non-logical" positions (II-C), keeping one
   (``fg_rfid.fixed.rejection``);
5. refine it with a constant-velocity Kalman filter (IV-B), optionally followed by a
   Rauch-Tung-Striebel smoother (not in the paper; off by default) (``fg_rfid.fixed.kalman``).

Choices where the paper is silent (each documented where it is made):

- ``smoothing=None`` takes the paper's choice for the data: ``savgol`` for a simulated
  recording (its setup names a ``simulator``), ``average`` for real data.
- The Savitzky-Golay window is 1.5 s (the paper gives none). Chosen on simulator seeds
  100-102 of the four paths in a twin-free geometry, which the comparison does not report:
  windows of 0.5, 1, 1.5 and 2 s gave mean errors of 9.9, 7.8, 7.0 and 6.9 cm; longer
  windows start to cut corners. The averaging window is 5 s ([P2] IV-A), block averages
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
  ``fg_rfid.geometry``, 1.4 cm: there the area and step tests alone always keep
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
  to the smallest mean mismatch. Each trust interval chooses on its own.
- The Kalman filter's noises are not given in the paper; the defaults below are stated
  with their reasons. Positions are reported at every filtered estimate and, where those
  are sparser (5 s averages, gaps), at extra prediction times so that every second in which
  the tag was read holds at least one position (``docs/contract.md``, ``track --json``). Times before the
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
from fg_rfid.fixed.kalman import kalman_track
from fg_rfid.fixed.rejection import CandidateTrajectory, hyperbola_mismatch, score_trajectory, select_trajectory
from fg_rfid.options import with_overrides
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import TWO_PI
from fg_rfid.geometry import Geometry

Smoothing = Literal["savgol", "average"]
SMOOTHING_METHODS = ("savgol", "average")
METHOD = "nn-kf"
_NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class NnKfOptions:
    """Every knob of the pipeline; the defaults are the paper's where it gives one.

    Attributes:
        smoothing: ``savgol`` ([P2] III-B, simulations) or ``average`` ([P2] IV-A, real
            data); ``None`` chooses by the recording (simulated -> ``savgol``).
        savgol_window_s: Savitzky-Golay window (the paper's filter is second order).
        average_window_s: averaging window for real data (5 s, [P2] IV-A).
        max_speed_m_s: fastest a tagged person moves; longer steps reject a trajectory.
        step_tolerance_m: allowance for position noise on top of ``max_speed_m_s * dt``.
        consistency_tolerance_m: a network position whose distance differences miss the
            input by more than this is non-logical.
        area_margin_m: tolerance on the area's walls for the rejection.
        kf_position_sigma_m: standard deviation of one network position (measurement noise).
        kf_accel_sigma_m_s2: white-noise acceleration of the constant-velocity model.
        kf_initial_speed_sigma_m_s: prior on the speed when the filter starts.
        rts: follow the filter with a Rauch-Tung-Striebel smoother (not in the paper).
        dt_s, window_s, min_reads_per_window, max_gap_s, trust_gap_s, phase_interpolation,
            dwell_gap_s, jump_reference_samples, bound_margin_m: alignment, jump-correction and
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
    # wall ([P2] Fig. 10); 0.15 m is a middle value
    kf_position_sigma_m: float = 0.15
    # a walking person starts, stops and turns with accelerations of about 1 m/s^2
    kf_accel_sigma_m_s2: float = 1.0
    kf_initial_speed_sigma_m_s: float = 1.0
    rts: bool = False
    dt_s: float = pairs_mod.DEFAULT_DT_S
    window_s: float = pairs_mod.DEFAULT_WINDOW_S
    min_reads_per_window: int = pairs_mod.DEFAULT_MIN_READS_PER_WINDOW
    max_gap_s: float = pairs_mod.DEFAULT_MAX_GAP_S
    trust_gap_s: float = pairs_mod.DEFAULT_TRUST_GAP_S
    phase_interpolation: str = "rate"
    dwell_gap_s: float = pairs_mod.DEFAULT_DWELL_GAP_S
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
    """Second-order Savitzky-Golay filter along axis 0 ([P2] II-A4, Fig. 4).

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
    """Averages of consecutive values in windows of ``window_s`` ([P2] IV-A, Fig. 13d).

    Windows start at ``origin_ns + k * window_s``; each non-empty window gives one value at
    the mean time of its samples.
    """
    block = (t_ns - origin_ns) // int(round(window_s * 1e9))
    _, first, inverse = np.unique(block, return_index=True, return_inverse=True)
    counts = np.bincount(inverse)
    t_out = (np.bincount(inverse, weights=(t_ns - t_ns[0]).astype(float)) / counts).round().astype(np.int64) + t_ns[0]
    v_out = np.stack([np.bincount(inverse, weights=values[:, k]) / counts for k in range(values.shape[1])], axis=1)
    return t_out, v_out


# -- the pipeline ---------------------------------------------------------------------------


@dataclass
class TrustIntervalEstimate:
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
        trust_intervals: per trust interval, the candidate trajectories and the kept one.
        t_ns, xy: the kept network positions of all trust intervals in time order ("initial
            estimations", paper Table III).
        kf_t_ns, kf_xy, kf_cov: the Kalman (or RTS) output: times, positions, covariances.
    """

    smoothing: str
    trust_intervals: list[TrustIntervalEstimate] = field(default_factory=list)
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


def estimate_trust_intervals(
    t_ns: NDArray[np.int64],
    trust_interval: NDArray[np.int64],
    differences: Sequence[pairs_mod.PairDifference],
    geometry: Geometry,
    model: HyperbolaMap,
    config: NnKfOptions,
    smoothing: str,
    origin_ns: int,
) -> list[TrustIntervalEstimate]:
    """Steps 2-4 for every trust interval: filter, candidates, network, rejection."""
    out = []
    for s in np.unique(trust_interval):
        idx = np.flatnonzero(trust_interval == s)
        # the filters are linear, so filtering dd and its step gives every candidate filtered
        columns = np.stack([c for d in differences for c in (d.dd_m[idx], d.step_m[idx])], axis=1)
        t_interval = t_ns[idx]
        if smoothing == "savgol":
            window = int(round(config.savgol_window_s / config.dt_s)) + 1
            filtered = savgol_smooth(columns, window)
        else:
            t_interval, filtered = block_average(t_interval, columns, config.average_window_s, origin_ns)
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
                    t_interval,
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
        out.append(TrustIntervalEstimate(t_ns=t_interval, candidates=candidates, chosen=select_trajectory(candidates)))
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
        trust_gap_s=config.trust_gap_s,
        phase_interpolation=config.phase_interpolation,
        dwell_gap_s=config.dwell_gap_s,
    )
    differences = pairs_mod.pair_differences(
        aligned, geometry.pairs, geometry.antennas, offsets_rad, config.jump_reference_samples
    )
    origin = int(np.min(reads.t_ns))
    estimates = estimate_trust_intervals(
        aligned.t_ns, aligned.trust_interval, differences, geometry, model, config, smoothing, origin
    )
    t = np.concatenate([s.t_ns for s in estimates])
    xy = np.concatenate([s.xy for s in estimates])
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
    return NnKfTrack(smoothing=smoothing, trust_intervals=estimates, t_ns=t, xy=xy, kf_t_ns=kf_t, kf_xy=kf_xy,
                     kf_cov=kf_cov)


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
