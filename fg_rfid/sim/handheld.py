"""Handheld reader simulator: a user finds a tag with SCAN / TURN / MOVE ([P1] section II).

The world holds one target tag (and optionally a second, non-target tag), the user and the
handheld device: one reader antenna and an IMU. The user stands at ``U`` facing ``facing``;
the device is held at radius ``a`` in front of the user, its antenna pointing away from the
user, so the device is at

    P = U + a (cos(yaw), sin(yaw)),   yaw = facing + rot

where ``rot`` is the sweep of a SCAN (0 outside SCANs). That is [P1] eq. 9, written in
the world frame: a SCAN starts with ``rot = 0`` (device straight ahead), the user's facing
during a SCAN is the device yaw at its start, and the user's position is the centre of the
circle the device sweeps (docs/contract.md, handheld semantics). ``a`` is the user's and unknown to
estimators; it wanders slowly from scan to scan and jitters by a few centimetres within a scan,
as does the centre of the circle, because the user is human.

The reader reads all the time (also during TURN, MOVE and the pauses between commands) at
Poisson times; a read is decoded with a probability that falls off the antenna's boresight and
with distance (``beam_gain``, ``rssi_dbm``, ``read_probability``). Its phase is the round-trip
phase (with multipath when there are scatterers) plus the per-frequency offset, plus noise,
wrapped (``report_phase``). The IMU reports the device yaw at 100 Hz with white noise (2 deg),
a constant bias (0.2 deg), a slow random-walk drift, an arbitrary zero, wrapped to
``[0, 2 pi)`` ([P1] eq. 5-6 and section II-A).

Two ways in:

- ``simulate_handheld(scenario, seed)``: the scenarios of [P1] section III (``exp1a``,
  ``exp1b``, ``exp1c``, ``exp2a``, ``exp2c``), ``random`` and ``passby`` (a walk past the
  tag), scripted end to end;
- ``HandheldWorld``: a world stepped command by command (``scan``, ``turn``, ``move``), for a
  guide loop that instructs the simulated user after every SCAN. The scenarios are scripts
  over this same object.

Time runs in seconds from the world's start inside, and is reported as integer nanoseconds
from an epoch-like offset (about 1.7e18 ns).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import SimulationError
from fg_rfid.options import with_overrides
from fg_rfid.recording import COMMAND, READS, TRUTH_TAG_POSITION, TRUTH_USER_POSE, YAW, Setup, write_recording
from fg_rfid.signal import TWO_PI, channel_plan, wrap_phase, wrap_to_pi
from fg_rfid.sim.catalogue import SCENARIOS
from fg_rfid.sim.propagation import (
    CLOCK_START_NS,
    HopSchedule,
    PoissonEvents,
    Scatterers,
    SmoothNoise,
    backscatter_phase,
    beam_gain,
    in_beam,
    poisson_read_times,
    random_epc,
    read_probability,
    report_phase,
    rssi_dbm,
    seeded_rng,
)


Messages = dict[str, list[dict[str, Any]]]
TOPICS = (READS, YAW, COMMAND, TRUTH_USER_POSE, TRUTH_TAG_POSITION)


@dataclass(frozen=True)
class HandheldOptions:
    """How the world, the user, the reader and the IMU behave. Defaults are a typical
    COTS handheld reader and IMU and a careful adult user.

    Attributes:
        phase_sigma_rad: standard deviation of the reader's phase noise ([P1]: 0.1 rad).
        phase_wrap_rad: the reader's phase wrap, ``2 pi`` or ``pi``; stated in the setup.
        random_pi: the reader adds pi to a read's phase at random (half of the reads).
        pi_slips_per_min: rate of the reader's phase slips: at random times its phase
            reference jumps by pi and stays so until the next slip (a demodulator that
            re-locks on the other half-cycle), so a 2 pi reader's phase has cycle slips.
        channel_plan: ``fixed`` (one carrier, ``frequency_hz``), ``etsi`` (4 channels, 4 s
            dwell) or ``fcc`` (50 channels, 0.4 s dwell, shuffled hopping).
        frequency_hz: the carrier of the ``fixed`` plan.
        random_offsets: every carrier frequency gets its own random phase offset in
            ``[0, 2 pi)``; ``False`` leaves the offsets at 0 (a calibrated reader).
        scatterers: number of point scatterers (multipath); ``None`` takes the scenario's own
            (6 in the multipath-rich lab of ``exp2*``, none elsewhere).
        scatterer_strength: largest reflection coefficient of a scatterer.
        beam: the antenna has a patch-like beam (reads fall off boresight); ``False`` makes it
            isotropic.
        beam_half_width_deg: no read is decoded beyond this angle off the antenna's boresight
            (a narrow antenna, or the user's hand and body in the way); ``None``: no such limit.
        read_rate_hz: the reader's read attempts per second per tag; ``None`` draws one in
            30-80 per recording. Attempts succeed with the RSSI-dependent read probability.
        second_tag: a non-target tag 1-3 m from the target is read as well.
        tag_height_offset_m: tag height minus antenna height ([P1] section II-D).
        device_height_m: height of the antenna above the floor.
        radius_m: the user's sweep radius ``a``; ``None`` draws one in 0.35-0.6 m.
        radius_walk_m: standard deviation of the slow wander of the radius (periods of
            10-60 s, so it differs by a few cm from scan to scan).
        wobble_m: standard deviation of the human jitter of the radius and of the circle's
            centre within a scan (periods of 0.7-4 s), of the sway while walking and of
            the shift of a turn on the spot.
        radius_wobble_m: standard deviation of the radius's jitter within a scan alone;
            ``None`` takes ``wobble_m``.
        turn_error_frac: a turn's relative error (standard deviation).
        turn_error_deg: a turn's absolute error (standard deviation).
        move_error_frac: a step's relative length error (standard deviation).
        move_error_m: a step's absolute length error (standard deviation).
        move_heading_error_deg: standard deviation of the walking direction off the facing.
        imu_rate_hz: IMU yaw sample rate.
        imu_noise_deg: standard deviation of the white sample-to-sample jitter of the IMU's yaw.
        imu_wander_deg: standard deviation of the slow error of the orientation filter's yaw
            (magnetic disturbances, gyro integration; it changes over seconds, with frequencies
            0.05-0.5 Hz). An orientation filter's output is smooth, so its error is mostly slow:
            with the white jitter it makes the paper's measured 2 deg standard deviation.
        imu_bias_deg: the IMU's constant yaw error ([P1]: mean error 0.2 deg).
        imu_drift_deg_per_sqrt_s: random-walk drift of the IMU yaw.
        imu_bias_drift_deg_per_s: a steady drift of the IMU's yaw bias (a gyro bias the
            orientation filter does not remove), of either sign.
        imu_steps_per_min: rate of steps of the IMU's yaw error (the magnetometer passing
            steel or a cable): each adds ``imu_step_deg`` (drawn in the range, either sign)
            and stays.
        imu_step_deg: ``(smallest, largest)`` size of a step.
        truth_rate_hz: rate of ``/truth/user_pose``.
    """

    phase_sigma_rad: float = 0.1
    phase_wrap_rad: float = TWO_PI
    random_pi: bool = False
    pi_slips_per_min: float = 0.0
    channel_plan: str = "fixed"
    frequency_hz: float = 866.9e6
    random_offsets: bool = True
    scatterers: int | None = None
    scatterer_strength: float = 0.3
    beam: bool = True
    beam_half_width_deg: float | None = None
    read_rate_hz: float | None = None
    second_tag: bool = False
    tag_height_offset_m: float = 0.0
    device_height_m: float = 1.2
    radius_m: float | None = None
    radius_walk_m: float = 0.03
    wobble_m: float = 0.015
    radius_wobble_m: float | None = None
    turn_error_frac: float = 0.05
    turn_error_deg: float = 2.0
    move_error_frac: float = 0.05
    move_error_m: float = 0.03
    move_heading_error_deg: float = 2.0
    imu_rate_hz: float = 100.0
    imu_noise_deg: float = 0.3
    imu_wander_deg: float = 2.0
    imu_bias_deg: float = 0.2
    imu_drift_deg_per_sqrt_s: float = 0.05
    imu_bias_drift_deg_per_s: float = 0.0
    imu_steps_per_min: float = 0.0
    imu_step_deg: tuple[float, float] = (3.0, 5.0)
    truth_rate_hz: float = 50.0

    def __post_init__(self) -> None:
        if not (math.isclose(self.phase_wrap_rad, math.pi) or math.isclose(self.phase_wrap_rad, TWO_PI)):
            raise SimulationError(f"phase_wrap_rad must be pi or 2*pi, not {self.phase_wrap_rad!r}")
        if self.channel_plan not in ("fixed", "etsi", "fcc"):
            raise SimulationError(f"unknown channel plan {self.channel_plan!r}: use fixed, etsi or fcc")
        if self.scatterers is not None and self.scatterers < 0:
            raise SimulationError("scatterers must be a count >= 0")
        if self.read_rate_hz is not None and self.read_rate_hz <= 0:
            raise SimulationError("read_rate_hz must be positive")
        if self.radius_m is not None and not 0.1 <= self.radius_m <= 1.0:
            raise SimulationError("radius_m must be a human arm's sweep radius, 0.1-1.0 m")
        if self.imu_rate_hz <= 0 or self.truth_rate_hz <= 0:
            raise SimulationError("imu_rate_hz and truth_rate_hz must be positive")
        if self.pi_slips_per_min < 0 or self.imu_steps_per_min < 0:
            raise SimulationError("pi_slips_per_min and imu_steps_per_min must be rates >= 0")
        if self.beam_half_width_deg is not None and not 0.0 < self.beam_half_width_deg <= 180.0:
            raise SimulationError("beam_half_width_deg must be an angle in (0, 180] degrees")
        if self.radius_wobble_m is not None and self.radius_wobble_m < 0:
            raise SimulationError("radius_wobble_m must be >= 0")
        lo, hi = self.imu_step_deg
        if not 0.0 <= lo <= hi:
            raise SimulationError("imu_step_deg must be (smallest, largest) with 0 <= smallest <= largest")

    @classmethod
    def with_overrides(cls, options: HandheldOptions | None, overrides: dict[str, Any]) -> HandheldOptions:
        """``options`` (or the defaults) with the named fields replaced.

        Raises:
            SimulationError: an override names no option.
        """
        return with_overrides(cls, options, overrides, "handheld", SimulationError)


@dataclass(frozen=True)
class CommandTruth:
    """What one command really did.

    Attributes:
        command: ``SCAN``, ``TURN`` or ``MOVE``.
        start_t_ns, end_t_ns: its markers' times.
        instructed: what the user was asked: sweep half-angle in degrees (SCAN), turn angle in
            radians (TURN), step length in metres (MOVE).
        actual: what the user did: the same quantities as performed.
        user_start, user_end: the user's ``(x, y, facing_rad)`` at start and end (world frame).
        radius_m: the sweep radius at the command's start.
        distance_m: horizontal distance user -> target at the start.
        bearing_deg: target bearing relative to the user's facing at the start, CCW positive,
            in (-180, 180] (docs/contract.md).
    """

    command: str
    start_t_ns: int
    end_t_ns: int
    instructed: float
    actual: float
    user_start: tuple[float, float, float]
    user_end: tuple[float, float, float]
    radius_m: float
    distance_m: float
    bearing_deg: float


@dataclass
class HandheldTruth:
    """The ground truth of a handheld simulation (never seen by estimators).

    Attributes:
        target_epc: the target tag's EPC.
        tags: EPC -> (x, y, z) of every tag, world frame.
        radius_m: the user's nominal sweep radius ``a``.
        read_rate_hz: the reader's read-attempt rate per tag.
        imu_zero_rad: the IMU's arbitrary zero: IMU yaw = device yaw + zero + bias + drift + noise.
        imu_bias_rad: the IMU's constant error.
        offsets_rad: carrier frequency (Hz) -> phase offset.
        scatterers: the point scatterers.
        commands: every command in order.
        reads: per read, in the order of the ``/rfid/reads`` messages: ``t_ns``, ``epc``,
            ``device_xyz`` (n, 3), ``device_yaw_rad``, ``tag_xyz`` (n, 3), ``clean_phase_rad``
            (the noiseless unwrapped phase, offset and multipath included).
        imu: per IMU sample: ``t_ns``, ``device_yaw_rad`` (the true, unwrapped device yaw).
        phase_slip_t_ns: times of the reader's pi slips (``pi_slips_per_min``).
        imu_step_t_ns: times of the steps of the IMU's yaw error (``imu_steps_per_min``).
        imu_bias_drift_rad_per_s: the drift of the IMU's yaw bias.
    """

    target_epc: str
    tags: dict[str, tuple[float, float, float]]
    radius_m: float
    read_rate_hz: float
    imu_zero_rad: float
    imu_bias_rad: float
    offsets_rad: dict[float, float]
    scatterers: Scatterers
    commands: list[CommandTruth] = field(default_factory=list)
    reads: dict[str, NDArray[Any]] = field(default_factory=dict)
    imu: dict[str, NDArray[Any]] = field(default_factory=dict)
    phase_slip_t_ns: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    imu_step_t_ns: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    imu_bias_drift_rad_per_s: float = 0.0

    @property
    def scans(self) -> list[CommandTruth]:
        """The SCANs in order, each with the user's pose, radius and the target's distance and bearing."""
        return [c for c in self.commands if c.command == "SCAN"]

    def target_in_first_scan_frame(self) -> tuple[float, float]:
        """The target in the frame of the user at the first SCAN (user at the origin facing +y),
        the frame of ``locate``'s ``target`` (docs/contract.md section 3)."""
        first = self.scans[0]
        beta = math.radians(first.bearing_deg)
        return (-first.distance_m * math.sin(beta), first.distance_m * math.cos(beta))


@dataclass
class HandheldSimulation:
    """A simulated handheld recording in memory: the setup, the messages per topic, the truth."""

    setup: Setup
    messages: Messages
    truth: HandheldTruth

    def write(self, path: str | Path) -> dict[str, int]:
        """Writes the recording as MCAP. Returns the messages written per topic."""
        return write_recording(path, self.setup, self.messages)


def _ease(tau: NDArray[np.float64]) -> NDArray[np.float64]:
    """Smooth 0 -> 1 over tau in [0, 1] with zero speed at both ends (how people start and stop)."""
    return 0.5 - 0.5 * np.cos(np.pi * tau)


#: A segment's motion as functions of normalised time tau in [0, 1]: user (x, y), facing, sweep rot.
_Motion = tuple[
    Callable[[NDArray[np.float64]], NDArray[np.float64]],
    Callable[[NDArray[np.float64]], NDArray[np.float64]],
    Callable[[NDArray[np.float64]], NDArray[np.float64]],
]


class HandheldWorld:
    """A simulated user with a handheld reader looking for a tag, stepped command by command.

    Every command first lets a short human pause pass (0.3-0.8 s, the reader still reading),
    then performs the command between its ``start`` and ``end`` markers, and returns the
    messages it produced (topic -> list, in time order), which are also accumulated for
    ``result()``. ``target_distance_m()`` and ``target_bearing_rad()`` give the truth at any
    time, for scripts that turn the user towards the true tag.

    Args:
        seed: the random seed; with ``name``, it fixes every random draw.
        tag_xy: the target's position (world frame); its height is the device's plus
            ``options.tag_height_offset_m``.
        user_xy: the user's start position.
        facing_rad: the user's start facing (CCW from +x).
        options: behaviour of user, reader and IMU; defaults ``HandheldOptions()``.
        name: names the random streams (the scenario), so different scenarios with one seed
            differ.
        default_scatterers: scatterer count when ``options.scatterers`` is ``None``.
    """

    def __init__(
        self,
        seed: int,
        *,
        tag_xy: tuple[float, float],
        user_xy: tuple[float, float] = (0.0, 0.0),
        facing_rad: float = math.pi / 2,
        options: HandheldOptions | None = None,
        name: str = "custom",
        default_scatterers: int = 0,
    ):
        self.options = opt = options if options is not None else HandheldOptions()
        self.seed = int(seed)
        self.name = name
        world_rng, motion_rng, reader_rng, imu_rng, hop_rng = (
            np.random.default_rng(s) for s in seeded_rng(seed, "handheld-world", name).spawn(5)
        )
        self._motion_rng = motion_rng
        self._reader_rng = reader_rng
        self._imu_rng = imu_rng

        self.t0_ns = CLOCK_START_NS + int(world_rng.integers(0, 86_400 * 10**9))
        tag_z = opt.device_height_m + opt.tag_height_offset_m
        self.target_epc = random_epc(world_rng)
        self.tags: dict[str, tuple[float, float, float]] = {self.target_epc: (float(tag_xy[0]), float(tag_xy[1]), tag_z)}
        if opt.second_tag:
            r, phi = world_rng.uniform(1.0, 3.0), world_rng.uniform(0.0, TWO_PI)
            other = (tag_xy[0] + r * math.cos(phi), tag_xy[1] + r * math.sin(phi), tag_z + world_rng.uniform(-0.3, 0.3))
            self.tags[random_epc(world_rng)] = (float(other[0]), float(other[1]), float(other[2]))

        self.radius_m = float(opt.radius_m if opt.radius_m is not None else world_rng.uniform(0.35, 0.6))
        self.read_rate_hz = float(opt.read_rate_hz if opt.read_rate_hz is not None else world_rng.uniform(30.0, 80.0))
        plan = channel_plan(opt.channel_plan, opt.frequency_hz)
        self._hops = HopSchedule(plan, hop_rng)
        offsets = world_rng.uniform(0.0, TWO_PI, len(plan.frequencies_hz))
        self.offsets_rad = {
            float(f): float(o) if opt.random_offsets else 0.0 for f, o in zip(plan.frequencies_hz, offsets)
        }
        n_scatterers = default_scatterers if opt.scatterers is None else opt.scatterers
        xs = [user_xy[0], tag_xy[0]]
        ys = [user_xy[1], tag_xy[1]]
        self.scatterers = Scatterers.random(
            world_rng, n_scatterers, (min(xs) - 3.0, max(xs) + 3.0, min(ys) - 3.0, max(ys) + 3.0),
            strength=opt.scatterer_strength,
        ) if n_scatterers else Scatterers.none()

        # Human imperfections, continuous in time so nothing jumps at a command's boundary.
        self._radius_walk = SmoothNoise(motion_rng, opt.radius_walk_m, 1.0 / 60.0, 1.0 / 10.0)
        radius_wobble_m = opt.wobble_m if opt.radius_wobble_m is None else opt.radius_wobble_m
        self._radius_wobble = SmoothNoise(motion_rng, radius_wobble_m, 0.25, 1.4)
        self._centre_wobble = (
            SmoothNoise(motion_rng, opt.wobble_m, 0.25, 1.4),
            SmoothNoise(motion_rng, opt.wobble_m, 0.25, 1.4),
        )

        self.imu_zero_rad = float(imu_rng.uniform(0.0, TWO_PI))
        self.imu_bias_rad = math.radians(opt.imu_bias_deg)
        # Imperfections beyond the typical device draw from streams of their own, so that
        # switching one on leaves every other draw (and every default recording) as it was.
        slip_rng, step_rng, bias_rng = (
            np.random.default_rng(s) for s in seeded_rng(seed, "handheld-imperfections", name).spawn(3)
        )
        self._phase_slips = PoissonEvents(slip_rng, opt.pi_slips_per_min / 60.0, lambda rng: math.pi)
        lo, hi = (math.radians(v) for v in opt.imu_step_deg)
        self._imu_steps = PoissonEvents(
            step_rng, opt.imu_steps_per_min / 60.0, lambda rng: float(rng.choice((-1.0, 1.0)) * rng.uniform(lo, hi))
        )
        sign = 1.0 if bias_rng.uniform() < 0.5 else -1.0
        self.imu_bias_drift_rad_per_s = sign * math.radians(opt.imu_bias_drift_deg_per_s)
        self._imu_drift_rad = 0.0
        self._imu_wander = SmoothNoise(imu_rng, math.radians(opt.imu_wander_deg), 0.05, 0.5, n=8)
        self._imu_next = 0
        self._truth_next = 0

        self._t_s = 0.0
        self._user_xy = np.array(user_xy, dtype=float)
        self._facing = float(facing_rad)
        self.messages: Messages = {topic: [] for topic in TOPICS}
        self.commands: list[CommandTruth] = []
        self._read_truth: list[dict[str, NDArray[Any]]] = []
        self._imu_truth: list[dict[str, NDArray[Any]]] = []
        for epc, (x, y, z) in self.tags.items():
            self.messages[TRUTH_TAG_POSITION].append({"t_ns": self.t0_ns, "epc": epc, "x": x, "y": y, "z": z})

    # -- truth at the current time ---------------------------------------------------------

    @property
    def t_ns(self) -> int:
        """The current time (end of the last command or pause)."""
        return int(self._to_ns(self._t_s))

    def user_pose(self) -> tuple[float, float, float]:
        """The user's ``(x, y, facing_rad)`` now (world frame, facing wrapped to [-pi, pi))."""
        return (float(self._user_xy[0]), float(self._user_xy[1]), float(wrap_to_pi(self._facing)))

    def target_distance_m(self) -> float:
        """Horizontal distance from the user to the target now."""
        x, y, _ = self.tags[self.target_epc]
        return float(math.hypot(x - self._user_xy[0], y - self._user_xy[1]))

    def target_bearing_rad(self) -> float:
        """The target's bearing relative to the user's facing now, CCW positive, in [-pi, pi)."""
        x, y, _ = self.tags[self.target_epc]
        heading = math.atan2(y - self._user_xy[1], x - self._user_xy[0])
        return float(wrap_to_pi(heading - self._facing))

    # -- commands --------------------------------------------------------------------------

    def wait(self, duration_s: float) -> Messages:
        """The user stands still, device straight ahead, for ``duration_s``; the reader reads."""
        if duration_s < 0:
            raise SimulationError("a pause cannot be negative")
        xy, facing = self._user_xy.copy(), self._facing
        return self._advance(duration_s, self._still(xy, facing))

    def scan(self, sweep_deg: float = 45.0) -> Messages:
        """SCAN: starting straight ahead, the device sweeps to one side, across to the other, and
        back to straight ahead, at the sweep radius, about ``+-sweep_deg`` (human-irregular).

        A +-45 deg sweep takes 2.5-3.5 s; wider sweeps take longer (at most 4 s or so).
        """
        if not 5.0 <= sweep_deg <= 120.0:
            raise SimulationError(f"sweep_deg {sweep_deg!r} is not a hand sweep (5-120 deg)")
        rng = self._motion_rng
        pause = self._pause()
        duration = float(np.clip(rng.uniform(2.5, 3.5) * math.sqrt(sweep_deg / 45.0), 2.0, 4.2))
        first_side = 1.0 if rng.uniform() < 0.5 else -1.0
        sides = np.radians(sweep_deg) * (1.0 + rng.normal(0.0, 0.08, 2))
        warp = rng.uniform(-0.3, 0.3)
        xy, facing = self._user_xy.copy(), self._facing

        def rot(tau: NDArray[np.float64]) -> NDArray[np.float64]:
            # A monotone time warp makes one half of the sweep faster than the other.
            s = tau + warp * np.sin(TWO_PI * tau) / TWO_PI
            amplitude = np.where(s < 0.5, sides[0], sides[1])
            return first_side * amplitude * np.sin(TWO_PI * s)

        position, facing_at, _ = self._still(xy, facing)
        actual = float(np.degrees(sides).mean())
        return self._command("SCAN", pause, duration, (position, facing_at, rot), float(sweep_deg), actual)

    def turn(self, angle_rad: float) -> Messages:
        """TURN: the user turns on the spot by ``angle_rad`` (CCW positive), with a human's error
        (``turn_error_frac``, ``turn_error_deg``), shifting by about ``wobble_m``; 0.7-1.3 s."""
        opt, rng = self.options, self._motion_rng
        pause = self._pause()
        actual = angle_rad * (1.0 + rng.normal(0.0, opt.turn_error_frac)) + math.radians(rng.normal(0.0, opt.turn_error_deg))
        duration = 0.7 + 0.6 * min(abs(actual), math.pi) / math.pi
        shift = rng.normal(0.0, opt.wobble_m, 2)
        xy, facing = self._user_xy.copy(), self._facing
        motion = (
            lambda tau: xy + np.outer(_ease(tau), shift),
            lambda tau: facing + actual * _ease(tau),
            lambda tau: np.zeros(tau.size),
        )
        return self._command("TURN", pause, duration, motion, float(angle_rad), float(actual))

    def move(self, step_m: float) -> Messages:
        """MOVE: the user walks ``step_m`` forward, device straight ahead, with a human's error in
        length and direction and a sway of the body; at 0.8-1.2 m/s (at least 0.6 s)."""
        if step_m < 0:
            raise SimulationError("a MOVE goes forward: step_m must be >= 0 (turn first to go back)")
        opt, rng = self.options, self._motion_rng
        pause = self._pause()
        length = max(0.0, step_m * (1.0 + rng.normal(0.0, opt.move_error_frac)) + rng.normal(0.0, opt.move_error_m))
        duration = max(0.6, length / rng.uniform(0.8, 1.2))
        heading = self._facing + math.radians(rng.normal(0.0, opt.move_heading_error_deg))
        direction = np.array([math.cos(heading), math.sin(heading)])
        lateral = np.array([-direction[1], direction[0]])
        steps = max(1, round(length / 0.35))
        sway = opt.wobble_m
        xy, facing = self._user_xy.copy(), self._facing

        def position(tau: NDArray[np.float64]) -> NDArray[np.float64]:
            along = length * _ease(tau)
            side = sway * np.sin(np.pi * tau) * np.sin(np.pi * steps * tau)
            return xy + np.outer(along, direction) + np.outer(side, lateral)

        motion = (position, lambda tau: np.full(tau.size, facing), lambda tau: np.zeros(tau.size))
        return self._command("MOVE", pause, duration, motion, float(step_m), float(length))

    # -- the result ------------------------------------------------------------------------

    def setup(self) -> Setup:
        """The recording's setup record (nothing of the truth in it)."""
        return Setup(
            mode="handheld",
            phase_wrap_rad=self.options.phase_wrap_rad,
            target_epc=self.target_epc,
            extra={"simulator": "fg_rfid.sim.handheld", "scenario": self.name, "seed": str(self.seed)},
        )

    def truth(self) -> HandheldTruth:
        """The ground truth so far."""

        def stack(parts: list[dict[str, NDArray[Any]]], keys: dict[str, tuple[Any, tuple[int, ...]]]) -> dict[str, NDArray[Any]]:
            if parts:
                return {k: np.concatenate([p[k] for p in parts]) for k in keys}
            return {k: np.zeros((0, *shape), dtype=dtype) for k, (dtype, shape) in keys.items()}

        reads = stack(
            self._read_truth,
            {
                "t_ns": (np.int64, ()),
                "epc": (str, ()),
                "device_xyz": (float, (3,)),
                "device_yaw_rad": (float, ()),
                "tag_xyz": (float, (3,)),
                "clean_phase_rad": (float, ()),
            },
        )
        imu = stack(self._imu_truth, {"t_ns": (np.int64, ()), "device_yaw_rad": (float, ())})
        return HandheldTruth(
            target_epc=self.target_epc,
            tags=dict(self.tags),
            radius_m=self.radius_m,
            read_rate_hz=self.read_rate_hz,
            imu_zero_rad=self.imu_zero_rad,
            imu_bias_rad=self.imu_bias_rad,
            offsets_rad=dict(self.offsets_rad),
            scatterers=self.scatterers,
            commands=list(self.commands),
            reads=reads,
            imu=imu,
            phase_slip_t_ns=self._events_so_far(self._phase_slips),
            imu_step_t_ns=self._events_so_far(self._imu_steps),
            imu_bias_drift_rad_per_s=self.imu_bias_drift_rad_per_s,
        )

    def result(self) -> HandheldSimulation:
        """Everything simulated so far: setup, messages (copied) and truth."""
        return HandheldSimulation(self.setup(), {k: list(v) for k, v in self.messages.items()}, self.truth())

    # -- machinery -------------------------------------------------------------------------

    def _to_ns(self, t_s: float | NDArray[np.float64]) -> Any:
        return self.t0_ns + np.round(np.asarray(t_s) * 1e9).astype(np.int64)

    def _events_so_far(self, events: PoissonEvents) -> NDArray[np.int64]:
        times = events.times_s
        return np.asarray(self._to_ns(times[times < self._t_s]), dtype=np.int64)

    def _pause(self) -> float:
        return float(self._motion_rng.uniform(0.3, 0.8))

    @staticmethod
    def _still(xy: NDArray[np.float64], facing: float) -> _Motion:
        return (
            lambda tau: np.broadcast_to(xy, (tau.size, 2)),
            lambda tau: np.full(tau.size, facing),
            lambda tau: np.zeros(tau.size),
        )

    def _radius(self, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.maximum(self.radius_m + self._radius_walk(t_s) + self._radius_wobble(t_s), 0.2)

    def _command(
        self, command: str, pause_s: float, duration_s: float, motion: _Motion, instructed: float, actual: float
    ) -> Messages:
        out = self.wait(pause_s)
        user_start = self.user_pose()
        start_t_ns = self.t_ns
        radius = float(self._radius(np.array([self._t_s]))[0])
        distance, bearing = self.target_distance_m(), self.target_bearing_rad()
        marker = {"t_ns": start_t_ns, "command": command, "event": "start"}
        self.messages[COMMAND].append(marker)
        out[COMMAND].append(marker)
        for topic, msgs in self._advance(duration_s, motion).items():
            out[topic].extend(msgs)
        marker = {"t_ns": self.t_ns, "command": command, "event": "end"}
        self.messages[COMMAND].append(marker)
        out[COMMAND].append(marker)
        bearing_deg = math.degrees(bearing)
        self.commands.append(
            CommandTruth(
                command=command,
                start_t_ns=start_t_ns,
                end_t_ns=self.t_ns,
                instructed=instructed,
                actual=actual,
                user_start=user_start,
                user_end=self.user_pose(),
                radius_m=radius,
                distance_m=distance,
                bearing_deg=180.0 if bearing_deg <= -180.0 else bearing_deg,
            )
        )
        return out

    def _device(self, t_s: NDArray[np.float64], motion: _Motion, t_a: float, duration_s: float):
        """Device (x, y, z), yaw and the user's (x, y), facing at times ``t_s`` of a segment."""
        tau = np.clip((t_s - t_a) / duration_s, 0.0, 1.0) if duration_s > 0 else np.zeros(t_s.size)
        user_xy = np.asarray(motion[0](tau), dtype=float).reshape(-1, 2)
        facing = np.asarray(motion[1](tau), dtype=float)
        yaw = facing + np.asarray(motion[2](tau), dtype=float)
        centre = user_xy + np.stack([w(t_s) for w in self._centre_wobble], axis=1)
        radius = self._radius(t_s)
        xyz = np.stack(
            [centre[:, 0] + radius * np.cos(yaw), centre[:, 1] + radius * np.sin(yaw), np.full(t_s.size, self.options.device_height_m)],
            axis=1,
        )
        return xyz, yaw, user_xy, facing

    def _advance(self, duration_s: float, motion: _Motion) -> Messages:
        """Lets ``duration_s`` pass with the user moving as ``motion`` says; emits IMU samples,
        truth poses and reads for the interval ``[now, now + duration_s)``."""
        opt = self.options
        t_a, t_b = self._t_s, self._t_s + duration_s
        out: Messages = {topic: [] for topic in TOPICS}

        # IMU on its own clock: sample k at k / rate, each sample exactly once.
        k_end = math.ceil(t_b * opt.imu_rate_hz - 1e-9)
        t_imu = np.arange(self._imu_next, k_end) / opt.imu_rate_hz
        self._imu_next = max(self._imu_next, k_end)
        if t_imu.size:
            _, yaw, _, _ = self._device(t_imu, motion, t_a, duration_s)
            step = math.radians(opt.imu_drift_deg_per_sqrt_s) / math.sqrt(opt.imu_rate_hz)
            drift = self._imu_drift_rad + np.cumsum(self._imu_rng.normal(0.0, step, t_imu.size))
            self._imu_drift_rad = float(drift[-1])
            noise = self._imu_rng.normal(0.0, math.radians(opt.imu_noise_deg), t_imu.size)
            noise = noise + self._imu_wander(t_imu)
            noise = noise + self.imu_bias_drift_rad_per_s * t_imu + self._imu_steps.cumulative(t_imu)
            measured = wrap_phase(yaw + self.imu_zero_rad + self.imu_bias_rad + drift + noise, TWO_PI)
            t_ns = self._to_ns(t_imu)
            out[YAW] = [{"t_ns": int(t), "yaw_rad": float(v)} for t, v in zip(t_ns, measured)]
            self._imu_truth.append({"t_ns": t_ns, "device_yaw_rad": yaw})

        k_end = math.ceil(t_b * opt.truth_rate_hz - 1e-9)
        t_truth = np.arange(self._truth_next, k_end) / opt.truth_rate_hz
        self._truth_next = max(self._truth_next, k_end)
        if t_truth.size:
            _, _, user_xy, facing = self._device(t_truth, motion, t_a, duration_s)
            out[TRUTH_USER_POSE] = [
                {"t_ns": int(t), "x": float(p[0]), "y": float(p[1]), "yaw_rad": float(f)}
                for t, p, f in zip(self._to_ns(t_truth), user_xy, wrap_to_pi(facing))
            ]

        out[READS] = self._reads(t_a, t_b, motion, duration_s)
        for topic, msgs in out.items():
            self.messages[topic].extend(msgs)
        self._user_xy = np.asarray(motion[0](np.ones(1)), dtype=float).reshape(2).copy()
        self._facing = float(motion[1](np.ones(1))[0])
        self._t_s = t_b
        return out

    def _reads(self, t_a: float, t_b: float, motion: _Motion, duration_s: float) -> list[dict[str, Any]]:
        opt, rng = self.options, self._reader_rng
        per_tag = []
        for epc, tag in self.tags.items():
            t = poisson_read_times(rng, t_a, t_b, self.read_rate_hz)
            if not t.size:
                continue
            device, yaw, _, _ = self._device(t, motion, t_a, duration_s)
            tag_xyz = np.broadcast_to(np.asarray(tag), device.shape)
            distance = np.linalg.norm(tag_xyz - device, axis=1)
            gain = beam_gain(device, yaw, tag_xyz) if opt.beam else np.ones(t.size)
            rssi = rssi_dbm(distance, gain, rng)
            decoded = rng.uniform(size=t.size) < read_probability(rssi)
            if opt.beam_half_width_deg is not None:
                decoded &= in_beam(device, yaw, tag_xyz, math.radians(opt.beam_half_width_deg))
            t, device, yaw, tag_xyz, rssi = t[decoded], device[decoded], yaw[decoded], tag_xyz[decoded], rssi[decoded]
            if not t.size:
                continue
            freq = self._hops.frequency_at(t)
            offset = np.array([self.offsets_rad[float(f)] for f in freq])
            clean = backscatter_phase(device, tag_xyz, freq, self.scatterers) + offset
            # A slip is the reader's, not the channel's: in the reported phase only.
            slipped = clean + self._phase_slips.cumulative(t)
            phase = report_phase(slipped, rng, opt.phase_sigma_rad, opt.phase_wrap_rad, opt.random_pi)
            per_tag.append((t, np.full(t.size, epc), device, yaw, np.array(tag_xyz), clean, phase, freq, rssi))
        if not per_tag:
            return []
        t, epc, device, yaw, tag_xyz, clean, phase, freq, rssi = (np.concatenate(c) for c in zip(*per_tag))
        order = np.argsort(t, kind="stable")
        t_ns = self._to_ns(t[order])
        self._read_truth.append(
            {
                "t_ns": t_ns,
                "epc": epc[order],
                "device_xyz": device[order],
                "device_yaw_rad": yaw[order],
                "tag_xyz": tag_xyz[order],
                "clean_phase_rad": clean[order],
            }
        )
        return [
            {
                "t_ns": int(t_ns[j]),
                "epc": str(epc[i]),
                "antenna": 1,
                "phase_rad": float(phase[i]),
                "frequency_hz": float(freq[i]),
                "rssi_dbm": round(float(rssi[i]), 2),
                "doppler_hz": None,
            }
            for j, i in enumerate(order)
        ]


# -- scenarios ([P1] section III) ---------------------------------------------------------

#: exp1*: the target's initial distance along the walking direction ([P1] Table I, 1.C).
EXP1_AHEAD_M = 3.07
#: exp1*: the initial angle between the walking direction and the target ([P1] section III-A).
EXP1_ANGLE_DEG = {"exp1a": 15.9, "exp1b": 8.1, "exp1c": 0.0}
EXP1_STEP_M = 0.41
EXP1_SCANS = 6
EXP2_START_M = 6.0
EXP2_STEPS_M = {"exp2a": (1.0, 1.0, 1.0, 1.0, 1.0), "exp2c": (1.5, 1.5, 1.5, 1.0)}
#: exp2*: the wide first SCAN that finds the target's direction.
WIDE_SWEEP_DEG = 80.0
SWEEP_DEG = 45.0
#: random: the user stops stepping once closer than 1.1 m, or after this many steps.
RANDOM_MAX_STEPS = 12
#: exp2* take place in a multipath-rich computer lab ([P1] section III-B).
EXP2_SCATTERERS = 6
#: passby: the target's distance along the walking direction at the start, its lateral
#: offset (either side), and the walk: SCANs at marks this far apart, ending beside the tag.
PASSBY_AHEAD_M = 4.0
PASSBY_LATERAL_M = (1.0, 2.0)
PASSBY_STEP_M = 0.65
PASSBY_SCANS = 7


def handheld_world(scenario: str, seed: int, options: HandheldOptions | None = None) -> HandheldWorld:
    """The world of a named scenario at its start, before any command: for a guide loop.

    - ``exp1a``, ``exp1b``, ``exp1c``: user at the origin facing +y; the target 3.07 m ahead
      and 15.9, 8.1 or 0 deg to the right (3.19, 3.10, 3.07 m away);
    - ``exp2a``, ``exp2c``: user at the origin facing +y; the target 6 m away, 20-40 deg to a
      random side; a multipath-rich room (6 scatterers unless ``options.scatterers`` says);
    - ``random``: the target 2-8 m away at a bearing in +-70 deg, the user facing anywhere;
    - ``passby``: user at the origin facing +y; the target 4 m ahead and 1-2 m to a random
      side; the user walks past it without turning, so its bearing grows to about 90 deg.

    Raises:
        SimulationError: unknown scenario.
    """
    if scenario not in SCENARIOS:
        raise SimulationError(f"unknown handheld scenario {scenario!r}: use {', '.join(SCENARIOS)}")
    rng = np.random.default_rng(seeded_rng(seed, "handheld-scenario", scenario))
    facing = math.pi / 2
    if scenario in EXP1_ANGLE_DEG:
        # Target to the right (negative bearing), as in [P1] Table I and Fig. 14.
        tag_xy = (EXP1_AHEAD_M * math.tan(math.radians(EXP1_ANGLE_DEG[scenario])), EXP1_AHEAD_M)
        scatterers = 0
    elif scenario in EXP2_STEPS_M:
        bearing = math.radians(rng.uniform(20.0, 40.0)) * (1.0 if rng.uniform() < 0.5 else -1.0)
        tag_xy = (EXP2_START_M * math.cos(facing + bearing), EXP2_START_M * math.sin(facing + bearing))
        scatterers = EXP2_SCATTERERS
    elif scenario == "passby":
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        tag_xy = (-side * rng.uniform(*PASSBY_LATERAL_M), PASSBY_AHEAD_M)
        scatterers = 0
    else:
        facing = rng.uniform(-math.pi, math.pi)
        distance, bearing = rng.uniform(2.0, 8.0), math.radians(rng.uniform(-70.0, 70.0))
        tag_xy = (distance * math.cos(facing + bearing), distance * math.sin(facing + bearing))
        scatterers = 0
    return HandheldWorld(
        seed, tag_xy=tag_xy, facing_rad=facing, options=options, name=scenario, default_scatterers=scatterers
    )


def _script(world: HandheldWorld, scenario: str) -> None:
    """The commands of a scenario, the user following the paper's protocol.

    In the paper's experiments the user steps to positions marked on the floor, so step
    errors do not add up: each MOVE is instructed as the distance to the next mark (and
    performed with a human's error). In ``random`` the user just steps.
    """
    if scenario in EXP1_ANGLE_DEG or scenario == "passby":
        # The user walks straight on (+y) and never turns towards the tag ([P1] section III-A).
        step, scans = (EXP1_STEP_M, EXP1_SCANS) if scenario in EXP1_ANGLE_DEG else (PASSBY_STEP_M, PASSBY_SCANS)
        world.scan(SWEEP_DEG)
        for k in range(1, scans):
            world.move(max(0.0, k * step - world.user_pose()[1]))
            world.scan(SWEEP_DEG)
        return
    world.scan(WIDE_SWEEP_DEG)
    if scenario in EXP2_STEPS_M:
        remaining = EXP2_START_M - np.cumsum(EXP2_STEPS_M[scenario])
        for left in remaining:
            world.turn(world.target_bearing_rad())
            world.move(max(0.0, world.target_distance_m() - float(left)))
            world.scan(SWEEP_DEG)
        return
    rng = np.random.default_rng(seeded_rng(world.seed, "handheld-steps", scenario))
    for _ in range(RANDOM_MAX_STEPS):
        if world.target_distance_m() < 1.1:
            break
        world.turn(world.target_bearing_rad())
        world.move(min(float(rng.uniform(0.5, 1.5)), world.target_distance_m() - 0.6))
        world.scan(SWEEP_DEG)


def simulate_handheld(
    scenario: str,
    seed: int,
    out: str | Path | None = None,
    *,
    options: HandheldOptions | None = None,
    **overrides: Any,
) -> HandheldSimulation:
    """Simulates a named handheld scenario; writes it as MCAP when ``out`` is given.

    Args:
        scenario: one of ``SCENARIOS`` (see ``handheld_world``): ``exp1*`` walk straight in
            0.41 m steps, 6 SCANs; ``passby`` walks straight past the tag in 0.65 m steps,
            7 SCANs; ``exp2a`` a wide SCAN then 5 x (TURN to the tag, MOVE 1 m,
            SCAN); ``exp2c`` the same with steps 1.5, 1.5, 1.5, 1 m; ``random`` a wide SCAN
            then TURN / MOVE 0.5-1.5 m / SCAN until about 1 m from the tag.
        seed: the random seed; the same seed gives byte-identical messages.
        out: the ``.mcap`` file to write, or ``None``.
        options: behaviour of user, reader and IMU (``HandheldOptions``).
        **overrides: ``HandheldOptions`` fields to change, e.g. ``phase_sigma_rad=0.0``.

    Returns:
        The setup, the messages per topic and the ground truth.

    Raises:
        SimulationError: unknown scenario or option.
    """
    world = handheld_world(scenario, seed, HandheldOptions.with_overrides(options, overrides))
    world.wait(0.5)
    _script(world, scenario)
    world.wait(0.5)
    result = world.result()
    if out is not None:
        result.write(out)
    return result
