"""The tracker's options (what a user may tune) and the method's constants (what follows from
the reader and the physics, each with the reason for its value)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fg_rfid.errors import EstimationError
from fg_rfid.options import with_overrides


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
        accel_psd: power spectral density of the white-noise acceleration, m^2 / s^3, while
            the reader dwells hold several reads of the tag (their radial velocities see a
            sharp turn, so the motion prior may allow one).
        sparse_accel_psd: the same when the reads are sparse (``COHERENT_SHARE``): only the
            pairs' couples, a few a second, hold the track, and a prior loose enough for a
            sharp turn lets it drift between them into the hyperbolas' aliases; a walking
            visitor's velocity changes little within a second.
        lost_intervals: this many consecutive intervals misfitting the updated track lose it;
            it is then re-acquired.
        run_gap_s: an antenna that misses the tag this long starts a new run of its channel.
        max_run_s: longest run; bounds how long one offset is trusted.
        track_gap_s: this long without reads ends the track; the next reads re-acquire.
        acquisition_s: reads gathered before the first hypotheses are tried.
        max_acquisition_s: longest acquisition window; then the best hypothesis is taken.
        decision_margin: cost lead (0.5 chi^2 units) the best acquisition hypothesis needs
            to be taken before ``max_acquisition_s``.
        area_margin_m: how far outside the setup's area a seed may lie.
        backend: the incremental solver: ``isam2`` (GTSAM's ``IncrementalFixedLagSmoother``
            over iSAM2, the interval factors as Python callbacks) or ``native`` (a fixed-lag
            window solved in compiled loops, the states that leave it marginalised,
            :mod:`.sliding`): about twice as fast on the realistic recordings
            (``comparisons/results/speed``), and on the stress matrix's fixed cells base,
            ideal, dwell 5 / 50 ms and pair dropouts as accurate or more (report seeds
            1001-1002: 0.241 / 0.020 / 0.183 / 0.788 / 0.215 m against 0.318 / 0.026 / 0.273 /
            0.821 / 0.278 m); less on two of the speed recordings (human-1003: 0.28 m against
            0.23 m, the 10-minute one: 0.85 m against 0.67 m, both solvers there in a biased
            mode of the reads), so not the default yet.
        lag_s: fixed-lag smoothing window; ``None`` keeps every state (full iSAM2, whatever
            the backend). A shorter lag is cheaper but smooths less: at 3 s the mean error on
            the tuning seeds grows by a fifth to a third where the track is good.
        relinearize_threshold: iSAM2 relinearises a position that moved by more than this (m);
            offsets and velocities, which enter linearly, only after ``LINEAR_THRESHOLD``.
        relinearize_skip: iSAM2 checks for relinearisation every this many updates.
        compute_covariance: give every estimate a covariance.
        covariance_every_s: how often a new state's marginal covariance is computed; the
            states in between carry the last one (``estimate()`` always computes it).
        scale_covariance: report the marginal scaled by the long-run variance of the
            window's whitened residuals (:mod:`.residual_scale`: multipath makes the reads'
            errors larger than ``phase_sigma_rad`` and correlated over seconds); off: the
            marginal of the model as it is.
        keep_history: keep every state's estimate for :meth:`FactorGraphTracker.smoothed`
            (turn off for endless streams; the estimates are still returned by ``push``).
        final_iterations: extra iSAM2 iterations at the end of an offline run.
        state_dim: 2 (positions in the tag's plane, Point2) or 3 (Point3: the height is
            estimated too, see the package's docstring).
        height_sigma_m: with ``state_dim=3``, standard deviation of the tag's height about the
            plane ``tag_height_m`` (a prior on every state).
    """

    state_rate_hz: float = 10.0
    phase_sigma_rad: float = 0.15
    robust: str = "huber"
    robust_threshold: float = 2.5
    link_sigma_rad: float = 0.03
    accel_psd: float = 1.0
    sparse_accel_psd: float = 0.25
    lost_intervals: int = 10
    run_gap_s: float = 0.5
    max_run_s: float = 5.0
    track_gap_s: float = 2.0
    acquisition_s: float = 1.0
    max_acquisition_s: float = 3.0
    decision_margin: float = 15.0
    area_margin_m: float = 0.3
    backend: str = "isam2"
    lag_s: float | None = 10.0
    relinearize_threshold: float = 0.05
    relinearize_skip: int = 1
    compute_covariance: bool = True
    covariance_every_s: float = 0.5
    scale_covariance: bool = True
    keep_history: bool = True
    final_iterations: int = 3
    state_dim: int = 2
    height_sigma_m: float = 0.5

    def __post_init__(self) -> None:
        if self.robust not in ("huber", "cauchy", "gaussian"):
            raise EstimationError(f"robust must be huber, cauchy or gaussian, not {self.robust!r}")
        if self.backend not in ("native", "isam2"):
            raise EstimationError(f"backend must be native or isam2, not {self.backend!r}")
        if self.state_dim not in (2, 3):
            raise EstimationError(f"state_dim must be 2 or 3, not {self.state_dim!r}")
        positive = ("state_rate_hz", "phase_sigma_rad", "link_sigma_rad", "accel_psd", "sparse_accel_psd",
                    "run_gap_s", "max_run_s", "track_gap_s", "acquisition_s", "max_acquisition_s",
                    "robust_threshold", "height_sigma_m")
        for name in positive:
            if not getattr(self, name) > 0:
                raise EstimationError(f"option {name} must be positive, not {getattr(self, name)!r}")
        if self.lag_s is not None and self.lag_s < 2.0 * self.max_run_s:
            raise EstimationError(
                f"lag_s ({self.lag_s:g} s) must be at least twice max_run_s ({self.max_run_s:g} s), "
                "so that runs leave the window after the states they link"
            )


def tracker_options(options: TrackerOptions | None = None, **overrides: Any) -> TrackerOptions:
    """``options`` (default: the defaults) with fields replaced by keyword.

    Raises:
        EstimationError: an unknown name or a value out of range.
    """
    return with_overrides(TrackerOptions, options, overrides, "factor-graph", EstimationError)


# Constants of the method (not options: they follow from the reader and the physics).

#: Update times kept (about three hours at 10 Hz: a day-long stream stays flat).
UPDATE_TIMES_KEPT = 100_000
#: Bits of a state key's index holding the interval number; the rest hold the track.
TRACK_SHIFT = 32

#: Reads of one antenna closer than this in time belong to one reader dwell.
DWELL_GAP_S = 0.015
#: Shortest dwell, and fewest reads, whose phase slope is a radial velocity measurement.
MIN_DWELL_S = 0.008
MIN_DWELL_READS = 2
#: Inflation of the radial velocities' standard deviation (their reads are phase residuals too).
DWELL_INFLATION = 1.5

#: An interval misfits its track when more than half of its phase residuals (it needs at least
#: ``MISFIT_MIN_READS``) are beyond this many standard deviations after the update.
MISFIT_SIGMAS = 3.0
MISFIT_MIN_READS = 4
#: States withdrawn at least when a track is lost: a track runs off before its reads misfit.
WITHDRAW_STATES = 5
#: A track lost this soon after it started was acquired on a wrong hypothesis: all its states
#: are withdrawn (it never fit the tag; the smoother keeps moving them after the loss).
SHORT_TRACK_S = 3.0
#: A track whose estimate leaves the area by more than this is lost.
LOST_MARGIN_M = 1.0

#: Prior spread of the velocity change within an interval when initialising a new state from the
#: dwell velocities: a walking person's sharp turn.
TURN_SIGMA_M_S = 1.0
#: How fast a dwell's radial velocity loses its relevance for the state's velocity with its
#: distance in time from the state (a walking person's acceleration), m/s^2.
TURN_RATE_M_S2 = 5.0
#: Turn checks: a velocity change of more than ``TURN_DETECT_M_S`` over ``TURN_LAG_STATES``
#: states is a sharp turn; it is checked ``TURN_SETTLE_S`` later (when the dwells have measured
#: the new velocity) over a window from ``TURN_BEFORE_S`` before it, with the turn model's turn
#: at these shifts of the detected time and its velocity measured from ``TURN_AVOID_S`` after it.
TURN_DETECT_M_S = 0.5
TURN_LAG_STATES = 2
TURN_SETTLE_S = 0.8
TURN_BEFORE_S = 0.4
TURN_AVOID_S = 0.15
TURN_TIME_SHIFTS_S = (-0.15, -0.05, 0.05, 0.15)
#: Cost lead (0.5 chi^2 units) the turn model needs to re-seed: both solutions are optima of
#: the same window's graph, so the better one is the data's choice once it is not noise.
TURN_MARGIN = 3.0
#: The current track's intervals kept for turn checks (longer than any turn check's window).
RECENT_S = 2.0

#: Sparse reads. Consecutive reads of one antenna this close see a walking tag (up to 1.5 m/s)
#: move by less than a quarter wavelength of range, so their phases unwrap against each other
#: without a motion model: a read that follows its antenna's previous read this closely is a
#: coherent read.
COHERENT_GAP_S = 0.06
#: Reads whose share of coherent reads, measured over about this many latest reads, is at
#: least ``COHERENT_SHARE`` come from dwells with several reads (a reader that reads the tag
#: often): a run may then bridge ``run_gap_s``, since the dwells' radial velocities predict the
#: phase across the gaps. Below it (a tag sharing the reader with many others: about one read
#: per dwell, 0.2-0.5 s between an antenna's reads) the phase between two reads of an antenna
#: has moved by several wraps that the motion model cannot count (1 m/s walks 12 rad of phase
#: in 0.33 s; the model's velocity is known to a few tenths of a m/s), so a run ends at the
#: first gap beyond ``COHERENT_GAP_S``, and what the reads say is the pairs' phase differences.
COHERENT_SHARE = 0.5
PATTERN_READS = 60
#: With sparse reads, a run of one antenna of a pair is linked to the partner's run when the
#: partner was read at most this long before (about one reader cycle of four 50 ms dwells): a
#: pair difference from two reads that far apart in time is carried by the motion model between
#: them (its velocity error of about 0.1 m/s moves the difference by a quarter radian). Each run
#: takes part in one link, so that no chain of links ties an antenna's reads across a gap the
#: phase cannot bridge.
COUPLE_S = 0.2

#: Seeds from pair couples (``seeding.couple_hypotheses``): straight tracks through a grid of
#: this spacing (the pairs' differences vary over metres across the area, so their misfit is
#: smooth on it), at velocities on a grid of this spacing (a velocity error of half a step
#: moves a couple's difference by at most ``COUPLE_S`` * 0.1 m/s, a quarter radian of phase),
#: from at most ``MAX_COUPLES`` couples; at least ``MIN_COUPLES`` from at least two pairs
#: (four unknowns, each pair's differences a family of hyperbolas), at walking speeds up to
#: ``SEED_MAX_SPEED_M_S``; at most ``MAX_SEEDS`` seeds, at least ``SEED_SEPARATION_M`` apart.
SEED_GRID_M = 0.2
SEED_VELOCITY_STEP_M_S = 0.25
MAX_COUPLES = 32
MIN_COUPLES = 6
SEED_MAX_SPEED_M_S = 1.5
MAX_SEEDS = 6
SEED_SEPARATION_M = 0.5

#: Relinearisation threshold of the variables that enter linearly (offsets, velocities).
LINEAR_THRESHOLD = 0.5

#: Runs of the coarse acquisition pass: about one reader dwell on an antenna (a wide basin).
COARSE_RUN_S = 0.1
#: Run ids of the coarse pass, apart from the real ones.
COARSE_IDS = 1 << 40
#: Rough window solutions closer than this (m, m/s) are one start for the fine solution: the
#: seeds of a turn check mostly reach the same coarse optimum, to its solver's precision.
SAME_START = 1e-5
#: A seed must reproduce the distance differences it was made from this well.
SEED_DD_TOLERANCE_M = 0.01
#: Aligned samples, and dwells, an acquisition needs to say anything about position and velocity.
MIN_ALIGNED = 5
MIN_DWELLS = 4
#: Seeds and initial velocities faster than this are not a walking person.
MAX_SPEED_M_S = 2.0
#: Priors on a track's first state (weak: the reads decide).
START_SIGMA_M = 5.0
START_SIGMA_M_S = 2.0

#: GTSAM's LevenbergMarquardtParams defaults (the window solver takes GTSAM's steps).
LM_LAMBDA_INITIAL = 1e-5
LM_LAMBDA_FACTOR = 10.0
LM_LAMBDA_MAX = 1e5
LM_MIN_FIDELITY = 1e-3
LM_ABSOLUTE_TOL = 1e-5
#: Levenberg-Marquardt iterations of a window's batch solution (it starts near its optimum).
WINDOW_ITERATIONS = 10
#: ... and of the coarse pass before it, which only has to reach the fine pass's basin.
COARSE_ITERATIONS = 5
#: GTSAM's relative error tolerance for a window's solution.
WINDOW_RELATIVE_TOL = 1e-3
