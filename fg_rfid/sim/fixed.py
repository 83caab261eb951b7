"""Fixed-antenna simulator: a tag moves in a room watched by antenna pairs ([P2]).

The antennas stand where ``fg_rfid.geometry`` puts them (arrangements A-D of [P2] Fig. 8,
in a 3 x 6 m area), or in a room drawn at random per seed (``fg_rfid.sim.installation``); the
tag moves in the plane ``z = tag_height_m`` (give or take ``tag_height_wander_m``) along one of
the paths:

- ``straight``: back and forth along a line 3-5 m long across the area ([P2] Fig. 9);
- ``triangle``: round and round a triangle (Fig. 9);
- ``random``: from random waypoint to random waypoint (Fig. 9);
- ``human``: a museum visitor (section IV-B): walks to an exhibit, stops there for some
  seconds, turns, walks to the next or back, swaying a little all the time.

Walking speed is 0.5-1 m/s, drawn per leg. The reader cycles through its antennas, dwelling
25-50 ms on each (less 1 ms for switching), and reads at random (Poisson) times within a dwell,
so reads of different antennas are never simultaneous ([P2] section IV-A: "the
measurements are not collected at the same time for each antenna"). A read's phase is the
round-trip phase (with multipath when there are scatterers) plus the offset of its antenna
port and carrier frequency, plus noise, wrapped ([P2] eq. 1).

Everything is generated in time order, a few seconds at a time, and can be streamed to the
file without keeping the messages (``keep_messages=False``), so an hour-long recording needs
little memory (the truth track at 20 Hz is kept).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import SimulationError
from fg_rfid.geometry import Geometry, arrangement as antenna_arrangement
from fg_rfid.options import with_overrides
from fg_rfid.recording import READS, TRUTH_TAG_POSITION, RecordingWriter, Setup
from fg_rfid.signal import TWO_PI, channel_plan
from fg_rfid.sim.propagation import (
    CLOCK_START_NS,
    HopSchedule,
    Scatterers,
    SmoothNoise,
    backscatter_phase,
    beam_gain,
    random_epc,
    read_probability,
    report_phase,
    rssi_dbm,
    seeded_rng,
)
from fg_rfid.sim.catalogue import PATHS
from fg_rfid.sim.installation import PAIR_SPACING_RANGE_M, random_installation, respaced

#: Duration of each path when ``duration_s`` is not given.
DEFAULT_DURATION_S = {"straight": 40.0, "triangle": 45.0, "random": 50.0, "human": 120.0}
#: Time the reader needs to switch antennas; no reads then.
ANTENNA_SWITCH_S = 0.001
#: Length of simulated time generated at once.
CHUNK_S = 5.0
#: Paths keep this far from the area's edges.
MARGIN_M = 0.35

Messages = dict[str, list[dict[str, Any]]]


@dataclass(frozen=True)
class FixedOptions:
    """How the tag moves and how the reader reads. Defaults: a calibrated Impinj-like reader
    at 866.9 MHz, a clean room, a walking person.

    Attributes:
        duration_s: length of the recording; ``None`` takes the path's own (``DEFAULT_DURATION_S``:
            40-50 s for the geometric paths, 120 s for ``human``).
        speed_m_s: walking speed; ``None`` draws one per leg in 0.5-1.0 m/s.
        antenna_height_m: height of the antennas of the built-in arrangements.
        tag_height_m: height of the plane the tag moves in (built-in arrangements).
        phase_sigma_rad: standard deviation of the phase noise ([P2] eq. 2).
        phase_wrap_rad: the reader's phase wrap, ``2 pi`` or ``pi``.
        random_pi: the reader adds pi to a read's phase at random (half of the reads).
        channel_plan: ``fixed`` (one carrier, ``frequency_hz``), ``etsi`` or ``fcc`` (hopping).
        frequency_hz: the carrier of the ``fixed`` plan.
        random_offsets: every (antenna port, carrier frequency) gets a random phase offset in
            ``[0, 2 pi)``; ``False`` (default) leaves them at 0, a calibrated installation.
        read_rate_hz: read attempts per second per tag while an antenna is active.
        antenna_dwell_s: ``(shortest, longest)`` dwell on one antenna; each dwell is drawn in it.
        reference_tags: number of static tags at known places (listed in the setup's
            ``reference_tags``), read like the target, for calibrating offsets.
        reference_multipath: number of point scatterers 0.2-0.6 m from each reference tag
            (a shelf, a frame, a wall behind it), which bend mostly the reference's own phase.
        scatterers: number of point scatterers (multipath) in and around the room.
        scatterer_strength: largest reflection coefficient of a scatterer.
        dropouts_per_min: rate of intervals (0.5-3 s) without reads of the target, as when the
            body blocks the tag: from all antennas, or from one pair.
        dropout_length_s: ``(shortest, longest)`` dropout.
        dropout_scope: ``any`` (a dropout hides the tag from all antennas or from one pair,
            at random), ``pair`` (always one pair) or ``all`` (always every antenna).
        offset_drift_rad_per_min: the phase offset of every antenna port drifts at up to
            this rate (cables warming up), each port at its own rate and sign.
        tag_height_wander_m: standard deviation of the moving tags' height about the tag
            plane while walking (a tag carried in a hand or a bag; periods of 2-20 s).
        pair_spacing_m: moves the antennas of every pair of a built-in arrangement this far
            apart about the pair's centre (``installation.respaced``); ``None`` keeps the
            arrangement's 0.15 m. Not for a given ``Geometry``.
        second_tag: a second person with a tag walks about the room as well.
        beam: the antennas have patch-like beams aimed at the area's centre; ``False`` makes
            them isotropic.
        truth_rate_hz: rate of ``/truth/tag_position`` for moving tags.
    """

    duration_s: float | None = None
    speed_m_s: float | None = None
    antenna_height_m: float = 1.0
    tag_height_m: float = 1.0
    phase_sigma_rad: float = 0.1
    phase_wrap_rad: float = TWO_PI
    random_pi: bool = False
    channel_plan: str = "fixed"
    frequency_hz: float = 866.9e6
    random_offsets: bool = False
    read_rate_hz: float = 120.0
    antenna_dwell_s: tuple[float, float] = (0.025, 0.05)
    reference_tags: int = 0
    reference_multipath: int = 0
    scatterers: int = 0
    scatterer_strength: float = 0.3
    dropouts_per_min: float = 0.0
    dropout_length_s: tuple[float, float] = (0.5, 3.0)
    dropout_scope: str = "any"
    offset_drift_rad_per_min: float = 0.0
    tag_height_wander_m: float = 0.0
    pair_spacing_m: float | None = None
    second_tag: bool = False
    beam: bool = True
    truth_rate_hz: float = 20.0

    def __post_init__(self) -> None:
        if not (math.isclose(self.phase_wrap_rad, math.pi) or math.isclose(self.phase_wrap_rad, TWO_PI)):
            raise SimulationError(f"phase_wrap_rad must be pi or 2*pi, not {self.phase_wrap_rad!r}")
        if self.channel_plan not in ("fixed", "etsi", "fcc"):
            raise SimulationError(f"unknown channel plan {self.channel_plan!r}: use fixed, etsi or fcc")
        if self.duration_s is not None and self.duration_s <= 0:
            raise SimulationError("duration_s must be positive")
        if self.speed_m_s is not None and not 0.05 <= self.speed_m_s <= 3.0:
            raise SimulationError("speed_m_s must be a walking speed, 0.05-3 m/s")
        lo, hi = self.antenna_dwell_s
        if not 0.002 < lo <= hi:
            raise SimulationError("antenna_dwell_s must be (shortest, longest) with 2 ms < shortest <= longest")
        if self.read_rate_hz <= 0 or self.truth_rate_hz <= 0:
            raise SimulationError("read_rate_hz and truth_rate_hz must be positive")
        if self.reference_tags < 0 or self.scatterers < 0 or self.dropouts_per_min < 0 or self.reference_multipath < 0:
            raise SimulationError("reference_tags, reference_multipath, scatterers and dropouts_per_min must be >= 0")
        lo, hi = self.dropout_length_s
        if not 0.0 < lo <= hi:
            raise SimulationError("dropout_length_s must be (shortest, longest) with 0 < shortest <= longest")
        if self.dropout_scope not in ("any", "pair", "all"):
            raise SimulationError(f"unknown dropout scope {self.dropout_scope!r}: use any, pair or all")
        if self.offset_drift_rad_per_min < 0 or self.tag_height_wander_m < 0:
            raise SimulationError("offset_drift_rad_per_min and tag_height_wander_m must be >= 0")

    @classmethod
    def with_overrides(cls, options: FixedOptions | None, overrides: dict[str, Any]) -> FixedOptions:
        """``options`` (or the defaults) with the named fields replaced.

        Raises:
            SimulationError: an override names no option.
        """
        return with_overrides(cls, options, overrides, "fixed", SimulationError)


@dataclass
class FixedTruth:
    """The ground truth of a fixed-antenna simulation (never seen by estimators).

    Attributes:
        geometry: antennas, pairs, area and tag plane.
        target_epc: the tracked tag.
        tracks: EPC -> ``{"t_ns", "x", "y", "z"}`` arrays at ``truth_rate_hz`` for every moving
            tag (the target and the second tag), as on ``/truth/tag_position``.
        reference_tags: EPC -> (x, y, z) of every static reference tag.
        offsets_rad: (antenna port, carrier frequency in Hz) -> phase offset at the start.
        offset_drift_rad_per_s: antenna port -> drift of its offsets (``offset_drift_rad_per_min``).
        boresight_rad: antenna port -> heading of its beam.
        scatterers: the point scatterers.
        dropouts: ``(start_t_ns, end_t_ns, ports)`` of every interval without target reads.
        exhibits: the exhibits' (x, y) of the ``human`` path (empty for other paths).
        reads: per read, in the order of the ``/rfid/reads`` messages (when messages are
            kept): ``t_ns``, ``epc``, ``antenna``, ``tag_xyz`` (n, 3), ``clean_phase_rad``.
    """

    geometry: Geometry
    target_epc: str
    tracks: dict[str, dict[str, NDArray[Any]]]
    reference_tags: dict[str, tuple[float, float, float]]
    offsets_rad: dict[tuple[int, float], float]
    boresight_rad: dict[int, float]
    scatterers: Scatterers
    dropouts: list[tuple[int, int, tuple[int, ...]]] = field(default_factory=list)
    offset_drift_rad_per_s: dict[int, float] = field(default_factory=dict)
    exhibits: list[tuple[float, float]] = field(default_factory=list)
    reads: dict[str, NDArray[Any]] = field(default_factory=dict)

    def position_at(self, t_ns: NDArray[np.int64], epc: str | None = None) -> NDArray[np.float64]:
        """A moving tag's (x, y, z), shape (n, 3), at times ``t_ns``, interpolated from its track."""
        track = self.tracks[epc or self.target_epc]
        t, q = track["t_ns"].astype(float), np.asarray(t_ns, dtype=float)
        return np.stack([np.interp(q, t, track[k]) for k in ("x", "y", "z")], axis=1)


@dataclass
class FixedSimulation:
    """A simulated fixed-antenna recording: setup, messages per topic (empty when not kept),
    the truth, and the number of messages per topic."""

    setup: Setup
    messages: Messages
    truth: FixedTruth
    counts: dict[str, int]

    def write(self, path: str | Path) -> dict[str, int]:
        """Writes the kept messages as MCAP (in time order). Returns the messages per topic."""
        with RecordingWriter(path, self.setup) as out:
            out.declare(READS, TRUTH_TAG_POSITION)
            for _, topic, message in time_ordered(self.messages):
                out.write(topic, message)
            return dict(out.counts)


def time_ordered(messages: Messages) -> list[tuple[int, str, dict[str, Any]]]:
    """All messages of all topics in time order (stable: truth before reads at one time)."""
    order = (TRUTH_TAG_POSITION, READS)
    items = [(m["t_ns"], k, topic, m) for k, topic in enumerate(order) for m in messages.get(topic, [])]
    items.sort(key=lambda item: (item[0], item[1]))
    return [(t, topic, m) for t, _, topic, m in items]


class _Walk:
    """A tag carried along straight legs between knots, extended lazily in time order.

    ``legs`` yields ``(duration_s, (x, y))``: walk (or stand, for the same point) to ``(x, y)``
    in ``duration_s``. A person's sway is added when ``sway_m`` > 0.
    """

    def __init__(self, start_xy: NDArray[np.float64], legs: Iterator[tuple[float, NDArray[np.float64]]], rng, sway_m: float):
        self._t = [0.0]
        self._xy = [np.asarray(start_xy, dtype=float)]
        self._legs = legs
        self._sway = (SmoothNoise(rng, sway_m, 0.1, 0.6), SmoothNoise(rng, sway_m, 0.1, 0.6)) if sway_m > 0 else None

    def position(self, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """(x, y) at times ``t_s``, shape (n, 2)."""
        t = np.asarray(t_s, dtype=float)
        while self._t[-1] <= (t.max() if t.size else 0.0):
            duration, xy = next(self._legs)
            self._t.append(self._t[-1] + max(duration, 1e-3))
            self._xy.append(np.asarray(xy, dtype=float))
        knots_t, knots = np.asarray(self._t), np.asarray(self._xy)
        xy = np.stack([np.interp(t, knots_t, knots[:, 0]), np.interp(t, knots_t, knots[:, 1])], axis=1)
        if self._sway is not None:
            xy = xy + np.stack([self._sway[0](t), self._sway[1](t)], axis=1)
        return xy


class _PathMaker:
    """The legs of the named paths inside an area."""

    def __init__(self, geometry: Geometry, rng: np.random.Generator, speed_m_s: float | None):
        a = geometry.area
        self.x0, self.x1 = a.x_min + MARGIN_M, a.x_max - MARGIN_M
        self.y0, self.y1 = a.y_min + MARGIN_M, a.y_max - MARGIN_M
        self.rng = rng
        self.speed_m_s = speed_m_s
        self.exhibits: list[tuple[float, float]] = []

    def _at(self, fx: float, fy: float) -> NDArray[np.float64]:
        """The point at fractions (fx, fy) of the area's inner box."""
        return np.array([self.x0 + fx * (self.x1 - self.x0), self.y0 + fy * (self.y1 - self.y0)])

    def _speed(self) -> float:
        return self.speed_m_s if self.speed_m_s is not None else float(self.rng.uniform(0.5, 1.0))

    def _walk_to(self, here: NDArray[np.float64], there: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        return float(np.linalg.norm(there - here)) / self._speed(), there

    def make(self, name: str) -> tuple[NDArray[np.float64], Iterator[tuple[float, NDArray[np.float64]]], float]:
        """``(start, legs, sway_m)`` of the path ``name``."""
        rng = self.rng
        if name == "straight":
            a = self._at(rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.2))
            b = self._at(rng.uniform(0.0, 1.0), rng.uniform(0.75, 1.0))
            return a, self._loop([b, a], turn_s=(0.5, 1.0)), 0.0
        if name == "triangle":
            corners = [
                self._at(rng.uniform(0.0, 0.35), rng.uniform(0.0, 0.25)),
                self._at(rng.uniform(0.65, 1.0), rng.uniform(0.3, 0.55)),
                self._at(rng.uniform(0.2, 0.8), rng.uniform(0.75, 1.0)),
            ]
            return corners[0], self._loop([corners[1], corners[2], corners[0]], turn_s=(0.0, 0.0)), 0.0
        if name == "random":
            start = self._at(rng.uniform(), rng.uniform())
            return start, self._wander(start), 0.0
        if name == "human":
            return self._visit()
        raise SimulationError(f"unknown fixed path {name!r}: use {', '.join(PATHS)}")

    def _loop(self, points: list[NDArray[np.float64]], turn_s: tuple[float, float]) -> Iterator[tuple[float, NDArray[np.float64]]]:
        here = points[-1]
        while True:
            for there in points:
                yield self._walk_to(here, there)
                if turn_s[1] > 0:
                    yield float(self.rng.uniform(*turn_s)), there
                here = there

    def _wander(self, here: NDArray[np.float64]) -> Iterator[tuple[float, NDArray[np.float64]]]:
        while True:
            there = self._at(self.rng.uniform(), self.rng.uniform())
            if np.linalg.norm(there - here) >= 0.8:
                yield self._walk_to(here, there)
                here = there

    def _visit(self) -> tuple[NDArray[np.float64], Iterator[tuple[float, NDArray[np.float64]]], float]:
        """A museum visitor: exhibits along both long walls, an entrance at the far end."""
        rng = self.rng
        exhibits = [
            self._at(0.0, rng.uniform(0.15, 0.35)),
            self._at(1.0, rng.uniform(0.3, 0.5)),
            self._at(0.0, rng.uniform(0.6, 0.8)),
            self._at(1.0, rng.uniform(0.75, 0.95)),
        ]
        self.exhibits = [(float(p[0]), float(p[1])) for p in exhibits]
        entrance = self._at(0.5, 1.0)
        centre = self._at(0.5, 0.5)
        box = (np.array([self.x0, self.y0]), np.array([self.x1, self.y1]))
        legs = self.tour(
            exhibits, entrance, lambda _here, _there: [], lambda _point: centre, lambda _point: box, lambda point: point
        )
        return entrance, legs, 0.02

    def tour(
        self,
        exhibits: list[NDArray[np.float64]],
        start: NDArray[np.float64],
        route: Callable[[NDArray[np.float64], NDArray[np.float64]], list[NDArray[np.float64]]],
        centre_of: Callable[[NDArray[np.float64]], NDArray[np.float64]],
        box_of: Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]],
        stand_at: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    ) -> Iterator[tuple[float, NDArray[np.float64]]]:
        """The legs of a visitor going from exhibit to exhibit ([P2] section IV-B's human path).

        From ``start``, the visitor picks another exhibit at random, walks there by way of the
        points ``route(here, there)`` (doorways between rooms; none in one room) and a detour
        point, looks at it for 4-15 s, and now and then turns back to the middle of the room
        (``centre_of`` the exhibit) for 1-4 s. Detour points stay in the walked box of the room
        they are in (``box_of`` a point: its (low, high) corners). The visitor looks at an
        exhibit from ``stand_at(exhibit)``: the exhibit itself, or a place of its own in front
        of it when several visitors share the exhibits.
        """
        rng = self.rng
        here, current = start, -1
        while True:
            nxt = int(rng.choice([k for k in range(len(exhibits)) if k != current]))
            there = stand_at(exhibits[nxt])
            for waypoint in route(here, there):
                yield self._walk_to(here, waypoint)
                here = waypoint
            # People do not walk in straight lines across a room: a detour point halfway.
            middle = np.clip(0.5 * (here + there) + rng.normal(0.0, 0.3, 2), *box_of(there))
            yield self._walk_to(here, middle)
            yield self._walk_to(middle, there)
            yield float(rng.uniform(4.0, 15.0)), there  # looks at the exhibit
            here, current = there, nxt
            if rng.uniform() < 0.3:  # turns and goes back to the middle of the room
                back = np.clip(centre_of(here) + rng.normal(0.0, 0.3, 2), *box_of(here))
                yield self._walk_to(here, back)
                yield float(rng.uniform(1.0, 4.0)), back
                here = back


@dataclass
class _Tag:
    """A tag the reader sees: moving along ``walk`` or static at ``xyz``; only a tag carried by
    the tracked person is hidden by the dropouts (body blocking)."""

    epc: str
    walk: _Walk | None
    xyz: NDArray[np.float64] | None
    blocked_by_body: bool


class _FixedWorld:
    """Generates a fixed-antenna recording chunk by chunk, in time order."""

    def __init__(
        self, path: str, seed: int, geometry: Geometry, options: FixedOptions, boresight: dict[int, float] | None = None
    ):
        self.path, self.seed, self.geometry, self.options = path, int(seed), geometry, options
        opt = options
        world_rng, path_rng, second_rng, reader_rng, hop_rng, dropout_rng = (
            np.random.default_rng(s) for s in seeded_rng(seed, "fixed", path).spawn(6)
        )
        # Imperfections beyond paper 2's draw from streams of their own, so that switching
        # one on leaves every other draw (and every default recording) as it was.
        multipath_rng, drift_rng, height_rng = (
            np.random.default_rng(s) for s in seeded_rng(seed, "fixed-imperfections", path).spawn(3)
        )
        self._reader_rng, self._dropout_rng = reader_rng, dropout_rng
        self.t0_ns = CLOCK_START_NS + int(world_rng.integers(0, 86_400 * 10**9))
        self.duration_s = float(opt.duration_s if opt.duration_s is not None else DEFAULT_DURATION_S.get(path, 60.0))
        self.ports = sorted(geometry.antennas)
        self.antenna_xyz = {p: geometry.antenna_position(p) for p in self.ports}
        a = geometry.area
        centre = np.array([(a.x_min + a.x_max) / 2, (a.y_min + a.y_max) / 2])
        self.boresight = dict(boresight) if boresight is not None else {
            p: float(math.atan2(centre[1] - xyz[1], centre[0] - xyz[0])) for p, xyz in self.antenna_xyz.items()
        }
        z = geometry.tag_height_m

        maker = _PathMaker(geometry, path_rng, opt.speed_m_s)
        start, legs, sway = maker.make(path)
        self.exhibits = maker.exhibits
        self.target_epc = random_epc(world_rng)
        self.tags = [_Tag(self.target_epc, _Walk(start, legs, path_rng, sway), None, True)]
        if opt.second_tag:
            other = _PathMaker(geometry, second_rng, opt.speed_m_s)
            start2, legs2, sway2 = other.make("human")
            self.tags.append(_Tag(random_epc(world_rng), _Walk(start2, legs2, second_rng, sway2), None, False))
        self._height_wander = {
            tag.epc: SmoothNoise(height_rng, opt.tag_height_wander_m, 0.05, 0.5) for tag in self.tags
        }
        self.reference_tags: dict[str, tuple[float, float, float]] = {}
        for _ in range(opt.reference_tags):
            x = world_rng.uniform(a.x_min + MARGIN_M, a.x_max - MARGIN_M)
            y = world_rng.uniform(a.y_min + MARGIN_M, a.y_max - MARGIN_M)
            epc = random_epc(world_rng)
            self.reference_tags[epc] = (float(x), float(y), float(z))
            self.tags.append(_Tag(epc, None, np.array([x, y, z]), False))

        plan = channel_plan(opt.channel_plan, opt.frequency_hz)
        self._hops = HopSchedule(plan, hop_rng)
        draws = world_rng.uniform(0.0, TWO_PI, (len(self.ports), len(plan.frequencies_hz)))
        self.offsets_rad = {
            (p, float(f)): float(draws[i, j]) if opt.random_offsets else 0.0
            for i, p in enumerate(self.ports)
            for j, f in enumerate(plan.frequencies_hz)
        }
        self.scatterers = (
            Scatterers.random(
                world_rng, opt.scatterers, (a.x_min - 1.0, a.x_max + 1.0, a.y_min - 1.0, a.y_max + 1.0),
                strength=opt.scatterer_strength,
            )
            if opt.scatterers
            else Scatterers.none()
        )
        if opt.reference_multipath and self.reference_tags:
            self.scatterers = self._with_reference_multipath(multipath_rng)
        rates = drift_rng.uniform(0.5, 1.0, len(self.ports)) * drift_rng.choice((-1.0, 1.0), len(self.ports))
        self.offset_drift_rad_per_s = {
            p: float(r) * opt.offset_drift_rad_per_min / 60.0 for p, r in zip(self.ports, rates)
        }
        self.dropouts: list[tuple[float, float, tuple[int, ...]]] = []
        self._t_s = 0.0
        self._next_port = 0
        self._truth_next = 0

    def _with_reference_multipath(self, rng: np.random.Generator) -> Scatterers:
        """The room's scatterers plus ``reference_multipath`` near every reference tag."""
        opt = self.options
        near = []
        for xyz in self.reference_tags.values():
            r = rng.uniform(0.2, 0.6, opt.reference_multipath)
            phi = rng.uniform(0.0, TWO_PI, opt.reference_multipath)
            dz = rng.uniform(-0.3, 0.3, opt.reference_multipath)
            near.append(np.column_stack([xyz[0] + r * np.cos(phi), xyz[1] + r * np.sin(phi), xyz[2] + dz]))
        positions = np.concatenate(near)
        n = positions.shape[0]
        gamma = opt.scatterer_strength * rng.uniform(0.3, 1.0, n) * np.exp(1j * rng.uniform(0.0, TWO_PI, n))
        return Scatterers(
            np.concatenate([self.scatterers.positions, positions]), np.concatenate([self.scatterers.gamma, gamma])
        )

    def _tag_height(self, tag: _Tag, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """A moving tag's height at ``t_s``: the tag plane, plus its wander while carried."""
        z = np.full(np.size(t_s), self.geometry.tag_height_m)
        if self.options.tag_height_wander_m > 0:
            z = z + self._height_wander[tag.epc](t_s)
        return z

    def setup(self) -> Setup:
        g = self.geometry.to_dict()
        return Setup(
            mode="fixed",
            phase_wrap_rad=self.options.phase_wrap_rad,
            target_epc=self.target_epc,
            antennas=g["antennas"],
            antenna_pairs=g["pairs"],
            area=g["area"],
            tag_height_m=self.geometry.tag_height_m,
            reference_tags=[{"epc": e, "x": x, "y": y, "z": z} for e, (x, y, z) in self.reference_tags.items()] or None,
            extra={
                "geometry_name": self.geometry.name,
                "simulator": "fg_rfid.sim.fixed",
                "scenario": self.path,
                "seed": str(self.seed),
            },
        )

    def truth(self, tracks: dict[str, dict[str, NDArray[Any]]], reads: dict[str, NDArray[Any]]) -> FixedTruth:
        """The truth of the simulation, given the collected tracks and per-read truth."""
        return FixedTruth(
            geometry=self.geometry,
            target_epc=self.target_epc,
            tracks=tracks,
            reference_tags=dict(self.reference_tags),
            offsets_rad=dict(self.offsets_rad),
            boresight_rad=dict(self.boresight),
            scatterers=self.scatterers,
            dropouts=[(int(self._to_ns(s)), int(self._to_ns(e)), ports) for s, e, ports in self.dropouts],
            offset_drift_rad_per_s=dict(self.offset_drift_rad_per_s),
            exhibits=list(self.exhibits),
            reads=reads,
        )

    def _to_ns(self, t_s: NDArray[np.float64]) -> NDArray[np.int64]:
        return self.t0_ns + np.round(np.asarray(t_s) * 1e9).astype(np.int64)

    def chunks(self) -> Iterator[tuple[Messages, dict[str, NDArray[Any]], dict[str, dict[str, NDArray[Any]]]]]:
        """Yields ``(messages, read truth, track truth)`` for successive stretches of time."""
        references = [
            {"t_ns": self.t0_ns, "epc": epc, "x": x, "y": y, "z": z} for epc, (x, y, z) in self.reference_tags.items()
        ]
        while self._t_s < self.duration_s:
            messages, reads, tracks = self._chunk()
            messages[TRUTH_TAG_POSITION][:0] = references
            references = []
            yield messages, reads, tracks

    def _dwells(self, t_end_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """The dwells from now until one ends at or after ``t_end_s``: starts, lengths, ports."""
        lo, hi = self.options.antenna_dwell_s
        n = int((t_end_s - self._t_s) / lo) + 2
        length = self._reader_rng.uniform(lo, hi, n)
        start = self._t_s + np.concatenate([[0.0], np.cumsum(length)[:-1]])
        keep = start < t_end_s
        start, length = start[keep], length[keep]
        ports = np.asarray(self.ports)[(self._next_port + np.arange(start.size)) % len(self.ports)]
        self._next_port = (self._next_port + start.size) % len(self.ports)
        self._t_s = float(start[-1] + length[-1])
        return start, length, ports

    def _new_dropouts(self, t_a: float, t_b: float) -> None:
        rate = self.options.dropouts_per_min / 60.0
        rng = self._dropout_rng
        scope = self.options.dropout_scope
        for start in np.sort(rng.uniform(t_a, t_b, rng.poisson(rate * (t_b - t_a)))):
            length = rng.uniform(*self.options.dropout_length_s)
            every_antenna = rng.uniform() < 0.5
            if scope == "all" or (scope == "any" and every_antenna):
                ports = tuple(self.ports)
            else:
                ports = tuple(self.geometry.pairs[int(rng.integers(len(self.geometry.pairs)))])
            self.dropouts.append((float(start), float(start + length), ports))

    def _blocked(self, t: NDArray[np.float64], antenna: NDArray[np.int64]) -> NDArray[np.bool_]:
        blocked = np.zeros(t.size, dtype=bool)
        for start, end, ports in self.dropouts:
            if end > (t[0] if t.size else 0.0):
                blocked |= (t >= start) & (t < end) & np.isin(antenna, ports)
        return blocked

    def _chunk(self):
        opt, rng = self.options, self._reader_rng
        t_a = self._t_s
        start, length, ports = self._dwells(min(t_a + CHUNK_S, self.duration_s))
        t_b = self._t_s
        self._new_dropouts(t_a, t_b)

        parts = []
        for tag in self.tags:
            counts = rng.poisson(opt.read_rate_hz * np.maximum(length - ANTENNA_SWITCH_S, 0.0))
            t = np.repeat(start + ANTENNA_SWITCH_S, counts) + rng.uniform(size=counts.sum()) * np.repeat(
                length - ANTENNA_SWITCH_S, counts
            )
            antenna = np.repeat(ports, counts)
            if tag.walk is not None:
                xy = tag.walk.position(t)
                tag_xyz = np.column_stack([xy, self._tag_height(tag, t)])
            else:
                tag_xyz = np.broadcast_to(tag.xyz, (t.size, 3)).copy()
            ant_xyz = np.array([self.antenna_xyz[p] for p in antenna]).reshape(-1, 3)
            distance = np.linalg.norm(tag_xyz - ant_xyz, axis=1)
            if opt.beam:
                gain = beam_gain(ant_xyz, np.array([self.boresight[p] for p in antenna]), tag_xyz)
            else:
                gain = np.ones(t.size)
            rssi = rssi_dbm(distance, gain, rng)
            decoded = rng.uniform(size=t.size) < read_probability(rssi)
            if tag.blocked_by_body:
                decoded &= ~self._blocked(t, antenna)
            t, antenna, tag_xyz, ant_xyz, rssi = t[decoded], antenna[decoded], tag_xyz[decoded], ant_xyz[decoded], rssi[decoded]
            freq = self._hops.frequency_at(t)
            offset = np.array([self.offsets_rad[(int(p), float(f))] for p, f in zip(antenna, freq)])
            offset = offset + np.array([self.offset_drift_rad_per_s[int(p)] for p in antenna]) * t
            clean = backscatter_phase(ant_xyz, tag_xyz, freq, self.scatterers) + offset if t.size else np.zeros(0)
            phase = report_phase(clean, rng, opt.phase_sigma_rad, opt.phase_wrap_rad, opt.random_pi)
            parts.append((t, np.full(t.size, tag.epc), antenna, tag_xyz, clean, phase, freq, rssi))

        t, epc, antenna, tag_xyz, clean, phase, freq, rssi = (np.concatenate(c) for c in zip(*parts))
        order = np.argsort(t, kind="stable")
        t_ns = self._to_ns(t[order])
        reads_truth = {
            "t_ns": t_ns,
            "epc": epc[order],
            "antenna": antenna[order].astype(np.int64),
            "tag_xyz": tag_xyz[order].reshape(-1, 3),
            "clean_phase_rad": clean[order],
        }
        reads = [
            {
                "t_ns": int(t_ns[j]),
                "epc": str(epc[i]),
                "antenna": int(antenna[i]),
                "phase_rad": float(phase[i]),
                "frequency_hz": float(freq[i]),
                "rssi_dbm": round(float(rssi[i]), 2),
                "doppler_hz": None,
            }
            for j, i in enumerate(order)
        ]

        k_end = math.ceil(t_b * opt.truth_rate_hz - 1e-9)
        t_truth = np.arange(self._truth_next, k_end) / opt.truth_rate_hz
        self._truth_next = max(self._truth_next, k_end)
        truth_ns = self._to_ns(t_truth)
        tracks: dict[str, dict[str, NDArray[Any]]] = {}
        truth_msgs: list[dict[str, Any]] = []
        for tag in self.tags:
            if tag.walk is None:
                continue
            xy = tag.walk.position(t_truth)
            z = self._tag_height(tag, t_truth)
            tracks[tag.epc] = {"t_ns": truth_ns, "x": xy[:, 0], "y": xy[:, 1], "z": z}
            truth_msgs.extend(
                {"t_ns": int(tn), "epc": tag.epc, "x": float(p[0]), "y": float(p[1]), "z": float(zz)}
                for tn, p, zz in zip(truth_ns, xy, z)
            )
        truth_msgs.sort(key=lambda m: m["t_ns"])
        return {TRUTH_TAG_POSITION: truth_msgs, READS: reads}, reads_truth, tracks


#: ``arrangement`` of ``simulate_fixed`` for an installation drawn at random per seed.
RANDOM_ARRANGEMENT = "random"


def _installation(
    arrangement: str | Geometry, seed: int, options: FixedOptions
) -> tuple[Geometry, dict[int, float] | None]:
    """The geometry to simulate and, for a random one, its antennas' boresights."""
    if isinstance(arrangement, Geometry):
        if options.pair_spacing_m is not None:
            raise SimulationError("pair_spacing_m respaces a built-in arrangement, not a given Geometry")
        return arrangement, None
    if arrangement == RANDOM_ARRANGEMENT:
        rng = np.random.default_rng(seeded_rng(seed, "fixed-installation"))
        spacing = PAIR_SPACING_RANGE_M if options.pair_spacing_m is None else (options.pair_spacing_m,) * 2
        return random_installation(rng, spacing, name=f"random-{int(seed)}", margin_m=MARGIN_M)
    geometry = antenna_arrangement(arrangement, antenna_height_m=options.antenna_height_m, tag_height_m=options.tag_height_m)
    if options.pair_spacing_m is not None:
        geometry = respaced(geometry, options.pair_spacing_m)
    return geometry, None


def simulate_fixed(
    path: str,
    seed: int,
    out: str | Path | None = None,
    *,
    arrangement: str | Geometry = "D",
    options: FixedOptions | None = None,
    keep_messages: bool = True,
    **overrides: Any,
) -> FixedSimulation:
    """Simulates a tag moving along ``path`` in front of fixed antenna pairs.

    Args:
        path: one of ``PATHS``: ``straight``, ``triangle``, ``random``, ``human``.
        seed: the random seed; the same seed gives byte-identical messages.
        out: the ``.mcap`` file to write (streamed, in time order), or ``None``.
        arrangement: ``A``-``D`` ([P2] Fig. 8; ``D`` is the paper's choice) built with
            ``options.antenna_height_m`` and ``options.tag_height_m`` (and respaced to
            ``options.pair_spacing_m`` if given), ``random`` for a room and antenna pairs
            drawn per seed (``installation.random_installation``: positions, heights,
            pair widths and aims; the setup carries the drawn geometry), or a ``Geometry``
            (its own tag plane is used).
        options: behaviour of tag and reader (``FixedOptions``).
        keep_messages: keep the messages (and per-read truth) in the result; pass ``False``
            with ``out`` for long recordings, which are then only streamed to the file.
        **overrides: ``FixedOptions`` fields to change, e.g. ``duration_s=3600``.

    Returns:
        The setup, the messages per topic, the truth and the message counts.

    Raises:
        SimulationError: unknown path or option, or a pair spacing for a given ``Geometry``.
        GeometryError: unknown arrangement.
    """
    if path not in PATHS:
        raise SimulationError(f"unknown fixed path {path!r}: use {', '.join(PATHS)}")
    opt = FixedOptions.with_overrides(options, overrides)
    geometry, boresight = _installation(arrangement, seed, opt)
    world = _FixedWorld(path, seed, geometry, opt, boresight)
    setup = world.setup()
    kept: Messages = {TRUTH_TAG_POSITION: [], READS: []}
    counts = {TRUTH_TAG_POSITION: 0, READS: 0}
    read_truth: list[dict[str, NDArray[Any]]] = []
    tracks: dict[str, list[dict[str, NDArray[Any]]]] = {}
    with ExitStack() as stack:
        # On an error, RecordingWriter removes the half-written file.
        writer = stack.enter_context(RecordingWriter(out, setup)) if out is not None else None
        if writer is not None:
            writer.declare(READS, TRUTH_TAG_POSITION)
        for messages, reads, chunk_tracks in world.chunks():
            for epc, track in chunk_tracks.items():
                tracks.setdefault(epc, []).append(track)
            for topic, msgs in messages.items():
                counts[topic] += len(msgs)
            if writer is not None:
                for _, topic, message in time_ordered(messages):
                    writer.write(topic, message)
            if keep_messages:
                read_truth.append(reads)
                for topic, msgs in messages.items():
                    kept[topic].extend(msgs)
    truth = world.truth(
        {epc: {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} for epc, parts in tracks.items()},
        {k: np.concatenate([r[k] for r in read_truth]) for k in read_truth[0]} if read_truth else {},
    )
    return FixedSimulation(setup, kept, truth, counts)
