"""Fixed-antenna factor-graph tracker: every read's phase, a constant-velocity track, iSAM2.

The published pipeline (``fg_rfid.fixed.nn_kf``; paper 2: Megalou et al., "Passive UHF-RFID
Hyperbolic Positioning of Moving Tags by Exploiting Neural Networks") interpolates, differences,
averages and filters the phase before a network maps it to positions. Here the phase of every
read enters a factor graph as it is; the network seeds it.

States (one every ``1 / state_rate_hz`` seconds while the tag is read)
    ``p_k`` (Point2 in the tag's plane ``z = tag_height_m``) and ``v_k`` (Vector2), linked by
    GTSAM's white-noise-on-acceleration factor (``WnoaMotionFactorPoint2``, power spectral
    density ``accel_psd``). A read at time ``t`` in ``[t_k, t_k+1)`` sees the track linearly
    interpolated between ``p_k`` and ``p_k+1``.
Height (``state_dim=3``)
    Point3 positions and 3-D velocities (``WnoaMotionFactorPoint3``), every state's height held
    near the tag's plane by a prior of ``height_sigma_m`` (the seeds stay 2-D: the network maps
    to the plane). How well the phase sees the height depends on the antennas: when they all
    stand at one height, the range ``sqrt(dx^2 + dy^2 + dz^2)`` is even in ``dz`` and flat in it
    at the antennas' height, so the height is unobservable there (and mirror-ambiguous about
    it elsewhere); the states' ``sigma_z`` then stays near ``height_sigma_m`` and x, y are as
    with Point2 states. Antennas at different heights make it observable.

Segments
    The reads of one antenna on one carrier frequency, split where the antenna misses the tag
    for more than ``segment_gap_s`` and after ``max_segment_s``. Every segment ``s`` has an
    unknown constant phase offset ``c_s`` (its antenna's offset plus a whole number of wraps).

Phase residuals (``fg_rfid.factors.interval_phase_residual``)
    ``wrap(phi - 4 pi d / lambda - c_s)`` for every read (paper 2, eq. 1 and 3), wrapped, so
    no read is ever unwrapped; Huber (or Cauchy) per read against multipath. Within a segment
    they carry the change of phase over time: the tag's displacement, to a fraction of a
    millimetre per read, from both stations.

Dwell velocities (``fg_rfid.factors.radial_velocity_residual``)
    The reader dwells some tens of milliseconds on one antenna; within a dwell the phase
    unwraps safely and its slope is the radial velocity: unambiguous where the phase from one
    dwell to the next (100-150 ms later) is not, which is what sharp turns need.

Pair links (``fg_rfid.factors.pair_link_residual``)
    For two overlapping segments of the antennas ``a``, ``b`` of a pair on one carrier,
    ``wrap(o_a - o_b - (c_a - c_b))``: the calibrated offset difference, known modulo the wrap,
    which makes the pair's phase difference a hyperbola (eq. 9-10). ``o`` comes from the reads
    of the setup's ``reference_tags`` (circular mean of ``phi - 4 pi d / lambda``, per antenna
    and carrier, as they arrive), else zero (calibrated).

All residuals of one interval (its reads, dwells and the links its new segments bring) form
one vector-valued factor (``fg_rfid.factors.IntervalFactor`` on the interval's ``IntervalRows``,
prepared once; a ``gtsam.CustomFactor`` for iSAM2): one Python call per interval and
linearisation.

The wrapped phase gives the likelihood a basin of about a quarter wavelength (of range, for
each antenna) around the truth, and local minima beyond; the rest of the tracker is about
staying in that basin:

Acquisition (a track's first ``acquisition_s``)
    The window's reads are aligned and differenced per pair (``fg_rfid.fixed.pairs``, the
    published front end), every whole-wrap reading of the pairs' differences (the paper's
    "possible trajectories", the sign and 2 pi ambiguities) is mapped to a position by the
    hyperbola network (or :class:`ExactHyperbolaSolver`), readings that leave the area or that
    no position explains are dropped, and each remaining hypothesis, with the dwells' velocity,
    is solved as a batch graph over the window: first with segments of one dwell (a wide basin
    around the hyperbolas), then with the real segments. The data decide: the hypothesis with
    the lowest cost is taken once its lead is ``decision_margin`` or the window has reached
    ``max_acquisition_s``.
Tracking
    The window seeds GTSAM's ``IncrementalFixedLagSmoother`` (``lag_s``; ``lag_s=None``: a
    plain ``ISAM2`` keeping everything). Each new state enters with one update, one interval
    after its reads (a look-ahead of ``1 / state_rate_hz``), initialised by the constant-velocity
    prediction corrected by the dwell velocities around it.
Sharp turns
    When the velocity changes sharply, the window around the turn is solved again after
    ``_TURN_SETTLE_S``, from the current estimate and from a turn model (the track before the
    turn, then a straight line at the velocity the dwells measured after it, for several turn
    times); if the turn model fits clearly better, the track is re-seeded from it.
Lost tracks
    ``lost_intervals`` intervals in a row whose reads misfit the updated track, or an estimate
    outside the area, end the track: its misfit states are withdrawn and the next reads
    re-acquire. So does ``track_gap_s`` without reads.

Speed: ``comparisons/fixed_fg.py`` measures it. On its 10-minute human path (6000 states, 2-core
Xeon shared with other work) the offline run takes about 8.5 s, 70 times faster than real time:
3.5-4 s of GTSAM's own work in the fixed-lag iSAM2 updates (0.6 ms per state: every update
re-eliminates the whole window, as the oldest state is marginalised, and about one in fifteen
relinearises most of it), 0.6 s in the interval factors' Python callbacks (25 000
linearisations of 15-25 us, 10 us of them GTSAM's own), 1.4 s in marginal covariances and
estimate back-substitution, 0.4 s in the turn checks (about 100, each 4 coarse and 1-5 fine
window solutions of 1.2 s of reads, 0.2 ms each), the rest, about 2 s, in Python bookkeeping.
The per-read work is compiled (``fg_rfid._kernels``: the interval rows with their Jacobian, the
dwell velocities, the initial velocities, the windows' Levenberg-Marquardt), the reads' rows of
an interval are made once for all its factors, a factor linearised again at the point it was
last evaluated at (iSAM2's batch steps relinearise every factor, most of them where they were)
answers from memory, and turn-model seeds that reach the same coarse solution share one fine
solution. The kernels compile once (about 10 s, then cached in ``__pycache__``); loading them
costs about 0.2 s per process.
"""

from __future__ import annotations

import itertools
import math
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Protocol

import gtsam
import numpy as np
from numpy.typing import NDArray

from fg_rfid import _kernels
from fg_rfid._kernels import READ
from fg_rfid.dense_lm import single_threaded_blas
from fg_rfid.errors import EstimationError, RecordingError
from fg_rfid.estimate import TrackPoint, TrackResult
from fg_rfid.factors import MIN_RANGE_M, IntervalFactor, IntervalRows, StackedIntervals
from fg_rfid.recording.setup import Setup
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import TWO_PI, wavelength_m
from nn_init.geometry import Geometry, geometry_from_setup

METHOD = "fg"


@dataclass(frozen=True)
class TrackerOptions:
    """Tuning of the tracker; every field can be passed as a keyword to the entry points.

    Attributes:
        state_rate_hz: states per second while the tag is read.
        phase_sigma_rad: standard deviation of one read's phase (noise plus fast multipath).
        robust: per-read kernel, ``huber``, ``cauchy`` or ``gaussian`` (none).
        robust_threshold: the kernel's width, in standard deviations.
        link_sigma_rad: standard deviation of a pair link (calibration and multipath bias of
            the pair's phase difference).
        accel_psd: power spectral density of the white-noise acceleration, m^2 / s^3.
        lost_intervals: this many consecutive intervals misfitting the updated track lose it;
            it is then re-acquired.
        segment_gap_s: an antenna that misses the tag this long starts a new segment.
        max_segment_s: longest segment; bounds how long one offset is trusted.
        track_gap_s: this long without reads ends the track; the next reads re-acquire.
        acquisition_s: reads gathered before the first hypotheses are tried.
        max_acquisition_s: longest acquisition window; then the best hypothesis is taken.
        decision_margin: cost lead (0.5 chi^2 units) the best acquisition hypothesis needs
            to be taken before ``max_acquisition_s``.
        area_margin_m: how far outside the setup's area a seed may lie.
        lag_s: fixed-lag smoothing window; ``None`` keeps every state (full iSAM2).
        relinearize_threshold: iSAM2 relinearises a position that moved by more than this (m);
            offsets and velocities, which enter linearly, only after ``_LINEAR_THRESHOLD``.
        relinearize_skip: iSAM2 checks for relinearisation every this many updates.
        compute_covariance: give every estimate a covariance.
        covariance_every_s: how often a new state's marginal covariance is computed; the
            states in between carry the last one (``estimate()`` always computes it).
        keep_history: keep every state's estimate for :meth:`FactorGraphTracker.smoothed`
            (turn off for endless streams; the estimates are still returned by ``push``).
        final_iterations: extra iSAM2 iterations at the end of an offline run.
        state_dim: 2 (positions in the tag's plane, Point2) or 3 (Point3: the height is
            estimated too, see the module's docstring).
        height_sigma_m: with ``state_dim=3``, standard deviation of the tag's height about the
            plane ``tag_height_m`` (a prior on every state).
    """

    state_rate_hz: float = 10.0
    phase_sigma_rad: float = 0.15
    robust: str = "huber"
    robust_threshold: float = 2.5
    link_sigma_rad: float = 0.03
    accel_psd: float = 1.0
    lost_intervals: int = 10
    segment_gap_s: float = 0.5
    max_segment_s: float = 5.0
    track_gap_s: float = 2.0
    acquisition_s: float = 1.0
    max_acquisition_s: float = 3.0
    decision_margin: float = 15.0
    area_margin_m: float = 0.3
    lag_s: float | None = 10.0
    relinearize_threshold: float = 0.05
    relinearize_skip: int = 1
    compute_covariance: bool = True
    covariance_every_s: float = 0.5
    keep_history: bool = True
    final_iterations: int = 3
    state_dim: int = 2
    height_sigma_m: float = 0.5

    def __post_init__(self) -> None:
        if self.robust not in ("huber", "cauchy", "gaussian"):
            raise EstimationError(f"robust must be huber, cauchy or gaussian, not {self.robust!r}")
        if self.state_dim not in (2, 3):
            raise EstimationError(f"state_dim must be 2 or 3, not {self.state_dim!r}")
        positive = ("state_rate_hz", "phase_sigma_rad", "link_sigma_rad", "accel_psd", "segment_gap_s",
                    "max_segment_s", "track_gap_s", "acquisition_s", "max_acquisition_s", "robust_threshold",
                    "height_sigma_m")
        for name in positive:
            if not getattr(self, name) > 0:
                raise EstimationError(f"option {name} must be positive, not {getattr(self, name)!r}")
        if self.lag_s is not None and self.lag_s < 2.0 * self.max_segment_s:
            raise EstimationError(
                f"lag_s ({self.lag_s:g} s) must be at least twice max_segment_s ({self.max_segment_s:g} s), "
                "so that segments leave the window after the states they link"
            )

    @classmethod
    def from_keywords(cls, options: Mapping[str, Any]) -> TrackerOptions:
        """Options from keyword arguments; unknown names raise ``EstimationError``."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise EstimationError(
                f"unknown factor-graph option(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}"
            )
        return cls(**options)


class HyperbolaSeeder(Protocol):
    """What seeds need from a hyperbola map: distance differences (n, pairs) -> positions (n, 2)."""

    def predict_distance_differences(self, dd: NDArray[np.float64]) -> NDArray[np.float64]: ...


class ExactHyperbolaSolver:
    """The intersection of the pairs' hyperbolas by least squares (stand-in for the network).

    For every row of distance differences, Gauss-Newton on ``dd_k(x, y) - dd_k`` (eq. 9-10 of
    paper 2) from a grid of starts over the area; the best solution is returned, whether it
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
        """Positions from unwrapped phase differences at the geometry's frequency (eq. 8)."""
        return self.predict_distance_differences(np.asarray(dphi) * self.geometry.wavelength_m / (4.0 * np.pi))

    def _residual(self, xy, z, target):
        pts = np.concatenate([xy, np.full(xy.shape[:-1] + (1,), z)], axis=-1)
        va = pts[..., None, :] - self._a
        vb = pts[..., None, :] - self._b
        da = np.linalg.norm(va, axis=-1)
        db = np.linalg.norm(vb, axis=-1)
        jac = va[..., :2] / da[..., None] - vb[..., :2] / db[..., None]
        return da - db - target, jac


class PhaseOffsetCalibration:
    """Per-antenna, per-frequency phase offsets from the reads of static reference tags.

    Each reference read is an observation ``phi - 4 pi d / lambda`` of its (antenna, carrier)
    offset (eq. 1 without noise); the offset is the circular mean of all of them, updated as
    reads arrive. Without reference tags, every offset is taken as calibrated, i.e. zero.
    """

    def __init__(
        self,
        reference_tags: Sequence[Mapping[str, Any]] | None,
        antennas: Mapping[int, tuple[float, float, float]],
        wrap_rad: float = TWO_PI,
    ):
        self.wrap_rad = float(wrap_rad)
        self.enabled = bool(reference_tags)
        self._tags = {}
        for tag in reference_tags or []:
            try:
                self._tags[str(tag["epc"]).lower()] = np.array(
                    [float(tag["x"]), float(tag["y"]), float(tag.get("z", 0.0))]
                )
            except (KeyError, TypeError, ValueError):
                raise RecordingError(f"reference tag {tag!r} needs an epc and x, y (and z) numbers") from None
        self._antennas = {int(p): np.asarray(xyz, dtype=float) for p, xyz in antennas.items()}
        self._sums: dict[tuple[int, int], complex] = {}

    @property
    def epcs(self) -> set[str]:
        return set(self._tags)

    def add(self, reads: TagReads) -> None:
        """Accumulates the reads of reference tags (other EPCs are ignored)."""
        if not self._tags or len(reads) == 0:
            return
        epcs = np.char.lower(reads.epc.astype(str))
        for epc, xyz in self._tags.items():
            mine = epcs == epc
            if not np.any(mine):
                continue
            ports = reads.antenna[mine]
            known = np.isin(ports, list(self._antennas))
            if not np.any(known):
                continue
            ports = ports[known]
            freqs = reads.frequency_hz[mine][known]
            ant = np.array([self._antennas[int(p)] for p in ports])
            d = np.linalg.norm(xyz - ant, axis=1)
            observed = reads.phase_rad[mine][known] - 4.0 * np.pi * d / wavelength_m(freqs)
            phasor = np.exp(1j * TWO_PI / self.wrap_rad * observed)
            keys = np.stack([ports, np.round(freqs).astype(np.int64)], axis=1)
            uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
            sums = np.zeros(uniq.shape[0], dtype=complex)
            np.add.at(sums, inverse.ravel(), phasor)
            for (port, f), z in zip(uniq, sums):
                key = (int(port), int(f))
                self._sums[key] = self._sums.get(key, 0.0) + complex(z)

    def offset(self, port: int, frequency_hz: float) -> float | None:
        """The offset of ``port`` at ``frequency_hz`` in ``[0, wrap)``; ``None`` when not yet seen
        (with reference tags), ``0.0`` without reference tags."""
        if not self.enabled:
            return 0.0
        z = self._sums.get((int(port), int(round(frequency_hz))))
        if z is None or z == 0:
            return None
        return float(np.mod(np.angle(z) * self.wrap_rad / TWO_PI, self.wrap_rad))

    def offsets(self) -> dict[tuple[int, float], float]:
        """Every calibrated ``(port, frequency_hz) -> offset``."""
        return {(p, float(f)): self.offset(p, f) for p, f in self._sums}


@dataclass
class _Segment:
    sid: int
    start_ns: int
    last_ns: int


_NONE, _NO_XYZ, _NO_SEGMENTS = np.zeros(0), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)


@dataclass
class _Interval:
    """One interval ``[t_k, t_k+1)``: its reads, their segments and the pair links it brings."""

    k: int
    t_ns: NDArray[np.int64]
    port: NDArray[np.int64]
    freq_key: NDArray[np.int64]
    alpha: NDArray[np.float64]
    antenna_xyz: NDArray[np.float64]
    kappa: NDArray[np.float64]
    phase_rad: NDArray[np.float64]
    # (the empty defaults are shared: these arrays are replaced, never changed in place)
    burst_alpha: NDArray[np.float64] = field(default_factory=lambda: _NONE)
    burst_xyz: NDArray[np.float64] = field(default_factory=lambda: _NO_XYZ)
    burst_rate: NDArray[np.float64] = field(default_factory=lambda: _NONE)
    burst_sigma: NDArray[np.float64] = field(default_factory=lambda: _NONE)
    segment: NDArray[np.int64] = field(default_factory=lambda: _NO_SEGMENTS)
    new_segments: list[int] = field(default_factory=list)
    links: list[tuple[int, int, float]] = field(default_factory=list)  # (sid_a, sid_b, o_a - o_b)
    #: The factor rows of the reads and dwells, and their standard deviations, made once
    #: (``FactorGraphTracker._interval_factor``): the same for every segmentation.
    rows: IntervalRows | None = None
    rows_sigma: NDArray[np.float64] | None = None

    @property
    def n_reads(self) -> int:
        return int(self.alpha.size)

    @property
    def last_read_ns(self) -> int | None:
        return int(self.t_ns[-1]) if self.t_ns.size else None

    def part(self, k: int, lo: int, hi: int) -> _Interval:
        """The reads ``lo:hi`` as (part of) interval ``k``."""
        return _Interval(k, self.t_ns[lo:hi], self.port[lo:hi], self.freq_key[lo:hi], self.alpha[lo:hi],
                         self.antenna_xyz[lo:hi], self.kappa[lo:hi], self.phase_rad[lo:hi])

    @staticmethod
    def join(k: int, parts: Sequence[_Interval]) -> _Interval:
        """Parts of interval ``k`` (pushed in separate chunks) as one."""
        if len(parts) == 1:
            return parts[0]
        columns = ("t_ns", "port", "freq_key", "alpha", "antenna_xyz", "kappa", "phase_rad")
        return _Interval(k, *(np.concatenate([getattr(p, c) for p in parts]) for c in columns))


class _Segmenter:
    """Cuts each (antenna, carrier) channel's reads into segments and links the overlapping
    segments of the two antennas of a pair (pair links wait until the calibration knows both
    antennas' offsets at the carrier)."""

    def __init__(
        self,
        pairs: Sequence[tuple[int, int]],
        calibration: PhaseOffsetCalibration,
        gap_s: float,
        max_s: float,
        first_id: int = 0,
    ):
        self._partner: dict[int, list[tuple[int, bool]]] = {}
        for a, b in pairs:
            self._partner.setdefault(int(a), []).append((int(b), True))
            self._partner.setdefault(int(b), []).append((int(a), False))
        self._calibration = calibration
        self._gap_ns, self._max_ns = gap_s * 1e9, max_s * 1e9
        self._next_id = first_id
        self._active: dict[tuple[int, int], _Segment] = {}
        self._waiting: list[tuple[int, int, int, int, int]] = []  # (sid_a, sid_b, port_a, port_b, freq_key)

    def reset(self) -> None:
        """Forgets the open segments and waiting links (a track ended)."""
        self._active.clear()
        self._waiting.clear()

    def open_segment(self, port: int, freq_key: int, t_ns: int) -> _Segment | None:
        """The segment a read of ``port`` on ``freq_key`` at ``t_ns`` would continue, if any."""
        s = self._active.get((port, freq_key))
        if s is None or t_ns - s.last_ns > self._gap_ns or t_ns - s.start_ns > self._max_ns:
            return None
        return s

    def assign(self, interval: _Interval) -> None:
        """Fills the interval's ``segment``, ``new_segments`` and ``links``."""
        seg = np.empty(interval.n_reads, dtype=np.int64)
        new: list[int] = []
        for i, (t, port, f) in enumerate(zip(interval.t_ns.tolist(), interval.port.tolist(), interval.freq_key.tolist())):
            s = self._active.get((port, f))
            if s is None or t - s.last_ns > self._gap_ns or t - s.start_ns > self._max_ns:
                s = _Segment(self._next_id, t, t)
                self._next_id += 1
                self._active[(port, f)] = s
                new.append(s.sid)
                for partner, first in self._partner.get(port, []):
                    other = self._active.get((partner, f))
                    if other is not None and t - other.last_ns <= self._gap_ns:
                        link = (s.sid, other.sid, port, partner) if first else (other.sid, s.sid, partner, port)
                        self._waiting.append((*link, f))
            s.last_ns = t
            seg[i] = s.sid
        interval.segment = seg
        interval.new_segments = new
        interval.links = []
        still = []
        for waiting in self._waiting:
            sid_a, sid_b, port_a, port_b, f = waiting
            oa, ob = self._calibration.offset(port_a, f), self._calibration.offset(port_b, f)
            if oa is None or ob is None:
                still.append(waiting)
            else:
                interval.links.append((sid_a, sid_b, oa - ob))
        self._waiting = still


#: An interval without reads (the missing following one in ``_turned_velocity``).
_NO_INTERVAL = _Interval(-1, _NO_SEGMENTS, _NO_SEGMENTS, _NO_SEGMENTS, _NONE, _NO_XYZ, _NONE, _NONE)

#: A factor of a window: GTSAM's (motion, priors) or an interval's.
_WindowFactor = gtsam.NonlinearFactor | IntervalFactor


@dataclass
class _Window:
    """The factors of a window of consecutive intervals, without the prior on its first state,
    over one vector of its variables: the states ``p_k, v_k`` in time order, then the offsets
    of the segments in the order the window first reads them.

    Attributes:
        factors: GTSAM's (motion, height) and the intervals', in graph order.
        keys, column: the variables in the vector's order, and each one's first column.
        intervals_stacked: the interval factors for a dense solver.
        first_reads: the stacked rows that give the segments their initial offsets: the reads
            of each segment in the interval that first reads it.
    """

    track: int
    intervals: list[_Interval]
    factors: list[_WindowFactor]
    keys: list[int]
    column: dict[int, int]
    size: int
    dim: int
    wrap_rad: float
    intervals_stacked: StackedIntervals
    first_reads: NDArray[np.bool_]
    #: GTSAM's factors of the window as whitened rows ``(A, c)`` (``_linear_rows``), made once.
    linear: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    @property
    def n_states(self) -> int:
        return len(self.intervals) + 1

    def initial(self, positions: NDArray, velocities: NDArray) -> NDArray[np.float64]:
        """The vector of a seed trajectory (one row per state), with the initial offsets: the
        circular mean of what each segment's first reads leave after the distance along the
        seed."""
        d, n = self.dim, self.n_states
        x = np.zeros(self.size)
        states = x[: 2 * d * n].reshape(n, 2, d)
        states[:, 0], states[:, 1] = positions, velocities
        if self.first_reads.any():
            r = self.intervals_stacked.residual(x, raw=True)[self.first_reads]
            cols = self.intervals_stacked.offsets[self.first_reads, 0]
            angle = TWO_PI / self.wrap_rad * r
            y = np.bincount(cols, np.sin(angle), minlength=x.size)
            z = np.bincount(cols, np.cos(angle), minlength=x.size)
            offsets = slice(2 * d * n, x.size)
            x[offsets] = np.arctan2(y[offsets], z[offsets]) * self.wrap_rad / TWO_PI
        return x

    def states(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(positions, velocities)`` of a vector, one row per state."""
        states = x[: 2 * self.dim * self.n_states].reshape(self.n_states, 2, self.dim)
        return states[:, 0].copy(), states[:, 1].copy()

    def values(self, x: NDArray[np.float64]) -> gtsam.Values:
        """A vector as GTSAM values (for the incremental solver)."""
        out = gtsam.Values()
        d, n = self.dim, self.n_states
        for i, key in enumerate(self.keys):
            c = self.column[key]
            if i < 2 * n:
                out.insert(key, x[c : c + d])
            else:
                out.insert(key, float(x[c]))
        return out


@dataclass
class _Batch:
    """A window's batch problem from one seed: the window, the prior on its first state and the
    initial vector."""

    window: _Window
    priors: list[gtsam.NonlinearFactor]
    x0: NDArray[np.float64]

    def factor_graph(self) -> gtsam.NonlinearFactorGraph:
        """All the factors as one GTSAM graph, in their order (for the incremental solver)."""
        graph = gtsam.NonlinearFactorGraph()
        for factor in [*self.priors, *self.window.factors]:
            graph.add(factor.custom_factor() if isinstance(factor, IntervalFactor) else factor)
        return graph


def _key(kind: str, track: int, k: int) -> int:
    """Key of a track's state variable: ``p`` position, ``v`` velocity."""
    return gtsam.symbol(kind, (track << _TRACK_SHIFT) | k)


def _p(track: int, k: int) -> int:
    return _key("p", track, k)


def _v(track: int, k: int) -> int:
    return _key("v", track, k)


def _c(s: int) -> int:
    return gtsam.symbol("c", s)


def _circular_mean(angle_rad: NDArray[np.float64], wrap_rad: float) -> float:
    z = np.mean(np.exp(1j * TWO_PI / wrap_rad * np.asarray(angle_rad)))
    return float(np.angle(z) * wrap_rad / TWO_PI)


class FactorGraphTracker:
    """Streaming tracker of one tag from fixed antennas: push reads, read the estimate.

    Args:
        setup: the recording's setup (``Setup`` or its metadata dict) with ``antennas``,
            ``antenna_pairs``, ``area`` and optionally ``tag_height_m``, ``reference_tags``.
        epc: the tracked tag; reads of other EPCs are ignored, except reference tags'.
        model: the hyperbola map seeding each acquisition (``nn_init`` ``HyperbolaModel`` or
            anything with ``predict_distance_differences``); ``None`` uses the exact solver.
        options: tuning; keyword ``overrides`` replace single fields.

    Raises:
        GeometryError: the setup does not describe a fixed installation.
        EstimationError: an option is out of range.
    """

    def __init__(
        self,
        setup: Setup | Mapping[str, str],
        epc: str,
        model: HyperbolaSeeder | None = None,
        options: TrackerOptions | None = None,
        **overrides: Any,
    ):
        if isinstance(setup, Setup):
            parsed, meta = setup, setup.to_metadata()
        else:
            meta = dict(setup)
            parsed = Setup.from_metadata({"format_version": "1", "mode": "fixed", **meta})
        self.geometry = geometry_from_setup(meta)
        base = options or TrackerOptions()
        self.options = TrackerOptions.from_keywords({**_fields(base), **overrides}) if overrides else base
        o = self.options
        self.epc = epc.lower()
        self.wrap_rad = float(parsed.phase_wrap_rad)
        self.model: HyperbolaSeeder = model if model is not None else ExactHyperbolaSolver(self.geometry)
        self.calibration = PhaseOffsetCalibration(parsed.reference_tags, self.geometry.antennas, self.wrap_rad)
        self._antenna_xyz = {p: self.geometry.antenna_position(p) for p in self.geometry.antennas}
        self._antenna_table = np.zeros((max(self._antenna_xyz) + 1, 3))  # port -> position
        for port, xyz in self._antenna_xyz.items():
            self._antenna_table[port] = xyz
        self._segmenter = _Segmenter(self.geometry.pairs, self.calibration, o.segment_gap_s, o.max_segment_s)
        self._dt_ns = int(round(1e9 / o.state_rate_hz))
        self._dt_s = self._dt_ns * 1e-9
        self._dim = o.state_dim
        self._plane_z = float(self.geometry.tag_height_m)
        self._q = np.full(self._dim, o.accel_psd)
        self._wnoa = gtsam.WnoaMotionFactorPoint2 if self._dim == 2 else gtsam.WnoaMotionFactorPoint3
        # x and y free (zero precision), z about the plane
        self._height_noise = gtsam.noiseModel.Diagonal.Precisions(np.array([0.0, 0.0, o.height_sigma_m**-2]))

        self._origin_ns: int | None = None
        self._pending_k = 0
        self._pending: list[_Interval] = []  # parts of the open interval
        self._last_read_ns: int | None = None
        self._buffer: list[_Interval] = []  # intervals of a pending acquisition
        self._last_attempt_ns: int | None = None

        self._smoother: Any = None
        self._track = 0  # current track; 0 before the first
        self._tracking = False
        self._k: int | None = None  # newest state of the current track
        self._streak = 0  # consecutive intervals that misfit the track
        self._ahead: _Interval | None = None  # the newest interval, held back one interval
        self._recent: deque[_Interval] = deque()  # the current track's latest intervals
        self._turn_ns: int | None = None  # time of a sharp turn waiting to be checked
        self._before_turn: tuple[int, NDArray, NDArray] = (0, np.zeros(self._dim), np.zeros(self._dim))  # (t, p, v)
        self._states: deque[tuple[int, int]] = deque()  # (track, k) the solver holds, oldest first
        self._owner: dict[int, int | None] = {}  # k -> track reporting it (None: withdrawn)
        self._live_segments: dict[int, int] = {}  # segment -> last read, of the current track
        self._history: dict[int, TrackPoint] = {}  # estimates of states that left the solver
        self._covariances: dict[tuple[int, int], NDArray[np.float64]] = {}  # of the states held
        self._last_covariance: tuple[int, NDArray[np.float64]] | None = None  # (t_ns, covariance)
        #: Wall time of the latest updates (one per state, and one per track start), seconds.
        self.update_times_s: deque[float] = deque(maxlen=_UPDATE_TIMES_KEPT)
        #: Counters: intervals that misfit their track, tracks lost, re-seeds at sharp turns,
        #: tracks started (all causes).
        self.misfits = 0
        self.reseeds = 0
        self.losses = 0
        self.tracks = 0

    # -- public streaming API ----------------------------------------------------------

    def push(self, reads: TagReads) -> list[TrackPoint]:
        """Feeds reads (any EPCs, in time order) and returns the estimates of the states they closed.

        A state's estimate is returned when the state enters the graph: the filtered estimate
        of a tracked state, or the batch estimate of each state of an acquisition window. When
        the tracker re-seeds a track, the states of the re-seeded window come again, with
        earlier times than the last estimate returned.

        Raises:
            EstimationError: the reads are older than reads already pushed.
        """
        if len(reads) == 0:
            return []
        if self.calibration.enabled:
            self.calibration.add(reads)
        mine = (np.char.lower(reads.epc.astype(str)) == self.epc) & np.isin(reads.antenna, list(self._antenna_xyz))
        if not np.any(mine):
            return []
        target = reads.select(mine)
        if np.any(np.diff(target.t_ns) < 0):
            target = target.select(np.argsort(target.t_ns, kind="stable"))
        if self._origin_ns is None:
            self._origin_ns = int(target.t_ns[0])
        step = (target.t_ns - self._origin_ns) // self._dt_ns
        if step[0] < self._pending_k:
            raise EstimationError(
                f"reads pushed out of time order: t_ns={int(target.t_ns[0])} is older than reads already processed"
            )
        out: list[TrackPoint] = []
        columns = self._read_columns(target, step)
        bounds = np.flatnonzero(np.diff(step)) + 1
        for lo, hi in zip(np.r_[0, bounds].tolist(), np.r_[bounds, step.size].tolist()):
            k = int(step[lo])
            while self._pending_k < k:
                out.extend(self._close_interval())
            self._pending.append(columns.part(k, lo, hi))
        return out

    def advance(self, t_ns: int) -> list[TrackPoint]:
        """Declares that no read older than ``t_ns`` is still to come; closes the intervals due."""
        out: list[TrackPoint] = []
        if self._origin_ns is None:
            return out
        while self._t(self._pending_k + 1) <= t_ns:
            out.extend(self._close_interval())
        return out

    def flush(self) -> list[TrackPoint]:
        """Ends the stream: closes the open interval and settles a pending acquisition."""
        out: list[TrackPoint] = []
        if self._origin_ns is None:
            return out
        if self._pending:
            out.extend(self._close_interval())
        out.extend(self._settle_ahead(None))
        if self._tracking and self._turn_ns is not None:
            turn_ns, self._turn_ns = self._turn_ns, None
            out.extend(self._check_turn(turn_ns))
        if not self._tracking and self._buffer:
            out.extend(self._try_acquire(force=True))
        return out

    def estimate(self) -> TrackPoint | None:
        """The current estimate of the newest state, with its covariance; ``None`` between tracks."""
        if not self._tracking:
            return None
        return self._point(self._track, self._k, covariance=True)

    def smoothed(self) -> list[TrackPoint]:
        """The smoothed track in time order: every state's estimate given all data so far (full
        iSAM2), or, with ``lag_s``, the fixed-lag estimate each state had when it left the window."""
        if self._smoother is not None:
            for _ in range(self.options.final_iterations):
                self._smoother.update()
        points = dict(self._history)
        # with the full iSAM2 the marginals are the smoothed ones; within a lag, as stored
        fresh = True if self.options.lag_s is None and self.options.compute_covariance else None
        for track, k in self._states:
            if self._owner.get(k) == track:
                points[k] = self._point(track, k, covariance=fresh)
        return [points[k] for k in sorted(points)]

    @property
    def num_variables(self) -> int:
        """Variables the incremental solver currently holds."""
        return 0 if self._smoother is None else int(self._smoother.calculateEstimate().size())

    @property
    def tracking(self) -> bool:
        """Whether a track is running (else the tracker waits for, or acquires, one)."""
        return self._tracking

    # -- intervals ---------------------------------------------------------------------

    def _t(self, k: int) -> int:
        return self._origin_ns + k * self._dt_ns

    def _stamp(self, t_ns: int) -> float:
        return (t_ns - self._origin_ns) * 1e-9

    def _interval(self, k: int, reads: TagReads | None) -> _Interval:
        """Interval ``k`` of reads that all fall in it (``None``: no reads), its dwells measured."""
        if reads is None:
            interval = _Interval(k, _NO_SEGMENTS, _NO_SEGMENTS, _NO_SEGMENTS, _NONE, _NO_XYZ, _NONE, _NONE)
        else:
            interval = self._read_columns(reads, np.full(len(reads), k))
        self._measure_bursts(interval)
        return interval

    def _read_columns(self, reads: TagReads, step: NDArray[np.int64]) -> _Interval:
        """What the factors need of each read, for reads in the intervals ``step`` (each read's
        ``alpha`` in its own): computed once per pushed chunk, then cut into intervals
        (:meth:`_Interval.part`)."""
        return _Interval(
            k=int(step[0]),
            t_ns=reads.t_ns,
            port=reads.antenna,
            freq_key=np.round(reads.frequency_hz).astype(np.int64),
            alpha=(reads.t_ns - (self._origin_ns + step * self._dt_ns)) / self._dt_ns,
            antenna_xyz=self._antenna_table[reads.antenna],
            kappa=4.0 * np.pi / wavelength_m(reads.frequency_hz),
            phase_rad=reads.phase_rad.astype(float),
        )

    def _measure_bursts(self, interval: _Interval) -> None:
        """Radial velocity of every reader dwell of the interval.

        Within one dwell on an antenna (a few reads over some tens of milliseconds) the phase
        moves by much less than half a wrap, so it unwraps safely, and its slope is the radial
        velocity ``slope / kappa``: unambiguous, unlike the phase from one dwell to the next,
        which is what recovers the track when the tag turns sharply.
        """
        if interval.n_reads < _MIN_BURST_READS:
            return
        # the dwells: runs of reads of one antenna on one carrier without a long gap (the reads
        # are in time order; a stable sort by antenna keeps them so), each unwrapped on its own
        # (np.unwrap's rule); the least-squares slope of phase over time over kappa, and its
        # standard deviation, inflated: the same reads are phase residuals too, and are not to
        # be counted twice
        first, alpha, rate, sigma = _kernels.reader_dwells(
            interval.t_ns, interval.port, interval.freq_key, interval.phase_rad, interval.alpha, interval.kappa,
            self.wrap_rad, _BURST_GAP_S * 1e9, _MIN_BURST_READS, _MIN_BURST_S,
            _BURST_INFLATION * self.options.phase_sigma_rad,
        )
        if first.size:
            interval.burst_alpha, interval.burst_xyz = alpha, interval.antenna_xyz[first]
            interval.burst_rate, interval.burst_sigma = rate, sigma

    def _close_interval(self) -> list[TrackPoint]:
        k = self._pending_k
        parts, self._pending = self._pending, []
        self._pending_k = k + 1
        if not parts and (
            self._last_read_ns is None or self._t(k + 1) - self._last_read_ns > self.options.track_gap_s * 1e9
        ):
            out = self._settle_ahead(None)
            self._end_track()
            return out
        if parts:
            interval = _Interval.join(k, parts)
            self._measure_bursts(interval)
            self._last_read_ns = interval.last_read_ns
        else:
            interval = self._interval(k, None)
        out: list[TrackPoint] = []
        if self._tracking:
            # the interval before enters the graph now, its new state's velocity seeded by
            # this interval's dwells too
            out = self._settle_ahead(interval)
        if self._tracking:
            self._segmenter.assign(interval)
            self._ahead = interval
            return out
        if not self._buffer and interval.n_reads == 0:
            return out
        self._segmenter.assign(interval)
        self._buffer.append(interval)
        return out + self._try_acquire()

    def _settle_ahead(self, following: _Interval | None) -> list[TrackPoint]:
        """Adds the interval held back for look-ahead to the graph."""
        if self._ahead is None or not self._tracking:
            return []
        interval, self._ahead = self._ahead, None
        return self._extend(interval, following)

    def _inside(self, k: int) -> bool:
        p = self._position(_p(self._track, k))
        return bool(self.geometry.area.contains(float(p[0]), float(p[1]), margin_m=_LOST_MARGIN_M))

    def _lose_track(self) -> None:
        """Ends a track whose reads stopped fitting it, or that left the area; the states since
        the misfit began (at least the last ``_WITHDRAW_STATES``: a track runs off before its
        reads misfit), and those outside the area, are withdrawn from the smoothed track, and
        the next reads re-acquire."""
        area = self.geometry.area
        for track, k in self._states:
            if track != self._track or self._owner.get(k) != track:
                continue
            p = self._position(_p(track, k))
            recent = k > self._k - max(self._streak, _WITHDRAW_STATES)
            if recent or not area.contains(p[:1], p[1:2], margin_m=self.options.area_margin_m)[0]:
                self._owner[k] = None
        self.losses += 1
        self._end_track()

    def _end_track(self) -> None:
        if self._tracking or self._buffer:
            self._tracking = False
            self._streak = 0
            self._ahead = None
            self._buffer = []
            self._recent.clear()
            self._turn_ns = None
            self._segmenter.reset()
            self._last_attempt_ns = None

    def _misfit(self, interval: _Interval, factor: IntervalFactor) -> bool:
        """Whether the interval's reads misfit the updated track: more than half of its phase
        residuals beyond ``_MISFIT_SIGMAS``. A track whose intervals keep misfitting has lost
        the tag (a wrong basin of the wrapped phase) and is re-acquired."""
        if interval.n_reads < _MISFIT_MIN_READS:
            return False
        track, k = self._track, interval.k
        estimate = self._smoother.calculateEstimateDouble
        offsets = np.array([estimate(key) for key in factor.keys[-factor.rows.n_offsets :]])
        r = factor.read_residuals(self._position(_p(track, k)), self._position(_p(track, k + 1)), offsets)
        return np.count_nonzero(np.abs(r) > _MISFIT_SIGMAS * self.options.phase_sigma_rad) > 0.5 * r.size

    # -- factors -----------------------------------------------------------------------

    def _interval_factor(
        self, track: int, interval: _Interval, links: list[tuple[int, int, float]] | None = None
    ) -> tuple[IntervalFactor | None, list[int]]:
        """One factor holding every phase residual, radial velocity and pair link (default: the
        interval's) of an interval (rows in that order); and the segments it involves."""
        links = interval.links if links is None else links
        n, n_bursts, n_links = interval.n_reads, interval.burst_alpha.size, len(links)
        if n + n_links == 0:
            return None, []
        link_ids = [sid for a, b, _ in links for sid in (a, b)]
        seg_ids = list(dict.fromkeys([*interval.segment.tolist(), *link_ids]))
        column = {sid: i for i, sid in enumerate(seg_ids)}
        o = self.options
        if interval.rows is None:
            interval.rows = IntervalRows.of_reads(
                self._dim, interval.alpha, interval.antenna_xyz, self._plane_z, interval.kappa, interval.phase_rad,
                interval.burst_alpha, interval.burst_xyz, interval.burst_rate, self.wrap_rad,
            )
            interval.rows_sigma = np.concatenate([np.full(n, o.phase_sigma_rad), interval.burst_sigma])
        rows = interval.rows.with_segments(
            np.array([column[sid] for sid in interval.segment.tolist()], dtype=np.int64), len(seg_ids),
            np.array([column[a] for a, _, _ in links], dtype=np.int64),
            np.array([column[b] for _, b, _ in links], dtype=np.int64),
            np.array([t for _, _, t in links], dtype=float),
        )
        sigma = interval.rows_sigma
        if n_links:
            sigma = np.concatenate([sigma, np.full(n_links, o.link_sigma_rad)])
        k = interval.k
        velocity_keys = [_v(track, k), _v(track, k + 1)] if n_bursts else []
        keys = [_p(track, k), _p(track, k + 1), *velocity_keys, *[_c(sid) for sid in seg_ids]]
        return IntervalFactor(rows, keys, sigma, o.robust, o.robust_threshold), seg_ids

    def _initial_offsets(
        self, interval: _Interval, factor: IntervalFactor, p_a: NDArray, p_b: NDArray, values: gtsam.Values
    ) -> None:
        """Initial offsets of the interval's new segments: the circular mean of what their reads
        leave after the distance along the predicted track."""
        if not interval.new_segments:
            return
        r = factor.read_residuals(p_a, p_b, np.zeros(factor.rows.n_offsets))
        for sid in interval.new_segments:
            values.insert(_c(sid), _circular_mean(r[interval.segment == sid], self.wrap_rad))

    def _motion_factor(self, track: int, k: int) -> gtsam.NonlinearFactor:
        """White-noise-acceleration prior between states k and k+1 (GTSAM's WNOA factor)."""
        return self._wnoa(
            gtsam.StateData(_p(track, k), _v(track, k), self._stamp(self._t(k))),
            gtsam.StateData(_p(track, k + 1), _v(track, k + 1), self._stamp(self._t(k + 1))),
            self._q,
        )

    def _height_prior(self, key: int) -> gtsam.NonlinearFactor:
        """Point3 states: the tag's height about its plane (``height_sigma_m``), x and y free."""
        return gtsam.PriorFactorPoint3(key, np.array([0.0, 0.0, self._plane_z]), self._height_noise)

    def _lift(self, xy: NDArray, velocity: bool = False) -> NDArray:
        """Plane coordinates (..., 2) of a seed as state coordinates: on the plane, or moving
        along it, for Point3 states."""
        if self._dim == 2:
            return xy
        z = np.zeros(xy.shape[:-1] + (1,)) if velocity else np.full(xy.shape[:-1] + (1,), self._plane_z)
        return np.concatenate([xy, z], axis=-1)

    def _xyz(self, p: NDArray) -> NDArray:
        """A state's position as a point of the world frame."""
        return p if self._dim == 3 else np.append(p, self._plane_z)

    def _position(self, key: int) -> NDArray:
        """The solver's estimate of a position variable."""
        if self._dim == 2:
            return self._smoother.calculateEstimatePoint2(key)
        return self._smoother.calculateEstimatePoint3(key)

    def _window(self, track: int, intervals: Sequence[_Interval]) -> _Window:
        """The factors of a batch graph of consecutive intervals (with their segments and links),
        to be solved from one seed or several. Links to segments that have no read in the window
        are left out."""
        d = self._dim
        ks = [iv.k for iv in intervals] + [intervals[-1].k + 1]
        keys = [key for k in ks for key in (_p(track, k), _v(track, k))]
        factors: list[_WindowFactor] = []
        natives: list[IntervalFactor] = []
        native_interval: list[int] = []  # the interval of each
        first_interval: dict[int, int] = {}  # segment -> the interval that first reads it
        seen: set[int] = set()
        for i, interval in enumerate(intervals):
            k = interval.k
            factors.append(self._motion_factor(track, k))
            if d == 3:
                factors.append(self._height_prior(_p(track, k + 1)))
            for sid in dict.fromkeys(interval.segment.tolist()):
                if sid not in seen:
                    seen.add(sid)
                    first_interval[sid] = i
                    keys.append(_c(sid))
            links = [link for link in interval.links if link[0] in seen and link[1] in seen]
            factor, _ = self._interval_factor(track, interval, links)
            if factor is not None:
                factors.append(factor)
                natives.append(factor)
                native_interval.append(i)
        column, at = {}, 0
        for j, key in enumerate(keys):
            column[key] = at
            at += d if j < 2 * len(ks) else 1
        stacked = StackedIntervals(natives, column, d)
        # a read gives its segment's initial offset in the interval that first reads it
        first_of_column = np.full(at, -1)
        for sid, i in first_interval.items():
            first_of_column[column[_c(sid)]] = i
        row_interval = np.repeat(np.array(native_interval, dtype=np.int64), [f.rows.size for f in natives])
        reads = stacked.kind == READ
        first_reads = reads & (first_of_column[np.where(reads, stacked.offsets[:, 0], 0)] == row_interval)
        return _Window(track, list(intervals), factors, keys, column, at, d, self.wrap_rad, stacked, first_reads)

    def _window_graph(
        self,
        window: _Window,
        positions: NDArray,
        velocities: NDArray,
        start: tuple[NDArray, NDArray, NDArray, NDArray] | None = None,
    ) -> _Batch:
        """A window's batch problem from a seed trajectory.

        Args:
            window: the intervals and their factors.
            positions, velocities: the seed, one row per state (len(intervals) + 1).
            start: prior ``(p, P, v, V)`` (means and covariances) on the first state; ``None``
                for a weak one.
        """
        track, k0, dim = window.track, window.intervals[0].k, self._dim
        if start is None:
            p_sigma = np.r_[np.full(2, _START_SIGMA_M), np.full(dim - 2, self.options.height_sigma_m)]
            start = (positions[0], np.diag(p_sigma**2), np.zeros(dim), np.eye(dim) * _START_SIGMA_M_S**2)
        p0, p_cov, v0, v_cov = start
        prior = gtsam.PriorFactorPoint2 if dim == 2 else gtsam.PriorFactorPoint3
        priors = [
            prior(_p(track, k0), p0, gtsam.noiseModel.Gaussian.Covariance(p_cov)),
            gtsam.PriorFactorVector(_v(track, k0), v0, gtsam.noiseModel.Gaussian.Covariance(v_cov)),
        ]
        return _Batch(window, priors, window.initial(positions, velocities))

    def _state_times_s(self, intervals: Sequence[_Interval]) -> NDArray[np.float64]:
        return np.array([self._stamp(self._t(iv.k)) for iv in intervals] + [self._stamp(self._t(intervals[-1].k + 1))])

    # -- acquisition -------------------------------------------------------------------

    def _try_acquire(self, force: bool = False) -> list[TrackPoint]:
        o = self.options
        last_ns = self._t(self._buffer[-1].k + 1)
        span_s = (last_ns - self._t(self._buffer[0].k)) * 1e-9
        if span_s + 1e-9 < o.acquisition_s and not force:
            return []
        # hypotheses are tried again every half acquisition window, not every interval
        if (
            not force
            and self._last_attempt_ns is not None
            and last_ns - self._last_attempt_ns < 0.5 * o.acquisition_s * 1e9
            and span_s < o.max_acquisition_s
        ):
            return []
        self._last_attempt_ns = last_ns
        decide = force or span_s >= o.max_acquisition_s
        state_t = self._state_times_s(self._buffer)
        t_mid = 0.5 * (state_t[0] + state_t[-1])
        # coarse to fine: segments of about one reader dwell first (a wide basin), then the real ones
        track = self._track + 1
        coarse = fine = None
        solutions, solved = [], []
        for centre in self._hypothesis_centres():
            centre = self._lift(centre)
            velocity = self._burst_velocity(self._buffer, centre)
            if velocity is None or np.linalg.norm(velocity) > _MAX_SPEED_M_S:
                continue
            if coarse is None:
                coarse, fine = self._window(track, self._coarse(self._buffer)), self._window(track, self._buffer)
            positions = centre[None, :] + (state_t - t_mid)[:, None] * velocity[None, :]
            rough, _ = _optimize(self._window_graph(coarse, positions, np.broadcast_to(velocity, positions.shape)),
                                 _COARSE_ITERATIONS)
            solutions.append(self._solve_window(fine, *coarse.states(rough), solved=solved))
        if not solutions:
            if decide:
                self._end_track()
            return []
        solutions.sort(key=lambda s: s[0])
        clear = len(solutions) == 1 or solutions[1][0] - solutions[0][0] >= o.decision_margin
        if not (clear or decide):
            return []
        _, batch, solution = solutions[0]
        buffer, self._buffer = self._buffer, []
        return self._start_track(track, buffer, batch, solution)

    def _coarse(self, intervals: Sequence[_Interval]) -> list[_Interval]:
        """Copies of consecutive intervals cut into segments of about one reader dwell: the
        phase then carries no displacement from dwell to dwell, and the window's likelihood has
        a wide basin around the hyperbolas."""
        segmenter = _Segmenter(
            self.geometry.pairs, self.calibration, self.options.segment_gap_s, _COARSE_SEGMENT_S, first_id=_COARSE_IDS
        )
        coarse = [replace(iv) for iv in intervals]
        for interval in coarse:
            segmenter.assign(interval)
        return coarse

    def _solve_window(
        self, window: _Window, positions: NDArray, velocities: NDArray, start=None, solved: list | None = None
    ) -> tuple[float, _Batch, NDArray[np.float64]]:
        """The window's batch solution (with its real segments) from a rough solution of its
        states; its cost.

        ``solved`` keeps the solutions of one window: a rough solution that coincides with an
        earlier one (several seeds often reach the same coarse optimum) takes its solution.
        """
        state = np.concatenate([positions.ravel(), velocities.ravel()])
        for earlier, solution in solved or []:
            if np.abs(earlier - state).max() < _SAME_START:
                return solution
        batch = self._window_graph(window, positions, velocities, start)
        x, cost = _optimize(batch)
        if solved is not None:
            solved.append((state, (cost, batch, x)))
        return cost, batch, x

    def _hypothesis_centres(self) -> list[NDArray[np.float64]]:
        """One position per plausible whole-wrap reading of the pairs' phase differences over the
        window (paper 2, II-A3 and II-D), from the hyperbola map."""
        from fg_rfid.fixed.pairs import align_reads, candidate_shifts, pair_differences

        buffer = [iv for iv in self._buffer if iv.n_reads]
        n = sum(iv.n_reads for iv in buffer)
        reads = TagReads(
            t_ns=np.concatenate([iv.t_ns for iv in buffer]),
            epc=np.full(n, self.epc),
            antenna=np.concatenate([iv.port for iv in buffer]),
            phase_rad=np.concatenate([iv.phase_rad for iv in buffer]),
            frequency_hz=np.concatenate([iv.freq_key for iv in buffer]).astype(float),
            rssi_dbm=np.full(n, np.nan),
            doppler_hz=np.full(n, np.nan),
        )
        try:
            aligned = align_reads(reads, self.geometry.pairs, wrap_rad=self.wrap_rad)
        except EstimationError:
            return []
        offsets = self.calibration.offsets() if self.calibration.enabled else None
        diffs = pair_differences(aligned, self.geometry.pairs, self.geometry.antennas, offsets)
        last = aligned.segment == aligned.segment[-1]
        if np.count_nonzero(last) < _MIN_ALIGNED:
            return []
        area = self.geometry.area
        centres = []
        for combo in itertools.product(*[candidate_shifts(d.dd_m[last], d.step_m[last], d.bound_m) for d in diffs]):
            dd = np.array([[np.median(d.candidate(j)[last]) for d, j in zip(diffs, combo)]])
            xy = np.asarray(self.model.predict_distance_differences(dd), dtype=float)
            explained = np.abs(self.geometry.distance_differences(xy[:, 0], xy[:, 1]) - dd).max() < _SEED_DD_TOLERANCE_M
            if explained and area.contains(xy[:, 0], xy[:, 1], margin_m=self.options.area_margin_m)[0]:
                centres.append(xy[0])
        return centres

    def _burst_velocity(self, intervals: Sequence[_Interval], position: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """The velocity from the dwells' radial velocities for a tag near ``position``: least
        squares on ``u . v = rate`` (the stations see the tag from different directions), along
        the plane (for Point3 states too: antennas near the tag's height hardly see its vertical
        velocity)."""
        rows, rates, weights = [], [], []
        tag = self._xyz(position)
        for interval in intervals:
            for xyz, rate, sigma in zip(interval.burst_xyz, interval.burst_rate, interval.burst_sigma):
                los = tag - xyz
                rows.append(los[:2] / np.linalg.norm(los))
                rates.append(rate)
                weights.append(1.0 / sigma)
        if len(rows) < _MIN_BURSTS:
            return None
        w = np.asarray(weights)
        velocity, *_ = np.linalg.lstsq(np.asarray(rows) * w[:, None], np.asarray(rates) * w, rcond=None)
        return self._lift(velocity, velocity=True)

    # -- sharp turns -------------------------------------------------------------------

    def _watch_turns(self) -> list[TrackPoint]:
        """Schedules a turn check when the velocity changed sharply; runs it when it is due."""
        track, k = self._track, self._k
        now = self._t(k)
        if self._turn_ns is None:
            if len(self._recent) < _TURN_LAG_STATES + 1:
                return []
            before = self._smoother.calculateEstimateVector(_v(track, k - _TURN_LAG_STATES))
            after = self._smoother.calculateEstimateVector(_v(track, k))
            change = after - before
            if math.sqrt(change @ change) > _TURN_DETECT_M_S:
                self._turn_ns = self._t(k - _TURN_LAG_STATES // 2)
                # the states before the turn as they are now, before the reads after the turn
                # pull on them
                k_before = k - _TURN_LAG_STATES
                self._before_turn = (
                    self._t(k_before),
                    self._position(_p(track, k_before)),
                    before,
                )
            return []
        if now - self._turn_ns < _TURN_SETTLE_S * 1e9:
            return []
        turn_ns, self._turn_ns = self._turn_ns, None
        return self._check_turn(turn_ns)

    def _check_turn(self, turn_ns: int) -> list[TrackPoint]:
        """Re-solves the window around a sharp turn from the current estimate and from a turn
        model -- the track before the turn, then a straight line at the velocity the dwells
        measured after it -- and re-seeds the track from the turn model if the data support it
        clearly better.

        After a sharp turn the incremental solution can settle in a wrong basin of the wrapped
        phase; half a second later the dwells have measured the new velocity well, and the
        turn model starts in the right one.
        """
        window = [iv for iv in self._recent if self._t(iv.k) >= turn_ns - _TURN_BEFORE_S * 1e9]
        if len(window) < 3:
            return []
        track = self._track
        ks = [iv.k for iv in window] + [window[-1].k + 1]
        times = np.array([self._t(k) for k in ks])
        positions = np.array([self._position(_p(track, k)) for k in ks])
        velocities = np.array([self._smoother.calculateEstimateVector(_v(track, k)) for k in ks])
        after = [iv for iv in window if self._t(iv.k) >= turn_ns + _TURN_AVOID_S * 1e9]
        v_post = self._burst_velocity(after, positions[-1]) if after else None
        if v_post is None or np.linalg.norm(v_post) > _MAX_SPEED_M_S:
            return []
        start = (
            positions[0],
            self._marginal(_p(track, ks[0])),
            velocities[0],
            self._marginal(_v(track, ks[0])),
        )
        seeds = [(positions, velocities)]
        t_before, p_before, v_before = self._before_turn
        for shift_s in _TURN_TIME_SHIFTS_S:
            t_turn = turn_ns + shift_s * 1e9
            p_turn = p_before + v_before * (t_turn - t_before) * 1e-9
            late = times > t_turn
            p_seed = p_before + np.outer((times - t_before) * 1e-9, v_before)
            p_seed[late] = p_turn + np.outer((times[late] - t_turn) * 1e-9, v_post)
            v_seed = np.broadcast_to(v_before, velocities.shape).copy()
            v_seed[late] = v_post
            seeds.append((p_seed, v_seed))
        # the current solution, in its own basin: the real segments only
        fine = self._window(track, window)
        x, cost = _optimize(self._window_graph(fine, positions, velocities, start))
        solutions = [(cost, x)]
        coarse = self._window(track, self._coarse(window))
        solved: list = []
        for p_seed, v_seed in seeds[1:]:
            rough, _ = _optimize(self._window_graph(coarse, p_seed, v_seed, start), _COARSE_ITERATIONS)
            cost, _, x = self._solve_window(fine, *coarse.states(rough), start, solved)
            solutions.append((cost, x))
        best = int(np.argmin([c for c, _ in solutions]))
        if best == 0 or solutions[0][0] - solutions[best][0] < _TURN_MARGIN:
            return []
        p_best, v_best = fine.states(solutions[best][1])
        return self._reseed(window, p_best, v_best, start)

    def _reseed(self, window: Sequence[_Interval], positions: NDArray, velocities: NDArray, start) -> list[TrackPoint]:
        """Starts a new track over ``window`` from the given trajectory, tied to the old track at
        the window's first state; its estimates replace the old track's from there on."""
        self._segmenter.reset()
        intervals = []
        for interval in window:
            copy = replace(interval, links=[], new_segments=[])
            self._segmenter.assign(copy)
            intervals.append(copy)
        track = self._track + 1
        batch = self._window_graph(self._window(track, intervals), positions, velocities, start)
        x, _ = _optimize(batch)
        self.reseeds += 1
        return self._start_track(track, intervals, batch, x)

    # -- incremental updates -----------------------------------------------------------

    def _solver(self) -> Any:
        if self._smoother is None:
            o = self.options
            params = gtsam.ISAM2Params()
            # offsets and velocities enter the residuals linearly (up to the wrap): only the
            # positions need relinearising
            thresholds = gtsam.ISAM2ThresholdMap()
            thresholds.insert(("p", np.full(o.state_dim, o.relinearize_threshold)))
            thresholds.insert(("v", np.full(o.state_dim, _LINEAR_THRESHOLD)))
            thresholds.insert(("c", np.full(1, _LINEAR_THRESHOLD)))
            params.setRelinearizeThreshold(thresholds)
            params.relinearizeSkip = o.relinearize_skip
            # the fixed lag removes factors all the time: reuse their slots, or the graph grows
            params.findUnusedFactorSlots = True
            self._smoother = gtsam.ISAM2(params) if o.lag_s is None else gtsam.IncrementalFixedLagSmoother(o.lag_s, params)
        return self._smoother

    def _start_track(
        self, track: int, intervals: Sequence[_Interval], batch: _Batch, solution: NDArray[np.float64]
    ) -> list[TrackPoint]:
        """Puts a solved window into the solver as a new track."""
        self._solver()
        ks = [iv.k for iv in intervals] + [intervals[-1].k + 1]
        stamps = {}
        for k in ks:
            stamps[_p(track, k)] = stamps[_v(track, k)] = self._stamp(self._t(k))
        self._live_segments = {}
        for interval in intervals:
            for sid in np.unique(interval.segment).tolist():
                self._live_segments[sid] = interval.last_read_ns
        for sid, t in self._live_segments.items():
            stamps[_c(sid)] = self._stamp(t)
        tic = time.perf_counter()
        self._retire(self._t(ks[-1]))
        self._update(batch.factor_graph(), batch.window.values(solution), stamps)
        self.update_times_s.append(time.perf_counter() - tic)
        for k in ks:
            self._states.append((track, k))
            self._owner[k] = track
        # a re-seeded window repeats times already held: keep the states in time order
        self._states = deque(sorted(self._states, key=lambda state: state[1]))
        self._track, self._tracking, self._k, self._streak = track, True, ks[-1], 0
        self.tracks += 1
        self._recent = deque()
        for interval in intervals:
            self._remember(interval)
        self._turn_ns = None
        for k in ks:
            self._store_covariance(track, k)
        return [self._point(track, k) for k in ks]

    def _turned_velocity(self, intervals: Sequence[_Interval], p_k: NDArray, v_k: NDArray) -> NDArray:
        """The initial velocity of the state that ends ``intervals[0]``: the constant-velocity
        prediction corrected by the dwell velocities around it (a Kalman update whose prior
        allows a sharp turn; the dwells count the less the farther they are from the state).

        Only an initial value: the factors decide. But the wrapped phase has a basin of a
        quarter wavelength, and after a sharp turn the constant-velocity prediction can lie
        outside it; the dwells' radial velocities are unambiguous and bring it back in.
        """
        a = intervals[0]
        b = intervals[1] if len(intervals) > 1 else _NO_INTERVAL
        if not (a.burst_alpha.size or b.burst_alpha.size):
            return v_k
        # v = v_k + P U' (U P U' + R)^-1 (rate - U v_k), P = _TURN_SIGMA_M_S^2 I
        return _kernels.turned_velocity(
            p_k, self._plane_z, v_k, float(self._t(a.k + 1)), float(self._dt_ns),
            a.burst_xyz, a.burst_rate, a.burst_sigma, a.burst_alpha, float(self._t(a.k)),
            b.burst_xyz, b.burst_rate, b.burst_sigma, b.burst_alpha, float(self._t(b.k)),
            _TURN_SIGMA_M_S, _TURN_RATE_M_S2, _MAX_SPEED_M_S,
        )

    def _extend(self, interval: _Interval, following: _Interval | None = None) -> list[TrackPoint]:
        """Adds the state at the interval's end and the interval's factor: one iSAM2 update."""
        tic = time.perf_counter()
        track, k = self._track, interval.k
        p_k = self._position(_p(track, k))
        v_k = self._smoother.calculateEstimateVector(_v(track, k))
        v_next = self._turned_velocity([interval] if following is None else [interval, following], p_k, v_k)
        p_next = p_k + 0.5 * (v_k + v_next) * self._dt_s
        # a link to a segment that already left the fixed-lag window cannot be added
        interval.links = [
            link for link in interval.links
            if all(sid in self._live_segments or sid in interval.new_segments for sid in link[:2])
        ]
        factor, seg_ids = self._interval_factor(track, interval)
        values = gtsam.Values()
        values.insert(_p(track, k + 1), p_next)
        values.insert(_v(track, k + 1), v_next)
        graph = gtsam.NonlinearFactorGraph()
        graph.add(self._motion_factor(track, k))
        if self._dim == 3:
            graph.add(self._height_prior(_p(track, k + 1)))
        if factor is not None:
            self._initial_offsets(interval, factor, p_k, p_next, values)
            graph.add(factor.custom_factor())
        t_new = self._t(k + 1)
        stamps = {_p(track, k + 1): self._stamp(t_new), _v(track, k + 1): self._stamp(t_new)}

        read_segments = set(interval.segment.tolist())
        for sid in seg_ids:
            if sid in read_segments:
                self._live_segments[sid] = interval.last_read_ns
            stamps[_c(sid)] = self._stamp(self._live_segments.setdefault(sid, t_new))
        self._retire(t_new)
        self._update(graph, values, stamps)
        self._states.append((track, k + 1))
        self._owner[k + 1] = track
        self._k = k + 1
        self._remember(interval)
        self._store_covariance(track, k + 1)
        point = self._point(track, k + 1)
        self.update_times_s.append(time.perf_counter() - tic)
        self._streak = self._streak + 1 if factor is not None and self._misfit(interval, factor) else 0
        self.misfits += self._streak > 0
        if self._streak >= self.options.lost_intervals or not self._inside(k + 1):
            self._lose_track()
            return [point]
        return [point] + self._watch_turns()

    def _remember(self, interval: _Interval) -> None:
        """Keeps the current track's latest intervals, for turn checks."""
        self._recent.append(interval)
        while self._recent and self._t(self._k) - self._t(self._recent[0].k) > _RECENT_S * 1e9:
            self._recent.popleft()

    def _update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, stamps: dict[int, float]) -> None:
        if self.options.lag_s is None:
            self._smoother.update(graph, values)
        else:
            self._smoother.update(graph, values, stamps)

    def _retire(self, t_new_ns: int) -> None:
        """With a fixed lag: keeps the estimates of the states about to leave the window, and
        forgets the segments that leave it."""
        lag = self.options.lag_s
        if lag is None:
            return
        # one interval early: the smoother compares float seconds, and a state exactly at the
        # lag may go either way
        cutoff = t_new_ns - lag * 1e9 + self._dt_ns
        while self._states and self._t(self._states[0][1]) < cutoff:
            track, k = self._states.popleft()
            if self._owner.get(k) == track:
                if self.options.keep_history:
                    self._history[k] = self._point(track, k)
                del self._owner[k]
            elif self._owner.get(k, 0) is None:
                del self._owner[k]
            self._covariances.pop((track, k), None)
        for sid in [sid for sid, t in self._live_segments.items() if t < cutoff]:
            del self._live_segments[sid]

    def _marginal(self, key: int) -> NDArray[np.float64]:
        """Marginal covariance of one variable, from the iSAM2 Bayes tree (the fixed-lag
        smoother's own ``marginalCovariance`` is an order of magnitude slower)."""
        isam = self._smoother if self.options.lag_s is None else self._smoother.getISAM2()
        return np.asarray(isam.marginalCovariance(key))

    def _point(self, track: int, k: int, covariance: bool | None = None) -> TrackPoint:
        """A state's estimate as a point. ``covariance=True`` computes its marginal covariance
        now; ``None`` takes the one stored when the state entered the graph (see
        ``covariance_every_s``); ``False`` none."""
        key = _p(track, k)
        p = self._position(key)
        if covariance is None:
            cov = self._covariances.get((track, k))
        else:
            cov = self._marginal(key) if covariance else None
        sigma = [None] * self._dim if cov is None else [math.sqrt(max(cov[i, i], 0.0)) for i in range(self._dim)]
        point = TrackPoint(t_ns=int(self._t(k)), x=float(p[0]), y=float(p[1]), sigma_x=sigma[0], sigma_y=sigma[1],
                           covariance=None if cov is None else cov[:2, :2])
        if self._dim == 3:
            point.z, point.sigma_z = float(p[2]), sigma[2]
        return point

    def _store_covariance(self, track: int, k: int) -> None:
        """Keeps a new state's covariance: its marginal every ``covariance_every_s``, the last
        one computed in between (the marginal costs more than the rest of an update)."""
        o = self.options
        if not o.compute_covariance:
            return
        t = self._t(k)
        if self._last_covariance is None or t - self._last_covariance[0] >= o.covariance_every_s * 1e9 - 1:
            self._last_covariance = (t, self._marginal(_p(track, k)))
        self._covariances[(track, k)] = self._last_covariance[1]

def _fields(options: TrackerOptions) -> dict[str, Any]:
    return {f.name: getattr(options, f.name) for f in fields(options)}


def _optimize(batch: _Batch, iterations: int = 0) -> tuple[NDArray[np.float64], float]:
    """Levenberg-Marquardt on a window: the solution and its cost.

    GTSAM's ``LevenbergMarquardtOptimizer`` step for step (its default parameters: damping
    ``lambda I`` from ``1e-5``, ten times larger after a failed step and smaller after a
    successful one, a step taken when its model fidelity exceeds ``1e-3``, stopped by its
    convergence test with ``_WINDOW_RELATIVE_TOL``), on dense normal equations in one compiled
    loop (``fg_rfid._kernels.window_lm``): a window has 50-80 scalar variables, where GTSAM's
    sparse elimination and its Python callbacks cost ten times the arithmetic. The variables
    are vector spaces (Point2/3, Vector, double: retracted by addition), GTSAM's factors of a
    window (the motion factors and priors) are linear in them (:func:`_linear_rows`), the
    interval factors are evaluated all at once (:class:`fg_rfid.factors.StackedIntervals`).
    The decisions taken on the cost (the acquisition's hypothesis, a turn check's re-seed) are
    then GTSAM's; ``fg_rfid.dense_lm.solve`` is Marquardt's variant (damping by the diagonal)
    with another stopping rule, which reaches other points within the tolerance.
    """
    window = batch.window
    if window.linear is None:
        window.linear = _linear_rows([f for f in window.factors if not isinstance(f, IntervalFactor)], window,
                                     batch.x0)
    # the priors on the first state: whitened R (x - mean)
    prior_a = np.zeros((sum(f.dim() for f in batch.priors), window.size))
    prior_c = np.empty(prior_a.shape[0])
    at = 0
    for factor in batch.priors:
        r_matrix = factor.noiseModel().R()
        column = window.column[factor.keys()[0]]
        prior_a[at : at + r_matrix.shape[0], column : column + r_matrix.shape[1]] = r_matrix
        prior_c[at : at + r_matrix.shape[0]] = r_matrix @ factor.prior()
        at += r_matrix.shape[0]
    a, c = np.vstack([window.linear[0], prior_a]), np.concatenate([window.linear[1], prior_c])
    rows = window.intervals_stacked
    with single_threaded_blas():
        return _kernels.window_lm(
            batch.x0, a, c, rows.kind, rows.alpha, rows.antenna, rows.plane_sq, rows.kappa, rows.measured,
            rows.sigma, rows.states, rows.offsets, rows.wrap_rad, MIN_RANGE_M, rows.loss, rows.width,
            iterations or _WINDOW_ITERATIONS, _WINDOW_RELATIVE_TOL, _LM_ABSOLUTE_TOL, _LM_LAMBDA_INITIAL,
            _LM_LAMBDA_FACTOR, _LM_LAMBDA_MAX, _LM_MIN_FIDELITY,
        )


def _linear_rows(factors: Sequence[gtsam.NonlinearFactor], window: _Window, x: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """GTSAM factors linear in a window's states (its motion factors and height priors) as
    whitened rows ``(A, c)``, linearised by GTSAM at ``x``: their residual at any ``x'`` is
    ``A x' - c``."""
    graph = gtsam.NonlinearFactorGraph()
    for factor in factors:
        graph.add(factor)
    values = gtsam.Values()
    ordering = gtsam.Ordering()
    columns = []
    graph_keys = graph.keys()  # held: iterating the temporary KeySet crashes
    for key in sorted(list(graph_keys)):
        c = window.column[key]
        values.insert(key, x[c : c + window.dim])
        ordering.push_back(key)
        columns.extend(range(c, c + window.dim))
    a, b = graph.linearize(values).jacobian(ordering)
    full = np.zeros((a.shape[0], window.size))
    full[:, columns] = a
    # a JacobianFactor (A, b) at x: the residual A (x' - x) - b
    return full, full @ x + b


# Constants of the method (not options: they follow from the reader and the physics).

#: Update times kept (about three hours at 10 Hz: a day-long stream stays flat).
_UPDATE_TIMES_KEPT = 100_000

#: Bits of a state key's index holding the interval number; the rest hold the track.
_TRACK_SHIFT = 32
#: Reads of one antenna closer than this in time belong to one reader dwell.
_BURST_GAP_S = 0.015
#: Shortest dwell, and fewest reads, whose phase slope is a radial velocity measurement.
_MIN_BURST_S = 0.008
_MIN_BURST_READS = 2
#: Inflation of the radial velocities' standard deviation (their reads are phase residuals too).
_BURST_INFLATION = 1.5
#: An interval misfits its track when more than half of its phase residuals (it needs at least
#: ``_MISFIT_MIN_READS``) are beyond this many standard deviations after the update.
_MISFIT_SIGMAS = 3.0
_MISFIT_MIN_READS = 4
#: States withdrawn at least when a track is lost.
_WITHDRAW_STATES = 5
#: A track whose estimate leaves the area by more than this is lost.
_LOST_MARGIN_M = 1.0
#: Prior spread of the velocity change within an interval when initialising a new state from the
#: dwell velocities: a walking person's sharp turn.
_TURN_SIGMA_M_S = 1.0
#: Turn checks: a velocity change of more than ``_TURN_DETECT_M_S`` over ``_TURN_LAG_STATES``
#: states is a sharp turn; it is checked ``_TURN_SETTLE_S`` later over a window from
#: ``_TURN_BEFORE_S`` before it, with the turn model's turn at these shifts of the detected
#: time and its velocity measured from ``_TURN_AVOID_S`` after it.
_TURN_DETECT_M_S = 0.5
_TURN_LAG_STATES = 2
_TURN_SETTLE_S = 0.8
_TURN_BEFORE_S = 0.4
_TURN_AVOID_S = 0.15
_TURN_TIME_SHIFTS_S = (-0.15, -0.05, 0.05, 0.15)
#: Cost lead (0.5 chi^2 units) the turn model needs to re-seed: both solutions are optima of
#: the same window's graph, so the better one is the data's choice once it is not noise.
_TURN_MARGIN = 3.0
#: The current track's intervals kept for turn checks.
_RECENT_S = 2.0
#: How fast a dwell's radial velocity loses its relevance for the state's velocity with its
#: distance in time from the state (a walking person's acceleration), m/s^2.
_TURN_RATE_M_S2 = 5.0
#: Relinearisation threshold of the variables that enter linearly.
_LINEAR_THRESHOLD = 0.5
#: Segments of the coarse acquisition pass: about one reader dwell on an antenna.
_COARSE_SEGMENT_S = 0.1
#: Segment ids of the coarse pass, apart from the real ones.
_COARSE_IDS = 1 << 40
#: Rough window solutions closer than this (m, m/s) are one start for the fine solution: the
#: seeds of a turn check mostly reach the same coarse optimum, to its solver's precision.
_SAME_START = 1e-5
#: A seed must reproduce the distance differences it was made from this well.
_SEED_DD_TOLERANCE_M = 0.01
#: Aligned samples, and dwells, an acquisition needs.
_MIN_ALIGNED = 5
_MIN_BURSTS = 4
#: Seeds and initial velocities faster than this are not a walking person.
_MAX_SPEED_M_S = 2.0
#: Priors on a track's first state (weak: the reads decide).
_START_SIGMA_M = 5.0
_START_SIGMA_M_S = 2.0
#: GTSAM's LevenbergMarquardtParams defaults (see ``_optimize``).
_LM_LAMBDA_INITIAL = 1e-5
_LM_LAMBDA_FACTOR = 10.0
_LM_LAMBDA_MAX = 1e5
_LM_MIN_FIDELITY = 1e-3
_LM_ABSOLUTE_TOL = 1e-5
#: Levenberg-Marquardt iterations of a window's batch solution.
_WINDOW_ITERATIONS = 10
#: ... and of the coarse pass before it, which only has to reach the fine pass's basin.
_COARSE_ITERATIONS = 5
_WINDOW_RELATIVE_TOL = 1e-3


def prepare_recording(recording: Any, epc: str | None, model: Any) -> tuple[Any, str, HyperbolaSeeder]:
    """The opened fixed-mode recording, the resolved EPC and the hyperbola map to seed with.

    ``model`` is resolved as ``fg-rfid track`` does (``fg_rfid.fixed.track.resolve_model``):
    ``None`` is the cached network of the recording's geometry (trained first when there is
    none), a path is loaded; anything with ``predict_distance_differences`` (a loaded network,
    :class:`ExactHyperbolaSolver`) is used as it is.

    Raises:
        RecordingError: not a fixed-mode recording, or the EPC is never read.
    """
    from fg_rfid.fixed.track import recording_geometry, resolve_model
    from fg_rfid.recording import open_recording

    rec = open_recording(recording) if isinstance(recording, (str, Path)) else recording
    rec.require_mode("fixed")
    chosen = rec.resolve_epc(epc)
    if model is None or isinstance(model, (str, Path)):
        model = resolve_model(model, recording_geometry(rec))
    return rec, chosen, model


def track_factor_graph(
    recording: Any, epc: str | None = None, model: Any = None, **options: Any
) -> TrackResult:
    """Tracks a tag of a fixed-mode recording with the factor graph: the offline solution.

    The reads are streamed through :class:`FactorGraphTracker`; the result is every state's
    smoothed estimate (with ``lag_s``, as it left the fixed-lag window, i.e. smoothed with
    ``lag_s`` of later reads; with ``lag_s=None``, given all reads).

    Args:
        recording: a ``Recording`` or the path of one.
        epc: the tag; ``None`` takes the setup's ``target_epc`` or the only EPC read.
        model: the hyperbola map for the acquisition seeds: ``None`` (the cached network of the
            geometry), a network file, a loaded ``HyperbolaModel``, or ``ExactHyperbolaSolver``.
        **options: fields of :class:`TrackerOptions`.

    Returns:
        One position per state (``state_rate_hz``) of every track, in the antennas' world frame,
        with 1-sigma uncertainties; ``runtime_s`` is the tracking time without file reading.

    Raises:
        RecordingError: not a fixed-mode recording, or the EPC is never read.
        EstimationError: a bad option, or reads that never support a track.
    """
    opts = TrackerOptions.from_keywords(options)
    rec, chosen, seeder = prepare_recording(recording, epc, model)
    chunks = list(rec.read_chunks())
    tic = time.perf_counter()
    tracker = FactorGraphTracker(rec.setup, chosen, model=seeder, options=opts)
    for chunk in chunks:
        tracker.push(chunk)
    tracker.flush()
    positions = tracker.smoothed()
    runtime = time.perf_counter() - tic
    if not positions:
        raise EstimationError(
            f"{rec.path}: the reads of EPC {chosen} never supported a track: too few reads per antenna, "
            "or no position in the area explains their phase differences"
        )
    return TrackResult(method=METHOD, epc=chosen, runtime_s=runtime, positions=positions)
