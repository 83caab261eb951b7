"""The incremental solver (the native fixed-lag window of :mod:`.sliding`, or iSAM2 and GTSAM's
fixed-lag smoother over it) and its bookkeeping: the states it holds and which track reports
each, the estimates of the states that left the window, the live runs' timestamps and the
reported covariances: the marginals scaled by what the window's residuals show
(:mod:`.residual_scale`)."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from fg_rfid.estimate import TrackPoint
from fg_rfid.factors import IntervalFactor
from fg_rfid.fixed.factor_graph.intervals import StateClock
from fg_rfid.fixed.factor_graph.options import LINEAR_THRESHOLD, TrackerOptions
from fg_rfid.fixed.factor_graph.residual_scale import ResidualScale
from fg_rfid.fixed.factor_graph.sliding import IndeterminateSystem, SlidingWindow
from fg_rfid.fixed.factor_graph.track_factors import position_key
from fg_rfid.geometry import Area, Geometry


class Smoother:
    """The solver of the running track and the states it holds.

    Args:
        clock: the states' times.
        dim: the states' dimension (2 or 3).
        options: ``backend``, ``lag_s``, the relinearisation, covariance and history settings.
        geometry: the antennas and pairs (the geometry of the pairs' biases, :mod:`.residual_scale`).
        reference_tags: how many reference tags calibrate the offsets (their biases, ditto).
    """

    def __init__(self, clock: StateClock, dim: int, options: TrackerOptions, geometry: Geometry,
                 reference_tags: int = 0):
        self.clock = clock
        self.dim = dim
        self.options = options
        self._solver: Any = None
        self._states: deque[tuple[int, int]] = deque()  # (track, k) the solver holds, oldest first
        self._owner: dict[int, int | None] = {}  # k -> track reporting it (None: withdrawn)
        self._history: dict[int, TrackPoint] = {}  # estimates of states that left the solver
        #: (track, k) -> a lost track's state as it was at the loss, and the area it must stay in
        self._at_loss: dict[tuple[int, int], TrackPoint] = {}
        self._bounds: tuple[Area, float] | None = None
        self._covariances: dict[tuple[int, int], NDArray[np.float64]] = {}  # reported, of the states held
        self._last_covariance: tuple[int, NDArray[np.float64]] | None = None  # (t_ns, covariance)
        #: (track, k) -> what the residuals add to the state's marginal: its scale and the
        #: pairs' bias covariance (:meth:`ResidualScale.honesty`), as when it was reported
        self._honesty: dict[tuple[int, int], tuple[float, NDArray[np.float64]]] = {}
        self._last_honesty: tuple[float, NDArray[np.float64]] | None = None
        self._residuals = ResidualScale(clock, options.lag_s, geometry, float(geometry.tag_height_m), dim,
                                        reference_tags)
        #: Run -> its latest read (the current track's runs the solver holds): the offsets'
        #: timestamps, by which the fixed lag lets them go.
        self.live_runs: dict[int, int] = {}

    @property
    def native(self) -> bool:
        """Whether the solver is the native fixed-lag window (else GTSAM's)."""
        return self.options.backend == "native" and self.options.lag_s is not None

    @property
    def num_variables(self) -> int:
        """Variables the solver currently holds."""
        if self._solver is None:
            return 0
        return self._solver.size if self.native else int(self._solver.calculateEstimate().size())

    def start(self) -> None:
        """Makes the solver, at the first track."""
        if self._solver is not None:
            return
        o = self.options
        if self.native:
            self._solver = SlidingWindow(self.dim, o.lag_s)
            return
        params = gtsam.ISAM2Params()
        # offsets and velocities enter the residuals linearly (up to the wrap): only the
        # positions need relinearising
        thresholds = gtsam.ISAM2ThresholdMap()
        thresholds.insert(("p", np.full(o.state_dim, o.relinearize_threshold)))
        thresholds.insert(("v", np.full(o.state_dim, LINEAR_THRESHOLD)))
        thresholds.insert(("c", np.full(1, LINEAR_THRESHOLD)))
        params.setRelinearizeThreshold(thresholds)
        params.relinearizeSkip = o.relinearize_skip
        # the fixed lag removes factors all the time: reuse their slots, or the graph grows
        params.findUnusedFactorSlots = True
        self._solver = gtsam.ISAM2(params) if o.lag_s is None else gtsam.IncrementalFixedLagSmoother(o.lag_s, params)

    def update(self, factors: Sequence[gtsam.NonlinearFactor | IntervalFactor], values: gtsam.Values,
               stamps: dict[int, float]) -> bool:
        """One incremental update with new factors and variables (``stamps``: their times, s).

        Returns ``False`` when the solver finds its linear system indeterminate: the
        incremental elimination of a track whose reads barely constrain it (sparse reads, a
        lost track's tail still in the window) can lose positive definiteness (GTSAM then
        throws). The solver is then dropped (the states it held keep their last estimates, as
        if they had left the window) and the caller ends the track; the next reads start a new
        solver.
        """
        try:
            if self.native:
                self._solver.update(factors, values, stamps)
                return True
            graph = gtsam.NonlinearFactorGraph()
            for factor in factors:
                graph.add(factor.custom_factor() if isinstance(factor, IntervalFactor) else factor)
            if self.options.lag_s is None:
                self._solver.update(graph, values)
            else:
                self._solver.update(graph, values, stamps)
        except IndeterminateSystem:
            self._drop_solver()
            return False
        except RuntimeError as exc:
            if "Indeterminate" not in str(exc):
                raise
            self._drop_solver()
            return False
        if self.options.compute_covariance and self.options.scale_covariance:
            self._residuals.add(factors)
        return True

    def _drop_solver(self) -> None:
        """Forgets the solver, keeping its reported states' estimates in the history."""
        for track, k in self._states:
            if self._owner.get(k) == track and self.options.keep_history:
                self._history[k] = self._reported(track, k)
            self._owner.pop(k, None)
            self._at_loss.pop((track, k), None)
        self._states.clear()
        self._covariances.clear()
        self._honesty.clear()
        self._residuals.clear()
        self._last_covariance = self._last_honesty = None
        self.live_runs = {}
        self._solver = None

    def hold(self, track: int, ks: Iterable[int]) -> None:
        """The states ``ks`` of ``track`` entered the solver; ``track`` reports them."""
        for k in ks:
            self._states.append((track, k))
            self._owner[k] = track

    def reorder(self) -> None:
        """Keeps the states in time order (a re-seeded window repeats times already held)."""
        self._states = deque(sorted(self._states, key=lambda state: state[1]))

    def withdraw(self, track: int, recent_from_k: int, area: Area, margin_m: float) -> None:
        """Withdraws a lost track's states from ``recent_from_k`` on, and those outside the area.

        The others stay in the window until they leave it, refined by what is still there (a
        re-acquired track shares their offsets), and are reported as they leave it, unless by
        then they have left the area: nothing of their tag holds them any more, and with sparse
        reads the next track's updates carried a lost track's early states tens of metres off.
        Those are reported as they were at the loss (:meth:`_reported`)."""
        self._bounds = (area, margin_m)
        for held, k in self._states:
            if held != track or self._owner.get(k) != track:
                continue
            p = self.position(position_key(track, k))
            if k > recent_from_k or not area.contains(p[:1], p[1:2], margin_m=margin_m)[0]:
                self._owner[k] = None
            else:
                self._at_loss[(track, k)] = self.point(track, k)

    def _reported(self, track: int, k: int, covariance: bool | None = None) -> TrackPoint:
        """A held state's estimate as reported: as :meth:`point`, but a lost track's state that
        has since left the area as it was at the loss (see :meth:`withdraw`)."""
        p = self.point(track, k, covariance)
        then = self._at_loss.get((track, k))
        if then is None or self._bounds is None:
            return p
        area, margin_m = self._bounds
        inside = area.contains(np.array([p.x]), np.array([p.y]), margin_m=margin_m)[0]
        return p if inside else then

    def retire(self, t_new_ns: int) -> None:
        """With a fixed lag: keeps the estimates of the states about to leave the window, and
        forgets the runs that leave it."""
        lag = self.options.lag_s
        if lag is None:
            return
        # one interval early: the smoother compares float seconds, and a state exactly at the
        # lag may go either way
        cutoff = t_new_ns - lag * 1e9 + self.clock.dt_ns
        while self._states and self.clock.t(self._states[0][1]) < cutoff:
            track, k = self._states.popleft()
            if self._owner.get(k) == track:
                if self.options.keep_history:
                    self._history[k] = self._reported(track, k)
                del self._owner[k]
            elif self._owner.get(k, 0) is None:
                del self._owner[k]
            self._at_loss.pop((track, k), None)
            self._covariances.pop((track, k), None)
            self._honesty.pop((track, k), None)
        for run in [run for run, t in self.live_runs.items() if t < cutoff]:
            del self.live_runs[run]

    def position(self, key: int) -> NDArray:
        """The estimate of a position variable."""
        if self.native:
            return self._solver.value(key)
        if self.dim == 2:
            return self._solver.calculateEstimatePoint2(key)
        return self._solver.calculateEstimatePoint3(key)

    def velocity(self, key: int) -> NDArray:
        """The estimate of a velocity variable."""
        if self.native:
            return self._solver.value(key)
        return self._solver.calculateEstimateVector(key)

    def offset(self, key: int) -> float:
        """The estimate of a run's offset."""
        if self.native:
            return float(self._solver.value(key)[0])
        return self._solver.calculateEstimateDouble(key)

    def marginal(self, key: int) -> NDArray[np.float64]:
        """Marginal covariance of one variable, from the iSAM2 Bayes tree (the fixed-lag
        smoother's own ``marginalCovariance`` is an order of magnitude slower), or from the
        native window's normal equations."""
        if self.native:
            return self._solver.marginal(key)
        isam = self._solver if self.options.lag_s is None else self._solver.getISAM2()
        return np.asarray(isam.marginalCovariance(key))

    def value(self, key: int) -> NDArray[np.float64]:
        """The estimate of any variable (position, velocity or offset) as a vector."""
        kind = chr(gtsam.Symbol(key).chr())
        if kind == "c":
            return np.array([self.offset(key)])
        return np.asarray(self.velocity(key) if kind == "v" else self.position(key), dtype=float)

    def reported_covariance(self, track: int, k: int) -> NDArray[np.float64]:
        """``track``'s state ``k``'s covariance as reported: its marginal now, made honest by
        what the window's residuals showed when the state entered (:mod:`.residual_scale`;
        as the residuals show now for a state without one), or the marginal as it is with
        ``scale_covariance`` off."""
        key = position_key(track, k)
        marginal = self.marginal(key)
        if not self.options.scale_covariance:
            return marginal
        honesty = self._honesty.get((track, k))
        if honesty is None:
            honesty = self._residuals.honesty(track, int(self.clock.t(k)), self.position(key), self.value)
        scale, bias = honesty
        cov = marginal * scale
        cov[:2, :2] += bias
        return cov

    def point(self, track: int, k: int, covariance: bool | None = None) -> TrackPoint:
        """A state's estimate as a point. ``covariance=True`` computes its reported covariance
        (the marginal times the residual scale) now; ``None`` takes the one stored when the
        state entered the graph (see ``covariance_every_s``); ``False`` none."""
        key = position_key(track, k)
        p = self.position(key)
        if covariance is None:
            cov = self._covariances.get((track, k))
        elif covariance:
            cov = self.reported_covariance(track, k)
        else:
            cov = None
        sigma = [None] * self.dim if cov is None else [math.sqrt(max(cov[i, i], 0.0)) for i in range(self.dim)]
        point = TrackPoint(t_ns=int(self.clock.t(k)), x=float(p[0]), y=float(p[1]), sigma_x=sigma[0],
                           sigma_y=sigma[1], covariance=None if cov is None else cov[:2, :2])
        if self.dim == 3:
            point.z, point.sigma_z = float(p[2]), sigma[2]
        return point

    def store_covariance(self, track: int, k: int) -> None:
        """Keeps a new state's reported covariance: its marginal times the residual scale of
        the window every ``covariance_every_s``, the last one computed in between (the
        marginal costs more than the rest of an update)."""
        o = self.options
        if not o.compute_covariance:
            return
        t = self.clock.t(k)
        if self._last_covariance is None or t - self._last_covariance[0] >= o.covariance_every_s * 1e9 - 1:
            if o.scale_covariance:
                key = position_key(track, k)
                self._last_honesty = self._residuals.honesty(track, t, self.position(key), self.value)
                self._honesty[(track, k)] = self._last_honesty
            self._last_covariance = (t, self.reported_covariance(track, k))
        elif self._last_honesty is not None:
            self._honesty[(track, k)] = self._last_honesty
        self._covariances[(track, k)] = self._last_covariance[1]

    def smoothed(self) -> list[TrackPoint]:
        """Every reported state's estimate in time order, after ``final_iterations`` more
        iterations: those held as they are now, the others as they left the window."""
        if self._solver is not None:
            for _ in range(self.options.final_iterations):
                if not self.native:
                    self._solver.update()
                    continue
                try:
                    self._solver.iterate()
                except IndeterminateSystem:
                    break
        points = dict(self._history)
        # with the full iSAM2 the marginals are the smoothed ones; within a lag, as stored
        fresh = True if self.options.lag_s is None and self.options.compute_covariance else None
        for track, k in self._states:
            if self._owner.get(k) == track:
                points[k] = self._reported(track, k, covariance=fresh)
        return [points[k] for k in sorted(points)]
