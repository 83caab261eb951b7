"""Handheld factor graph: GTSAM smoothing over every SCAN, TURN and MOVE of a session.

The published particle filter (``fg_rfid.handheld.particle_filter``, [P1] section II-E) keeps
only the last SCAN's cost in its weights and a fixed jitter for everything it does not model.
Here every read of the session is a measurement of one joint problem, solved after each SCAN
(the estimate the device shows) and smoothed at the end.

The variables are the target, the user's poses, every SCAN's arc radius, one nuisance vector
per segment (the runs' phase offsets, the hand's wobble, the IMU's slow heading error) and the
RSSI level at 1 m. One SCAN barely observes a far target's distance, so a bank of range
hypotheses spans it, each solved on its own and weighted by its evidence; old factors are
summarised by their marginal once the bank has settled, so an update costs the same however
long the walk.

Modules, each one collaborator of :class:`HandheldGraph`:

- ``options``: :class:`HandheldGraphOptions`, the noise model and solver settings;
- ``variables``: the keys and the records of poses and SCANs;
- ``imu``: the smoothed IMU yaw (:class:`YawTrack`) and its slow wander;
- ``spline``: the cubic B-spline of the wobble and of the heading error;
- ``reads``: a segment's reads with device rotations and spline bases;
- ``unwrap``: a segment's phase unwrapped around the hypotheses' predictions, split into runs;
- ``graph``: the shared factors and what each segment adds to them;
- ``hypotheses``: the hypothesis bank, initial values, evidence weights, pruning and merging;
- ``smoother``: solving each hypothesis on its window, marginalisation, the final smoothing;
- ``uncertainty``: the per-SCAN covariance, the measurements' information taken from their
  residuals (a robust sandwich);
- ``readout``: the mixture's per-SCAN estimate and smoothed target with their covariances;
- ``handheld_graph``: :class:`HandheldGraph`, :func:`run_session`, :func:`locate_factor_graph`.

Conventions: docs/conventions.md (bearing counter-clockwise positive, a target to the left
positive); the Pose2 tangent-space convention of the Jacobians is written once in
``fg_rfid.factors``.
"""

from fg_rfid.handheld.factor_graph.handheld_graph import HandheldGraph, graph_options, locate_factor_graph, run_session
from fg_rfid.handheld.factor_graph.options import HandheldGraphOptions

__all__ = ["HandheldGraph", "HandheldGraphOptions", "graph_options", "locate_factor_graph", "run_session"]
