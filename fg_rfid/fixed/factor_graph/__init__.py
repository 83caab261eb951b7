"""Fixed-antenna factor-graph tracker: every read's phase, a constant-velocity track, iSAM2.

The published pipeline (``fg_rfid.fixed.nn_kf``, [P2]) interpolates, differences, averages and
filters the phase before a network maps it to positions. Here the phase of every read enters a
factor graph as it is; the network seeds it.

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
Runs
    The reads of one antenna on one carrier frequency, split where the antenna misses the tag
    for more than ``run_gap_s`` and after ``max_run_s``. Every run ``s`` has an unknown
    constant phase offset ``c_s`` (its antenna's offset plus a whole number of wraps).
Phase residuals (``fg_rfid.factors.interval_phase_residual``)
    ``wrap(phi - 4 pi d / lambda - c_s)`` for every read ([P2] eq. 1 and 3), wrapped, so no read
    is ever unwrapped; Huber (or Cauchy) per read against multipath. Within a run they carry
    the change of phase over time: the tag's displacement, to a fraction of a millimetre per
    read, from both stations.
Dwell velocities (``fg_rfid.factors.radial_velocity_residual``)
    The reader dwells some tens of milliseconds on one antenna; within a dwell the phase
    unwraps safely and its slope is the radial velocity: unambiguous where the phase from one
    dwell to the next (100-150 ms later) is not, which is what sharp turns need.
Pair links (``fg_rfid.factors.pair_link_residual``)
    For two overlapping runs of the antennas ``a``, ``b`` of a pair on one carrier,
    ``wrap(o_a - o_b - (c_a - c_b))``: the calibrated offset difference, known modulo the wrap,
    which makes the pair's phase difference a hyperbola ([P2] eq. 9-10). ``o`` comes from the
    reads of the setup's ``reference_tags`` (circular mean of ``phi - 4 pi d / lambda``, per
    antenna and carrier, as they arrive), else zero (calibrated).

Sparse reads (``runs.ReadPattern``, ``options.COHERENT_SHARE``)
    A reader shared by a dozen visitors reads each tag about once every third dwell (3 reads
    per antenna per second, 0.2-0.5 s apart): the phase of one antenna moves by several wraps
    between its reads (12 rad in 0.33 s at 1 m/s), more than the motion model can count, and
    no dwell holds two reads to measure a radial velocity. The tracker measures this from the
    reads (the share of reads that follow their antenna's previous read within a dwell) and
    then cuts a run at every gap beyond a dwell; a run is linked to the partner antenna's run
    read at most ``COUPLE_S`` before, once (no chain of links ties an antenna's reads across
    a gap): each such couple is the pair's phase difference ([P2] eq. 5), carried by the
    motion model between its two reads, and the motion model (``sparse_accel_psd``) carries
    the track between couples. Acquisition then seeds from the couples
    (``seeding.couple_hypotheses``: straight tracks on a grid of the area), which need no
    alignment and no two reads per antenna in any window.
Several readers
    The setup may hold the pairs of several readers (installation-wide antenna ids); a tag is
    read by the pairs of the fields it is in. Every read enters the graph through its own
    antenna; the seeds come from the aligned pairs when every pair of the setup reads the tag
    (the hyperbola map is made for that set of pairs), else from the couples of the pairs
    that read it, with their exact geometry.

All residuals of one interval (its reads, dwells and the links its new runs bring) form one
vector-valued factor (``fg_rfid.factors.IntervalFactor`` on the interval's ``IntervalRows``,
prepared once; a ``gtsam.CustomFactor`` for iSAM2): one Python call per interval and
linearisation.

The wrapped phase gives the likelihood a basin of about a quarter wavelength (of range, for
each antenna) around the truth, and local minima beyond; the rest of the tracker is about
staying in that basin:

Acquisition (a track's first ``acquisition_s``)
    The window's reads are aligned and differenced per pair (``fg_rfid.fixed.pairs``, the
    published front end), every whole-wrap reading of the pairs' differences ([P2]'s "possible
    trajectories", the sign and 2 pi ambiguities) is mapped to a position by the hyperbola
    network (or :class:`ExactHyperbolaSolver`), readings that leave the area or that no
    position explains are dropped, and each remaining hypothesis, with the dwells' velocity,
    is solved as a batch graph over the window: first with runs of one dwell (a wide basin
    around the hyperbolas), then with the real runs. The data decide: the hypothesis with the
    lowest cost is taken once its lead is ``decision_margin`` or the window has reached
    ``max_acquisition_s``.
Tracking
    The window seeds the incremental solver: GTSAM's ``IncrementalFixedLagSmoother`` over
    iSAM2 (``backend="isam2"``, the default; ``lag_s=None``: a plain ``ISAM2`` keeping
    everything), or the native fixed-lag window of :mod:`.sliding` (``backend="native"``:
    one Gauss-Newton step per update over the last ``lag_s``, the compiled interval rows, no
    Python callbacks, the leaving states marginalised). Each new
    state enters with one update, one interval after its reads (a look-ahead of
    ``1 / state_rate_hz``), initialised by the constant-velocity prediction corrected by the
    dwell velocities around it.
Sharp turns
    When the velocity changes sharply, the window around the turn is solved again after
    ``TURN_SETTLE_S``, from the current estimate and from a turn model (the track before the
    turn, then a straight line at the velocity the dwells measured after it, for several turn
    times); if the turn model fits clearly better, the track is re-seeded from it.
Lost tracks
    ``lost_intervals`` intervals in a row whose reads misfit the updated track, or an estimate
    outside the area, end the track: its misfit states are withdrawn and the next reads
    re-acquire. So does ``track_gap_s`` without reads.

The collaborators, each in its module: :mod:`.options` (the options and the method's
constants), :mod:`.intervals` (time base, intervals, dwells), :mod:`.runs` (channel runs and
pair links), :mod:`.calibration` (reference-tag offsets), :mod:`.track_factors` (keys and
factors), :mod:`.windows` (batch windows and their solver), :mod:`.seeding` (hyperbola and
dwell seeds), :mod:`.acquisition`, :mod:`.turns`, :mod:`.sliding` (the native fixed-lag
window), :mod:`.smoother` (the solver and its bookkeeping), :mod:`.residual_scale` (the reported
covariance: the marginal made honest by the residuals, against multipath), :mod:`.tracker` (the streaming tracker) and :mod:`.offline` (a recording's
smoothed track). Where the
time goes: ``comparisons/results/fixed_fg/README.md``.
"""

from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.fixed.factor_graph.offline import METHOD, track_factor_graph, tracker_over
from fg_rfid.fixed.factor_graph.options import TrackerOptions, tracker_options
from fg_rfid.fixed.factor_graph.seeding import ExactHyperbolaSolver
from fg_rfid.fixed.factor_graph.tracker import FactorGraphTracker

__all__ = [
    "METHOD",
    "ExactHyperbolaSolver",
    "FactorGraphTracker",
    "PhaseOffsetCalibration",
    "TrackerOptions",
    "track_factor_graph",
    "tracker_over",
    "tracker_options",
]
