"""Closed loop: the handheld device guides a simulated user to the tag ([P1] section III-C).

After every SCAN the device shows its estimate and instructs a TURN by the estimated bearing
and a MOVE forward, ``min(distance - stop, max_step)`` but at least ``min_step`` (the last
approach, within two steps of the stop, just the distance left); the simulated
user (``fg_rfid.sim.handheld.HandheldWorld``) follows with a human's errors. The loop stops
once the estimated distance is below ``stop_distance_m`` (or so little above it that the step
left is under half the shortest step) or after ``max_iterations`` SCANs.
The run succeeds when the user really ends within ``success_distance_m`` of the tag.

The estimator is the factor graph (``HandheldGraph``) or the published particle filter, fed
one segment at a time, as a device would.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from fg_rfid.errors import EstimationError, SessionError
from fg_rfid.estimate import ScanEstimate
from fg_rfid.handheld.factor_graph import HandheldGraph, HandheldGraphOptions, graph_options
from fg_rfid.handheld.particle_filter import ParticleFilter, ParticleFilterOptions
from fg_rfid.handheld.session import Session, session_from_messages
from fg_rfid.signal import wrap_deg
from fg_rfid.sim.handheld import HandheldOptions, HandheldWorld, handheld_world

METHODS = ("fg", "pf")


@dataclass(frozen=True)
class GuideOptions:
    """How the device instructs the user.

    Attributes:
        stop_distance_m: the device says stop when its estimated distance is below this: a
            little more than an arm's sweep, since a tag inside the sweep is passed within
            centimetres, where the arc model (and any phase-based estimate) breaks down.
        success_distance_m: the run succeeds when the user's true final distance is below this.
        max_iterations: SCANs at most.
        first_sweep_deg: the first SCAN's half-angle, wide to find the tag's direction.
        sweep_deg: every later SCAN's half-angle.
        max_step_m: the longest MOVE the device asks for.
        min_step_m: the shortest, except on the last approach.
        pf_seed: the particle filter's random seed.
    """

    stop_distance_m: float = 0.6
    success_distance_m: float = 0.75
    max_iterations: int = 12
    first_sweep_deg: float = 80.0
    sweep_deg: float = 45.0
    max_step_m: float = 1.5
    min_step_m: float = 0.3
    pf_seed: int = 0


@dataclass
class GuideIteration:
    """One SCAN of the loop: the estimate shown and the truth it is judged by."""

    scan: int
    estimate: ScanEstimate
    user_xy: tuple[float, float]
    user_facing_rad: float
    true_distance_m: float
    true_bearing_deg: float
    instructed_turn_deg: float | None = None
    instructed_step_m: float | None = None

    @property
    def distance_error_m(self) -> float:
        return float(self.estimate.distance_m - self.true_distance_m)

    @property
    def bearing_error_deg(self) -> float:
        return float(wrap_deg(self.estimate.bearing_deg - self.true_bearing_deg))

    def to_json(self) -> dict[str, Any]:
        return {
            **self.estimate.to_json(),
            "user_x": self.user_xy[0],
            "user_y": self.user_xy[1],
            "user_facing_deg": math.degrees(self.user_facing_rad),
            "true_distance_m": self.true_distance_m,
            "true_bearing_deg": self.true_bearing_deg,
            "distance_error_m": self.distance_error_m,
            "bearing_error_deg": self.bearing_error_deg,
            "instructed_turn_deg": self.instructed_turn_deg,
            "instructed_step_m": self.instructed_step_m,
        }


@dataclass
class GuideResult:
    """A closed-loop run: every iteration, where the user ended, whether that is a success.

    ``png`` is where a picture of the run was drawn (``fg_rfid.plots.plot_guide``), if one was;
    ``failure`` why the device stopped without an estimate, if it did.
    """

    method: str
    scenario: str
    seed: int
    target_xy: tuple[float, float]
    iterations: list[GuideIteration] = field(default_factory=list)
    final_true_distance_m: float = float("nan")
    success: bool = False
    stopped: bool = False
    runtime_s: float = 0.0
    png: str | None = None
    failure: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The document ``fg-rfid guide --json`` prints."""
        return {
            "method": self.method,
            "scenario": self.scenario,
            "seed": int(self.seed),
            "target_x": self.target_xy[0],
            "target_y": self.target_xy[1],
            "success": bool(self.success),
            "stopped": bool(self.stopped),
            "final_true_distance_m": self.final_true_distance_m,
            "runtime_s": self.runtime_s,
            "png": self.png,
            "failure": self.failure,
            "iterations": [it.to_json() for it in self.iterations],
        }


def _split_options(options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """Keyword options split between the guide, the simulator and the estimator."""
    guide_names = {f.name for f in fields(GuideOptions)}
    sim_names = {f.name for f in fields(HandheldOptions)}
    fg_names = {f.name for f in fields(HandheldGraphOptions)} | {"params", "pf_params"}
    guide, sim, est = {}, {}, {}
    for key, value in options.items():
        if key in guide_names:
            guide[key] = value
        elif key in sim_names:
            sim[key] = value
        elif key in fg_names:
            est[key] = value
        else:
            raise EstimationError(f"unknown guide option {key!r}: it is neither a guide, a simulator nor an estimator option")
    return guide, sim, est


class _Estimator:
    """The factor graph or the particle filter behind one interface: segments in, estimates out."""

    def __init__(self, method: str, est_options: dict[str, Any], params: GuideOptions, wrap_rad: float):
        self.method = method
        self.time_s = 0.0
        est_options = dict(est_options)
        pf_params = est_options.pop("pf_params", None) or ParticleFilterOptions()
        if method == "fg":
            self.graph = HandheldGraph(graph_options(est_options), wrap_rad)
        else:
            self.pf = ParticleFilter(pf_params, seed=params.pf_seed)

    def scan(self, session: Session) -> ScanEstimate:
        start = time.perf_counter()
        scan = session.scans[-1]
        estimate = self.graph.add_scan(scan, session.yaw) if self.method == "fg" else self.pf.scan(scan)
        self.time_s += time.perf_counter() - start
        return estimate

    def turn(self, session: Session) -> None:
        start = time.perf_counter()
        turn = session.turns[-1]
        if self.method == "fg":
            self.graph.add_turn(turn, session.yaw)
        else:
            self.pf.turn(turn.turn_rad)
        self.time_s += time.perf_counter() - start

    def move(self, session: Session) -> None:
        start = time.perf_counter()
        move = session.moves[-1]
        if self.method == "fg":
            self.graph.add_move(move, session.yaw)
        else:
            self.pf.move(move)
        self.time_s += time.perf_counter() - start


def _session(world: HandheldWorld) -> Session:
    # Every SCAN is kept, however few reads it holds (those under MIN_SCAN_READS marked weak):
    # the estimator uses what it can and flags its estimate weak.
    return session_from_messages(world.messages, world.options.phase_wrap_rad, epc=world.target_epc)


def guide(scenario: str, seed: int, method: str = "fg", **options: Any) -> GuideResult:
    """Runs the closed loop on a simulated user.

    Args:
        scenario: a simulator scenario (``exp2a``, ``random``, ...): where the user and tag start.
        seed: the simulation's seed.
        method: ``fg`` (factor graph) or ``pf`` (the published particle filter).
        **options: :class:`GuideOptions` fields, ``HandheldOptions`` fields (the simulated
            world) and :class:`HandheldGraphOptions` fields (the estimator).

    Returns:
        The run, one :class:`GuideIteration` per SCAN (``fg_rfid.plots.plot_guide`` draws it).

    Raises:
        EstimationError: unknown method or option, or the estimator fails.
        SimulationError: unknown scenario or simulator option.
    """
    if method not in METHODS:
        raise EstimationError(f"unknown guide method {method!r}: use one of {', '.join(METHODS)}")
    guide_opts, sim_opts, est_opts = _split_options(options)
    params = GuideOptions(**guide_opts)
    world = handheld_world(scenario, seed, HandheldOptions.with_overrides(None, sim_opts))
    estimator = _Estimator(method, est_opts, params, world.options.phase_wrap_rad)
    tag = world.tags[world.target_epc]
    result = GuideResult(method=method, scenario=scenario, seed=seed, target_xy=(float(tag[0]), float(tag[1])))
    world.wait(0.5)
    for k in range(params.max_iterations):
        world.scan(params.first_sweep_deg if k == 0 else params.sweep_deg)
        truth = world.commands[-1]
        try:
            estimate = estimator.scan(_session(world))
        except (EstimationError, SessionError) as exc:
            # The device has nothing to show (the tag out of the beam, say): the walk ends here.
            result.failure = str(exc)
            break
        if not estimate.located:
            # A weak SCAN before any the estimator could use: no direction to guide the user in.
            result.failure = f"SCAN {k}: too few reads of the target for an estimate"
            break
        x, y, facing = truth.user_start
        it = GuideIteration(scan=k, estimate=estimate, user_xy=(x, y), user_facing_rad=facing,
                            true_distance_m=truth.distance_m, true_bearing_deg=truth.bearing_deg)
        result.iterations.append(it)
        # Stop below the threshold, or when the step left to take is too short to make.
        if estimate.distance_m - params.stop_distance_m < 0.5 * params.min_step_m:
            result.stopped = True
            break
        if k == params.max_iterations - 1:
            break
        # Section III-C: turn by the estimated bearing, then walk towards the tag.
        it.instructed_turn_deg = float(estimate.bearing_deg)
        world.turn(math.radians(estimate.bearing_deg))
        estimator.turn(_session(world))
        # A full step when far; the last approach may be shorter (down to half a step), so the
        # user does not walk past the tag into the sweep, where the arc model no longer holds.
        left = estimate.distance_m - params.stop_distance_m
        step = max(left, params.min_step_m) if left > 2.0 * params.min_step_m else left
        it.instructed_step_m = float(min(step, params.max_step_m))
        world.move(it.instructed_step_m)
        estimator.move(_session(world))
    result.final_true_distance_m = float(world.target_distance_m())
    result.success = result.final_true_distance_m < params.success_distance_m
    result.runtime_s = estimator.time_s
    return result


def guide_summary(results: list[GuideResult]) -> dict[str, float]:
    """Success rate, final true distance and iterations of several runs."""
    final = np.array([r.final_true_distance_m for r in results])
    return {
        "runs": len(results),
        "success_rate": float(np.mean([r.success for r in results])) if results else float("nan"),
        "median_final_distance_m": float(np.median(final)) if results else float("nan"),
        "median_iterations": float(np.median([len(r.iterations) for r in results])) if results else float("nan"),
    }
