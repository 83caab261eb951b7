"""Custom factors of fg_rfid: pure residual functions with their Jacobians, and their wrappers
for GTSAM and for the dense solver (``fg_rfid.dense_lm``).

One module per family:

- :mod:`~fg_rfid.factors.static_phase`: a static tag's phase from known antenna positions.
- :mod:`~fg_rfid.factors.gauss_markov`: a Gauss-Markov prior on a chain of scalar states.
- :mod:`~fg_rfid.factors.arc_phase`: a handheld SCAN's, TURN's or MOVE's reads on an arc.
- :mod:`~fg_rfid.factors.arc_priors`: the handheld graph's range, bounds and RSSI priors.
- :mod:`~fg_rfid.factors.interval`: a moving tag's reads between two states (fixed antennas).
- :mod:`~fg_rfid.factors.interval_rows`: every row of such an interval as one factor.
- :mod:`~fg_rfid.factors.robust`: robust losses applied to each residual of a vector factor.

Conventions (written once, for every factor here):

- A residual function is pure: ``residual(x_1, ..., x_K, data) -> (r, [J_1, ..., J_K])`` with
  ``r`` of shape ``(m,)`` and ``J_k = d r / d x_k`` of shape ``(m, dim_k)``, always 2-D, even
  when ``dim_k`` is 1. ``m`` is the number of measurements the factor batches: GTSAM calls a
  Python factor once per linearisation, so one factor holds many reads and returns them as one
  vector (see the note on speed below).
- Variables: a tag position is a ``gtsam.Point2`` or ``gtsam.Point3`` (plain vectors: the
  tangent space is the ambient one, so ``J`` is the ordinary derivative); every scalar (a phase
  offset, a multipath phase state) is a ``double`` in ``gtsam.Values`` (``insert(key, 0.5)``,
  ``atDouble(key)``), of dimension 1.
- A residual is ``measured - predicted``. Phase residuals are wrapped into ``[-pi, pi)``
  (:func:`fg_rfid.signal.wrap_to_pi`), so reads never need unwrapping; wrapping adds a
  multiple of ``2 pi`` that is locally constant, so its Jacobian is the unwrapped one, and it
  is exact everywhere except on the seam at ``+-pi``, where a robust noise model keeps the
  jump harmless.
- The phase model is the one of the contract, docs/contract.md section 1 (round trip).

Speed: a ``gtsam.CustomFactor`` calls back into Python, and each call costs tens of
microseconds whatever its size, so residuals are vectorised over a batch of reads (a few
hundred factors per problem, not one per read). Every callback fills each ``H[i]`` it is given
with a 2-D ``(m, dim_i)`` array and returns a 1-D array: anything else crashes GTSAM.
"""

from fg_rfid._lazy import lazy_exports

#: Where each public name lives; a submodule is imported when one of its names is first used
#: (``fg_rfid._lazy``: a command loads only what it needs).
_EXPORTS = {
    "arc_phase": (
        "ArcPhase", "ArcPhaseJacobians", "ArcReads", "arc_device_positions", "arc_phase_factor",
        "arc_phase_residual",
    ),
    "arc_priors": (
        "BACKSCATTER_DB_PER_DECADE", "Bounds", "LogRangePrior", "RssiRange", "bounds_residual",
        "log_range_residual", "rssi_range_residual",
    ),
    "gauss_markov": ("gauss_markov_residual", "gauss_markov_sigmas", "make_gauss_markov_factor"),
    "interval": ("interval_phase_residual", "pair_link_residual", "radial_velocity_residual"),
    "interval_rows": ("IntervalFactor", "IntervalRows", "StackedIntervals", "interval_rows_residual"),
    "robust": ("LOSS_CODES", "loss_code", "robust_whiten"),
    "static_phase": (
        "MIN_RANGE_M", "PhaseReads", "cell_phase_residual", "make_phase_factor", "phase_residual",
    ),
}

__all__ = sorted([name for names in _EXPORTS.values() for name in names])
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
