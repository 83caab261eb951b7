"""Museum simulator: visitors carrying tags through the rooms of R readers ([P2] section IV-B).

The hall is a row of R rooms (``ROOM_LENGTH_M`` x ``ROOM_DEPTH_M``), joined by doorways in the
partitions between them; room k is watched by reader ``reader-{k+1}`` with two antenna pairs,
placed as ``fg_rfid.sim.installation`` places them (each pair on a wall of its room or up to
0.1 m behind it, no pair axis through the walked part of the hall, the two axes at 90 +- 10
degrees): one pair on a long wall with its axis along that wall, one on the room's left
partition (the hall's end wall for room 1) with its axis along the partition. The points
mirrored about that axis, which give the same phase difference, lie in the neighbouring
room, behind the pair (its back lobe, through the partition), where it hardly reads. Each
antenna faces its room; partitions take ``PARTITION_LOSS_DB`` off a link that passes through them, so
the readers' fields overlap through the doorways and, weakly, through the walls. Antenna ids
are installation-wide (reader k's ports 1-4 are ids 4k-3 .. 4k); the setup's ``antennas``
entries carry ``reader`` and ``reader_port``.

Visitors walk ``fixed``'s ``human`` path (``_PathMaker.tour``) between the exhibits of every
room, through the doorways. Each carries a tag.

The read rate is shared the way a Gen2 inventory shares it (EPC Gen2 v2.0.1, section 6.3.2.10
and Annex D). Each reader cycles its four antennas, dwelling 25-50 ms on each (1 ms to
switch). Within a dwell it runs inventory rounds: a Query opens 2^Q slots, every energised tag
whose session flag matches the target picks one at random; a slot is empty, single (RN16, ACK,
EPC: the read) or collided; Q follows the Q algorithm (Qfp -= C on an empty slot, += C on a
collision, a QueryAdjust when round(Qfp) changes; C = 0.5 below Q = 4, 0.3 below 7, else 0.1).
A read tag flips its session flag (session S0, whose flag is lost when the antenna switches
off, so every dwell starts afresh): it stays quiet while the reader inventories the other
tags, and only when a Q = 0 round finds nobody left does the reader turn to the other target
(dual-target search) and read the tags again. One tag alone is thus read back to back; in a
crowd, a dwell ends before every tag has had its turn, so a tag is read at most once a dwell
(but for the dwells where bodies leave only a few tags energised: 0.7 % of a tag's dwells
with 12 visitors, ``tests/sim/test_museum.py``).
Slot lengths come from the link timings of ``Gen2Link`` (Tari 25 us, 250 kHz, Miller 4,
pilot tone: a dense-reader mode).

A tag is energised in a dwell when its mean backscatter RSSI (``propagation``: distance, beam,
partitions) is within ``ENERGISED_MARGIN_DB`` of the reader's sensitivity and no body blocks
it; a single reply is decoded with the RSSI's ``read_probability``. Bodies block: each
visitor's own body hides its tag from one pair of the room it is in for 1.5-4 s at random
times (``dropouts_per_min``); any other visitor within ``BODY_RADIUS_M`` of the line of
sight blocks it in a dwell with probability ``BODY_BLOCK_PROBABILITY``, and one within
``BODY_RADIUS_M`` of a static tag shadows it for every antenna with ``TAG_SHADOW_PROBABILITY``
(visitors passing under a reference tag on a doorway's lintel).

Each reader has its own hop sequence, its own phase offsets per (antenna, channel) when
``random_offsets``, and its own clock. The recording's ``t_ns`` is the installation's one
clock, as an importer writes it; with ``reader_logs`` each reader's raw log is written as
sllurp JSON lines (``fg-rfid import sllurp``) on the reader's own clock (an offset of
seconds to hours, a drift of up to +-50 ppm), every line prefixed by the logging host's time
(NTP-synced to the installation's clock, a few ms of network latency), so that the merge of
the logs can be checked against the one-clock recording.

Conditions used by the museum comparisons::

    ideal:     fg-rfid simulate museum --visitors N --seed S --out F --channel-plan fixed --scatterers 0 --reference-tags 0
    realistic: fg-rfid simulate museum --visitors N --seed S --out F --channel-plan etsi --scatterers 2 --reference-tags K --random-offsets

(bodies block in both; ``--duration`` and ``--readers`` R as the experiment needs; K = max(1, R - 1), a
reference tag on every doorway, so that every reader reads one: offsets random per reader
cannot be calibrated for a reader that reads none.)

Everything is generated in time order, ``CHUNK_S`` at a time, and streamed to the file;
``keep_messages=False`` keeps nothing per read or per truth sample, so hundreds of visitors
for an hour need little memory.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import SimulationError
from fg_rfid.geometry import Area, Geometry
from fg_rfid.options import with_overrides
from fg_rfid.recording import READS, TRUTH_TAG_POSITION, RecordingWriter, Setup
from fg_rfid.signal import IMPINJ_PHASE_STEPS, TWO_PI, channel_plan
from fg_rfid.sim.fixed import ANTENNA_SWITCH_S, CHUNK_S, MARGIN_M, Messages, _PathMaker, _Walk, time_ordered
from fg_rfid.sim.installation import AIM_ERROR_DEG, ANTENNA_HEIGHT_M, MAX_AXIS_CHORD_M, MIN_AXIS_CROSSING_DEG, PAIR_SPACING_RANGE_M, axis_chord_m
from fg_rfid.sim.propagation import (
    CLOCK_START_NS,
    READER_SENSITIVITY_DBM,
    HopSchedule,
    Scatterers,
    backscatter_phase,
    beam_gain,
    mean_rssi_dbm,
    random_epc,
    read_probability,
    report_phase,
    seeded_rng,
)

#: One room of the row: length along the row (x) and depth (y), in metres.
ROOM_LENGTH_M = 4.5
ROOM_DEPTH_M = 4.0
#: Width of the doorway in the middle of each partition.
DOOR_WIDTH_M = 1.2
#: Loss of a link through a partition (plasterboard and exhibit panels), in dB.
PARTITION_LOSS_DB = 6.0
#: A tag is energised when its mean RSSI is at most this far below the reader's sensitivity.
ENERGISED_MARGIN_DB = 6.0
#: Another visitor this close to a line of sight (in the plane) may block it ...
BODY_RADIUS_M = 0.3
#: ... with this probability in a dwell.
BODY_BLOCK_PROBABILITY = 0.2
#: A body this close to a tag (in the plane) shadows it for every antenna with this probability.
TAG_SHADOW_PROBABILITY = 0.9
#: Height of the visitors' tags, and of the reference tags on the doorways' lintels.
TAG_HEIGHT_M = 1.0
LINTEL_HEIGHT_M = 2.1
#: The antennas' heights are drawn in ``ANTENNA_HEIGHT_M``; a pair's axis is off its wall's
#: direction by up to this angle (so the two axes cross at 80-100 degrees).
AXIS_TILT_DEG = 5.0
#: Reader names.
READER_NAME = "reader-{}"
#: Largest Q of Gen2.
MAX_Q = 15


@dataclass(frozen=True)
class Gen2Link:
    """The link timings of a Gen2 reader mode (EPC Gen2 v2.0.1 section 6.3.1, Table 6.16).

    Defaults: Tari 25 us with data-1 = 2 Tari (RTcal 75 us), TRcal = DR / BLF with DR = 64/3,
    backscatter at 250 kHz in Miller 4 with the 16-cycle pilot tone: a dense-reader mode,
    giving a read (empty, single, collided slot) in about 4.3 ms (0.38 ms, 1.0 ms).

    Attributes:
        tari_s: the reader's data-0 length.
        data1_tari: data-1 length in Tari (1.5-2).
        blf_hz: the tag's backscatter link frequency.
        miller: subcarrier cycles per bit (1 = FM0, 2, 4, 8).
        pilot_tone: the tag sends the 16-cycle pilot tone (TRext = 1).
        epc_bits: the EPC length; the reply adds PC and CRC-16.
        t2_tpri: T2 (tag reply to next command) and T3 (wait after no reply) in periods of the BLF.
    """

    tari_s: float = 25e-6
    data1_tari: float = 2.0
    blf_hz: float = 250e3
    miller: int = 4
    pilot_tone: bool = True
    epc_bits: int = 96
    t2_tpri: float = 10.0

    @property
    def rtcal_s(self) -> float:
        return self.tari_s * (1.0 + self.data1_tari)

    def command_s(self, bits: int, preamble: bool = False) -> float:
        """A reader command of ``bits`` bits (half data-0, half data-1) after its frame-sync
        (delimiter 12.5 us, data-0, RTcal) or, for a Query, its preamble (frame-sync + TRcal)."""
        sync = 12.5e-6 + self.tari_s + self.rtcal_s + ((64.0 / 3.0) / self.blf_hz if preamble else 0.0)
        return sync + bits * 0.5 * self.rtcal_s

    def reply_s(self, bits: int) -> float:
        """A tag reply of ``bits`` bits: pilot tone, 6-symbol preamble, the bits and the dummy 1."""
        symbols = (16 if self.pilot_tone else 4) + 6 + bits + 1
        return symbols * self.miller / self.blf_hz

    @property
    def t1_s(self) -> float:
        return max(self.rtcal_s, 10.0 / self.blf_hz)

    @property
    def t2_s(self) -> float:
        return self.t2_tpri / self.blf_hz

    @property
    def query_s(self) -> float:
        return self.command_s(22, preamble=True)

    @property
    def query_adjust_s(self) -> float:
        return self.command_s(9)

    @property
    def query_rep_s(self) -> float:
        return self.command_s(4)

    @property
    def empty_s(self) -> float:
        """An empty slot after its command: T1 + T3."""
        return self.t1_s + self.t2_s

    @property
    def collided_s(self) -> float:
        """A collided slot after its command: T1, the garbled RN16, T2."""
        return self.t1_s + self.reply_s(16) + self.t2_s

    @property
    def read_delay_s(self) -> float:
        """From the end of a slot's command to the end of the EPC reply of a single tag."""
        return self.collided_s + self.command_s(18) + self.t1_s + self.reply_s(16 + self.epc_bits + 16)

    @property
    def single_s(self) -> float:
        """A single slot after its command: RN16, ACK, PC + EPC + CRC-16, T2."""
        return self.read_delay_s + self.t2_s


def q_step(q_fp: float, q: int, outcome: int) -> float:
    """Annex D's Q algorithm: ``Qfp`` after a slot that was empty (0), single (1) or collided (2).

    C is larger at small Q, where each step matters more (Annex D: 0.1 < C < 0.5)."""
    c = 0.5 if q < 4 else 0.3 if q < 7 else 0.1
    if outcome == 0:
        return max(0.0, q_fp - c)
    if outcome == 2:
        return min(float(MAX_Q), q_fp + c)
    return q_fp


@dataclass(frozen=True)
class MuseumOptions:
    """The installation, the visitors and the readers. Defaults: the ideal conditions
    (one carrier, no multipath, calibrated offsets), bodies blocking.

    Attributes:
        duration_s: length of the recording.
        readers: number of readers (rooms).
        channel_plan: ``fixed`` (one carrier, ``frequency_hz``), ``etsi`` or ``fcc``.
        frequency_hz: the carrier of the ``fixed`` plan.
        scatterers: point scatterers (multipath) in and around the hall.
        scatterer_strength: largest reflection coefficient of a scatterer.
        reference_tags: static tags at known places (listed in the setup), on the lintels of
            the doorways (the hall's end walls for one reader), so that two readers read them
            and visitors passing under them shadow them for both at once (what aligns the
            readers' clocks when their logs have no host times); they share the slots with
            the visitors' tags.
        random_offsets: every (antenna, carrier) gets a random phase offset in ``[0, 2 pi)``;
            ``False`` leaves them at 0 (a calibrated installation).
        phase_sigma_rad: phase noise ([P2] eq. 2).
        phase_wrap_rad: the readers' phase wrap, ``2 pi`` (sllurp logs cannot carry ``pi``).
        antenna_dwell_s: ``(shortest, longest)`` dwell on one antenna.
        dropouts_per_min: rate of each visitor's own body hiding its tag from one pair.
        dropout_length_s: ``(shortest, longest)`` such dropout.
        other_bodies_block: other visitors near a line of sight block it.
        speed_m_s: walking speed; ``None`` draws one per leg in 0.5-1.0 m/s.
        initial_q: the readers' Q at the start (Impinj readers start at 4).
        link: the readers' Gen2 link timings.
        clock_offset_s: ``(smallest, largest)`` offset of a reader's clock (either sign).
        clock_drift_ppm: largest drift of a reader's clock (either sign).
        truth_rate_hz: rate of ``/truth/tag_position`` per visitor.
    """

    duration_s: float = 60.0
    readers: int = 2
    channel_plan: str = "fixed"
    frequency_hz: float = 866.9e6
    scatterers: int = 0
    scatterer_strength: float = 0.3
    reference_tags: int = 0
    random_offsets: bool = False
    phase_sigma_rad: float = 0.1
    phase_wrap_rad: float = TWO_PI
    antenna_dwell_s: tuple[float, float] = (0.025, 0.05)
    dropouts_per_min: float = 3.0
    dropout_length_s: tuple[float, float] = (1.5, 4.0)
    other_bodies_block: bool = True
    speed_m_s: float | None = None
    initial_q: float = 4.0
    link: Gen2Link = field(default_factory=Gen2Link)
    clock_offset_s: tuple[float, float] = (2.0, 3.0 * 3600.0)
    clock_drift_ppm: float = 50.0
    truth_rate_hz: float = 20.0

    def __post_init__(self) -> None:
        if self.duration_s <= 0:
            raise SimulationError("duration_s must be positive")
        if not 1 <= self.readers <= 64:
            raise SimulationError(f"readers must be 1-64, not {self.readers!r}")
        if self.channel_plan not in ("fixed", "etsi", "fcc"):
            raise SimulationError(f"unknown channel plan {self.channel_plan!r}: use fixed, etsi or fcc")
        if not math.isclose(self.phase_wrap_rad, TWO_PI):
            raise SimulationError("the museum's readers report phase in [0, 2 pi): phase_wrap_rad must be 2*pi")
        if self.scatterers < 0 or self.reference_tags < 0 or self.dropouts_per_min < 0:
            raise SimulationError("scatterers, reference_tags and dropouts_per_min must be >= 0")
        lo, hi = self.antenna_dwell_s
        if not 0.002 < lo <= hi:
            raise SimulationError("antenna_dwell_s must be (shortest, longest) with 2 ms < shortest <= longest")
        lo, hi = self.dropout_length_s
        if not 0.0 < lo <= hi:
            raise SimulationError("dropout_length_s must be (shortest, longest) with 0 < shortest <= longest")
        if self.speed_m_s is not None and not 0.05 <= self.speed_m_s <= 3.0:
            raise SimulationError("speed_m_s must be a walking speed, 0.05-3 m/s")
        if not 0.0 <= self.initial_q <= MAX_Q:
            raise SimulationError(f"initial_q must be in 0-{MAX_Q}")
        lo, hi = self.clock_offset_s
        if not 0.0 <= lo <= hi or self.clock_drift_ppm < 0:
            raise SimulationError("clock_offset_s must be (smallest, largest) >= 0 and clock_drift_ppm >= 0")
        if self.truth_rate_hz <= 0:
            raise SimulationError("truth_rate_hz must be positive")

    @classmethod
    def with_overrides(cls, options: MuseumOptions | None, overrides: dict[str, Any]) -> MuseumOptions:
        """``options`` (or the defaults) with the named fields replaced.

        Raises:
            SimulationError: an override names no option.
        """
        return with_overrides(cls, options, overrides, "museum", SimulationError)


@dataclass(frozen=True)
class ReaderTruth:
    """One reader of the installation, as its raw log sees the world.

    Attributes:
        name: ``reader-k``.
        antennas: reader port -> installation-wide antenna id.
        clock_offset_ns: the reader's clock minus the installation's at the recording's start.
        clock_drift: the reader's clock rate minus 1 (``50e-6`` is 50 ppm fast).
        host_offset_ns: the logging host's clock minus the installation's (NTP error).
    """

    name: str
    antennas: dict[int, int]
    clock_offset_ns: int
    clock_drift: float
    host_offset_ns: int

    def reader_time_ns(self, t_ns: NDArray[np.int64], t0_ns: int) -> NDArray[np.int64]:
        """The reader's clock at installation times ``t_ns`` (the recording starts at ``t0_ns``)."""
        t = np.asarray(t_ns, dtype=np.int64)
        return t + self.clock_offset_ns + np.round((t - t0_ns) * self.clock_drift).astype(np.int64)


@dataclass
class MuseumTruth:
    """The ground truth of a museum simulation (never seen by estimators).

    Attributes:
        geometry: every antenna (installation-wide ids), the 2R pairs, the hall.
        t0_ns: the installation's clock at the start.
        readers: the readers, in order.
        visitors: the visitors' EPCs.
        reference_tags: EPC -> (x, y, z).
        boresight_rad: antenna id -> heading of its beam.
        offsets_rad: (antenna id, carrier in Hz) -> phase offset.
        scatterers: the point scatterers.
        exhibits: (x, y) of every exhibit.
        tracks: EPC -> ``{"t_ns", "x", "y", "z"}`` at ``truth_rate_hz`` (kept messages only).
        dwells: reader name -> ``{"start_ns", "end_ns", "antenna"}`` of every dwell (kept
            messages only).
        dropouts: ``(epc, start_ns, end_ns, antenna ids)`` of every own-body dropout (kept
            messages only).
    """

    geometry: Geometry
    t0_ns: int
    readers: list[ReaderTruth]
    visitors: list[str]
    reference_tags: dict[str, tuple[float, float, float]]
    boresight_rad: dict[int, float]
    offsets_rad: dict[tuple[int, float], float]
    scatterers: Scatterers
    exhibits: list[tuple[float, float]]
    tracks: dict[str, dict[str, NDArray[Any]]] = field(default_factory=dict)
    dwells: dict[str, dict[str, NDArray[Any]]] = field(default_factory=dict)
    dropouts: list[tuple[str, int, int, tuple[int, ...]]] = field(default_factory=list)

    def position_at(self, epc: str, t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        """A visitor's (x, y, z), shape (n, 3), at times ``t_ns``, from its track (kept messages)."""
        track = self.tracks[epc]
        t, q = track["t_ns"].astype(float), np.asarray(t_ns, dtype=float)
        return np.stack([np.interp(q, t, track[k]) for k in ("x", "y", "z")], axis=1)


@dataclass
class MuseumSimulation:
    """A simulated museum recording: setup, messages per topic (empty unless kept), truth,
    messages per topic written, and each reader's raw log (``reader_logs``)."""

    setup: Setup
    messages: Messages
    truth: MuseumTruth
    counts: dict[str, int]
    reader_logs: dict[str, Path] = field(default_factory=dict)


class _Hall:
    """The row of rooms: walls, doorways, walked boxes, exhibits, and visitors' routes."""

    def __init__(self, rooms: int, rng: np.random.Generator):
        self.rooms = rooms
        self.area = Area(0.0, rooms * ROOM_LENGTH_M, 0.0, ROOM_DEPTH_M)
        #: x of the partitions between rooms k-1 and k, k = 1 .. rooms-1.
        self.partitions = np.arange(1, rooms) * ROOM_LENGTH_M
        self.door = (0.5 * (ROOM_DEPTH_M - DOOR_WIDTH_M), 0.5 * (ROOM_DEPTH_M + DOOR_WIDTH_M))
        self.exhibits: list[NDArray[np.float64]] = []
        for k in range(rooms):
            lo, hi = self.box(k)
            for fx, wall in ((rng.uniform(0.1, 0.4), 0), (rng.uniform(0.6, 0.9), 0), (rng.uniform(0.1, 0.4), 1), (rng.uniform(0.6, 0.9), 1)):
                self.exhibits.append(np.array([lo[0] + fx * (hi[0] - lo[0]), lo[1] if wall == 0 else hi[1]]))

    def viewing_place(self, rng: np.random.Generator, exhibit: NDArray[np.float64]) -> NDArray[np.float64]:
        """Where a visitor stands to look at ``exhibit`` (on a long wall): up to 0.7 m to
        either side of it and 0.5-1.2 m in front, so that visitors at one exhibit stand apart."""
        out = 1.0 if exhibit[1] < 0.5 * ROOM_DEPTH_M else -1.0
        lo, hi = self.box(self.room_of(exhibit))
        spot = exhibit + np.array([rng.uniform(-0.7, 0.7), out * rng.uniform(0.5, 1.2)])
        return np.clip(spot, lo, hi)

    def box(self, room: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The walked part of ``room``: the room less ``MARGIN_M`` along every wall."""
        x0 = room * ROOM_LENGTH_M
        return np.array([x0 + MARGIN_M, MARGIN_M]), np.array([x0 + ROOM_LENGTH_M - MARGIN_M, ROOM_DEPTH_M - MARGIN_M])

    def walked_areas(self) -> list[Area]:
        return [Area(lo[0], hi[0], lo[1], hi[1]) for lo, hi in (self.box(k) for k in range(self.rooms))]

    def room_of(self, xy: NDArray[np.float64]) -> int:
        return int(np.clip(xy[0] // ROOM_LENGTH_M, 0, self.rooms - 1))

    def centre(self, room: int) -> NDArray[np.float64]:
        return np.array([(room + 0.5) * ROOM_LENGTH_M, 0.5 * ROOM_DEPTH_M])

    def route(self, rng: np.random.Generator, here: NDArray[np.float64], there: NDArray[np.float64]) -> list[NDArray[np.float64]]:
        """Waypoints from ``here`` to ``there``: a point on each side of every doorway between."""
        a, b = self.room_of(here), self.room_of(there)
        step = 1 if b > a else -1
        points = []
        for k in range(a, b, step):
            x = (k + 1 if step > 0 else k) * ROOM_LENGTH_M
            y = float(rng.uniform(self.door[0] + 0.2, self.door[1] - 0.2))
            points.extend([np.array([x - step * 0.4, y]), np.array([x + step * 0.4, y])])
        return points

    def partitions_crossed(self, a_xy: NDArray[np.float64], t_xy: NDArray[np.float64]) -> NDArray[np.int64]:
        """How many partitions (outside their doorways) the segments antenna -> tag pass through.

        ``a_xy`` are the antennas' positions moved onto the face of their room's wall, so that
        an antenna on a partition does not count its own wall."""
        count = np.zeros(np.broadcast_shapes(a_xy.shape, t_xy.shape)[:-1], dtype=np.int64)
        ax, ay, tx, ty = a_xy[..., 0], a_xy[..., 1], t_xy[..., 0], t_xy[..., 1]
        for x in self.partitions:
            crosses = (np.minimum(ax, tx) < x) & (np.maximum(ax, tx) > x)
            with np.errstate(divide="ignore", invalid="ignore"):
                y = ay + (x - ax) * (ty - ay) / (tx - ax)
            count += crosses & ((y < self.door[0]) | (y > self.door[1]))
        return count


def _pairs_of_room(hall: _Hall, room: int, rng: np.random.Generator) -> list[tuple[NDArray[np.float64], float, float]]:
    """The two pairs of ``room``: ``(centre xyz, axis angle, width)``, on a long wall and on the
    room's left partition, drawn until they meet ``installation``'s rules."""
    x0 = room * ROOM_LENGTH_M
    walked = hall.walked_areas()
    lower_wall = room % 2 == 0  # alternate, so that neighbouring rooms' pairs face each other less
    for _ in range(10_000):
        behind = rng.uniform(0.0, 0.1, 2)
        wall_y = -behind[0] if lower_wall else ROOM_DEPTH_M + behind[0]
        long_pair = np.array([x0 + rng.uniform(0.45, 0.8) * ROOM_LENGTH_M, wall_y])
        # On the partition's solid part, on the side away from the long wall's pair.
        side_y = rng.uniform(hall.door[1] + 0.3, ROOM_DEPTH_M - 0.4) if lower_wall else rng.uniform(0.4, hall.door[0] - 0.3)
        side_pair = np.array([x0 - behind[1], side_y])
        tilt = np.radians(rng.uniform(-AXIS_TILT_DEG, AXIS_TILT_DEG, 2))
        axes = (float(tilt[0]), float(0.5 * math.pi + tilt[1]))
        if any(axis_chord_m(c, a, w) > MAX_AXIS_CHORD_M for c, a in zip((long_pair, side_pair), axes) for w in walked):
            continue
        crossing = abs(math.degrees(axes[0] - axes[1])) % 180.0
        if min(crossing, 180.0 - crossing) >= MIN_AXIS_CROSSING_DEG:
            break
    else:  # pragma: no cover - the tilts keep the axes at 80-100 degrees
        raise SimulationError(f"no antenna pairs for room {room + 1} met the constraints in 10000 draws")
    heights = rng.uniform(*ANTENNA_HEIGHT_M, 2)
    widths = rng.uniform(*PAIR_SPACING_RANGE_M, 2)
    return [(np.array([*c, z]), a, w) for c, a, z, w in zip((long_pair, side_pair), axes, heights, widths)]


@dataclass
class _Reader:
    """One reader's state while it inventories: antennas, hops, offsets, clock, Q per antenna."""

    truth: ReaderTruth
    ids: list[int]
    rng: np.random.Generator
    hops: HopSchedule
    q_fp: dict[int, float]
    t_s: float = 0.0
    next_antenna: int = 0
    pending: list[dict[str, Any]] = field(default_factory=list)
    log_lines: list[tuple[int, str]] = field(default_factory=list)
    last_host_ns: int = 0


@dataclass
class _Dropouts:
    """One visitor's own-body dropouts, drawn lazily in time order."""

    rng: np.random.Generator
    horizon_s: float = 0.0
    intervals: list[tuple[float, float, tuple[int, ...]]] = field(default_factory=list)


class _MuseumWorld:
    """Generates a museum recording chunk by chunk, in time order."""

    def __init__(self, visitors: int, seed: int, options: MuseumOptions, write_logs: bool):
        self.seed, self.options, self.write_logs = int(seed), options, write_logs
        opt = options
        hall_rng, world_rng, path_rng, reader_rng, dropout_rng, clock_rng = (
            np.random.default_rng(s) for s in seeded_rng(seed, "museum", str(opt.readers)).spawn(6)
        )
        self.t0_ns = CLOCK_START_NS + int(world_rng.integers(0, 86_400 * 10**9))
        self.hall = _Hall(opt.readers, hall_rng)
        antennas: dict[int, tuple[float, float, float]] = {}
        self.boresight: dict[int, float] = {}
        self.face_xy: dict[int, NDArray[np.float64]] = {}
        pairs: list[tuple[int, int]] = []
        for room in range(opt.readers):
            centre = self.hall.centre(room)
            lo, hi = room * ROOM_LENGTH_M, (room + 1) * ROOM_LENGTH_M
            for k, (mid, axis, width) in enumerate(_pairs_of_room(self.hall, room, hall_rng)):
                half = 0.5 * width * np.array([math.cos(axis), math.sin(axis), 0.0])
                ids = (4 * room + 2 * k + 1, 4 * room + 2 * k + 2)
                for antenna, xyz in zip(ids, (mid - half, mid + half)):
                    antennas[antenna] = tuple(float(v) for v in xyz)
                    aim = math.atan2(centre[1] - xyz[1], centre[0] - xyz[0])
                    self.boresight[antenna] = aim + math.radians(hall_rng.uniform(-AIM_ERROR_DEG, AIM_ERROR_DEG))
                    self.face_xy[antenna] = np.array([np.clip(xyz[0], lo, hi), np.clip(xyz[1], 0.0, ROOM_DEPTH_M)])
                pairs.append(ids)
        self.geometry = Geometry(
            antennas=antennas, pairs=tuple(pairs), area=self.hall.area, tag_height_m=TAG_HEIGHT_M,
            frequency_hz=opt.frequency_hz, name=f"museum-{opt.readers}-rooms-{self.seed}",
        )
        self.antenna_xyz = {a: np.asarray(xyz) for a, xyz in antennas.items()}

        self.visitor_epcs = [random_epc(world_rng) for _ in range(visitors)]
        self.walks: list[_Walk] = []
        for rng in (np.random.default_rng(s) for s in seeded_rng(seed, "museum-visitors").spawn(visitors)):
            maker = _PathMaker(self.geometry, rng, opt.speed_m_s)
            room = int(rng.integers(opt.readers))
            lo, hi = self.hall.box(room)
            start = lo + rng.uniform(0.0, 1.0, 2) * (hi - lo)
            legs = maker.tour(
                self.hall.exhibits, start, lambda a, b, rng=rng: self.hall.route(rng, a, b),
                lambda p: self.hall.centre(self.hall.room_of(p)), lambda p: self.hall.box(self.hall.room_of(p)),
                lambda p, rng=rng: self.hall.viewing_place(rng, p),
            )
            self.walks.append(_Walk(start, legs, rng, 0.02))
        self._dropouts = [_Dropouts(np.random.default_rng(s)) for s in np.random.SeedSequence(dropout_rng.integers(2**63)).spawn(visitors)]
        self.dropout_log: list[tuple[str, int, int, tuple[int, ...]]] = []
        self.reference_tags: dict[str, tuple[float, float, float]] = {}
        for k in range(opt.reference_tags):
            self.reference_tags[random_epc(world_rng)] = self._reference_place(k, world_rng)
        self.epcs = [*self.visitor_epcs, *self.reference_tags]
        self.static_xyz = np.array(list(self.reference_tags.values())).reshape(-1, 3)

        plan = channel_plan(opt.channel_plan, opt.frequency_hz)
        self.plan = plan
        draws = world_rng.uniform(0.0, TWO_PI, (len(antennas), len(plan.frequencies_hz)))
        self.offsets_rad = {
            (a, float(f)): float(draws[i, j]) if opt.random_offsets else 0.0
            for i, a in enumerate(sorted(antennas))
            for j, f in enumerate(plan.frequencies_hz)
        }
        a = self.hall.area
        self.scatterers = (
            Scatterers.random(world_rng, opt.scatterers, (a.x_min - 1.0, a.x_max + 1.0, a.y_min - 1.0, a.y_max + 1.0), strength=opt.scatterer_strength)
            if opt.scatterers
            else Scatterers.none()
        )
        self.readers: list[_Reader] = []
        for room, rng in enumerate(np.random.default_rng(s) for s in np.random.SeedSequence(reader_rng.integers(2**63)).spawn(opt.readers)):
            ids = list(range(4 * room + 1, 4 * room + 5))
            sign = clock_rng.choice((-1, 1))
            truth = ReaderTruth(
                name=READER_NAME.format(room + 1),
                antennas={port: antenna for port, antenna in zip(range(1, 5), ids)},
                clock_offset_ns=int(sign * clock_rng.uniform(*opt.clock_offset_s) * 1e9),
                clock_drift=float(clock_rng.uniform(-opt.clock_drift_ppm, opt.clock_drift_ppm) * 1e-6),
                host_offset_ns=int(clock_rng.normal(0.0, 0.3e6)),
            )
            self.readers.append(_Reader(truth, ids, rng, HopSchedule(plan, rng), {i: opt.initial_q for i in ids}))
        self.latency_rng = clock_rng
        link = opt.link
        self._slot_s = (
            link.query_s, link.query_adjust_s, link.query_rep_s, link.empty_s, link.collided_s, link.single_s, link.read_delay_s,
        )
        self._dwell_log: dict[str, list[tuple[NDArray[np.int64], ...]]] = {}
        self.keep_truth = False
        self._truth_next = 0
        self._t_s = 0.0

    def _reference_place(self, k: int, rng: np.random.Generator) -> tuple[float, float, float]:
        """Reference tag ``k``: on the lintel of a doorway (partitions taken in turn), where two
        readers read it and every visitor passing under it shadows it for both; on the
        hall's end walls when there is one reader."""
        if not self.hall.partitions.size:
            x = 0.0 if k % 2 == 0 else self.hall.area.x_max
            return x, float(rng.uniform(0.3, 0.7) * ROOM_DEPTH_M), TAG_HEIGHT_M
        x = float(self.hall.partitions[k % self.hall.partitions.size])
        y = 0.5 * ROOM_DEPTH_M + rng.uniform(-0.2, 0.2)
        return x, float(y), LINTEL_HEIGHT_M

    def setup(self) -> Setup:
        g = self.geometry.to_dict()
        reader_of = {a: (r.truth.name, port) for r in self.readers for port, a in r.truth.antennas.items()}
        antennas = [{**entry, "reader": reader_of[entry["port"]][0], "reader_port": reader_of[entry["port"]][1]} for entry in g["antennas"]]
        return Setup(
            mode="fixed",
            antennas=antennas,
            antenna_pairs=g["pairs"],
            area=g["area"],
            tag_height_m=TAG_HEIGHT_M,
            hop_table_hz=[float(f) for f in self.plan.frequencies_hz],
            reference_tags=[{"epc": e, "x": x, "y": y, "z": z} for e, (x, y, z) in self.reference_tags.items()] or None,
            extra={
                "geometry_name": self.geometry.name,
                "simulator": "fg_rfid.sim.museum",
                "visitors": str(len(self.visitor_epcs)),
                "readers": json.dumps([r.truth.name for r in self.readers]),
                "seed": str(self.seed),
            },
        )

    def truth(self) -> MuseumTruth:
        return MuseumTruth(
            geometry=self.geometry, t0_ns=self.t0_ns, readers=[r.truth for r in self.readers],
            visitors=list(self.visitor_epcs), reference_tags=dict(self.reference_tags),
            boresight_rad=dict(self.boresight), offsets_rad=dict(self.offsets_rad), scatterers=self.scatterers,
            exhibits=[(float(p[0]), float(p[1])) for p in self.hall.exhibits],
        )

    def _to_ns(self, t_s: NDArray[np.float64]) -> NDArray[np.int64]:
        return self.t0_ns + np.round(np.asarray(t_s) * 1e9).astype(np.int64)

    # -- bodies ----------------------------------------------------------------------------

    def _draw_dropouts(self, t_end_s: float) -> None:
        """Each visitor's own-body dropouts up to ``t_end_s``; each hides the tag from one pair
        of the room the visitor is in when it starts."""
        opt = self.options
        rate = opt.dropouts_per_min / 60.0
        for epc, walk, d in zip(self.visitor_epcs, self.walks, self._dropouts):
            if rate <= 0 or d.horizon_s >= t_end_s:
                continue
            starts = np.sort(d.rng.uniform(d.horizon_s, t_end_s, d.rng.poisson(rate * (t_end_s - d.horizon_s))))
            d.horizon_s = t_end_s
            if not starts.size:
                continue
            rooms = [self.hall.room_of(p) for p in walk.position(starts)]
            for start, room in zip(starts, rooms):
                pair = self.geometry.pairs[2 * room + int(d.rng.integers(2))]
                end = float(start + d.rng.uniform(*opt.dropout_length_s))
                d.intervals.append((float(start), end, pair))
                if self.keep_truth:
                    self.dropout_log.append((epc, int(self._to_ns(start)), int(self._to_ns(end)), pair))

    def _own_body(self, start_s: NDArray[np.float64], end_s: NDArray[np.float64], antenna: NDArray[np.int64]) -> NDArray[np.bool_]:
        """(visitors, dwells): the visitor's own body hides its tag from the dwell's antenna
        during some of the dwell (then for all of it: the tag is not energised)."""
        blocked = np.zeros((len(self.walks), start_s.size), dtype=bool)
        for v, d in enumerate(self._dropouts):
            d.intervals = [iv for iv in d.intervals if iv[1] > start_s[0] - 1.0]
            for start, end, ids in d.intervals:
                blocked[v] |= (start_s < end) & (end_s > start) & np.isin(antenna, ids)
        return blocked

    def _other_bodies(self, rng: np.random.Generator, ant_xy: NDArray[np.float64], tag_xy: NDArray[np.float64], candidates: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """(tags, dwells): another visitor near the line of sight or at the tag blocks it (module
        docstring); only ``candidates`` are looked at."""
        blocked = np.zeros(candidates.shape, dtype=bool)
        n_visitors = len(self.walks)
        if not self.options.other_bodies_block or n_visitors < 1:
            return blocked
        tags, dwells = np.nonzero(candidates)
        # In blocks, so that (links x visitors) stays small with hundreds of visitors; single
        # precision is plenty for tens of centimetres.
        body_xy = tag_xy[:n_visitors].astype(np.float32)
        for lo in range(0, tags.size, 4096):
            tag, dwell = tags[lo : lo + 4096], dwells[lo : lo + 4096]
            a = ant_xy[dwell].astype(np.float32)  # (m, 2)
            seg = tag_xy[tag, dwell].astype(np.float32) - a
            length2 = np.maximum(seg[:, 0] ** 2 + seg[:, 1] ** 2, 1e-9)[:, None]
            rel_x = body_xy[:, dwell, 0].T - a[:, :1]  # (m, visitors)
            rel_y = body_xy[:, dwell, 1].T - a[:, 1:]
            along = rel_x * seg[:, :1] + rel_y * seg[:, 1:]
            across = rel_x * seg[:, 1:] - rel_y * seg[:, :1]
            # A body between the two (one behind the antenna or beyond the tag is no obstacle) ...
            near = (along > 0.0) & (along < length2) & (across**2 < BODY_RADIUS_M**2 * length2)
            chance = np.full(near.shape, BODY_BLOCK_PROBABILITY, dtype=np.float32)
            # ... or at a static tag, which it detunes and shadows for every antenna at once (the
            # simulated visitors walk through each other, real bodies keep more than
            # BODY_RADIUS_M apart: no such rule for a carried tag).
            static = np.flatnonzero(tag >= n_visitors)
            if static.size:
                at_tag = (rel_x[static] - seg[static, :1]) ** 2 + (rel_y[static] - seg[static, 1:]) ** 2 < BODY_RADIUS_M**2
                near[static] |= at_tag
                chance[static] = np.where(at_tag, TAG_SHADOW_PROBABILITY, BODY_BLOCK_PROBABILITY)
            own = np.flatnonzero(tag < n_visitors)
            near[own, tag[own]] = False  # a visitor's own body is the dropouts' business
            hits = np.zeros(near.shape, dtype=bool)
            hits[near] = rng.uniform(size=int(near.sum())) < chance[near]
            blocked[tag, dwell] = hits.any(axis=1)
        return blocked

    # -- the inventory -----------------------------------------------------------------------

    def _dwells(self, reader: _Reader, t_end_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """``reader``'s dwells from its present time until one ends at or after ``t_end_s``."""
        lo, hi = self.options.antenna_dwell_s
        n = int((t_end_s - reader.t_s) / lo) + 2
        length = reader.rng.uniform(lo, hi, n)
        start = reader.t_s + np.concatenate([[0.0], np.cumsum(length)[:-1]])
        keep = start < t_end_s
        start, length = start[keep], length[keep]
        antenna = np.asarray(reader.ids)[(reader.next_antenna + np.arange(start.size)) % len(reader.ids)]
        reader.next_antenna = (reader.next_antenna + start.size) % len(reader.ids)
        reader.t_s = float(start[-1] + length[-1])
        return start, length, antenna

    def _positions(self, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """(tags, len(t_s), 3): every visitor's and reference tag's position at ``t_s``."""
        out = np.empty((len(self.epcs), t_s.size, 3))
        for v, walk in enumerate(self.walks):
            out[v, :, :2] = walk.position(t_s)
            out[v, :, 2] = TAG_HEIGHT_M
        out[len(self.walks):] = self.static_xyz[:, None, :]
        return out

    def _inventory(self, reader: _Reader, t0: float, t1: float, antenna: int, tags: NDArray[np.int64], p_decode: NDArray[np.float64]) -> tuple[list[float], list[int]]:
        """One dwell's Gen2 inventory: the times and tags of its reads (module docstring)."""
        query, query_adjust, query_rep, empty, collided, single, read_delay = self._slot_s
        rng = reader.rng
        reads_t: list[float] = []
        reads_tag: list[int] = []
        flipped = [False] * tags.size  # session flag B
        p = p_decode.tolist()
        target_b = False
        q_fp = reader.q_fp[antenna]
        command = query
        t = t0
        while True:
            q = int(math.floor(q_fp + 0.5))
            population = [k for k in range(tags.size) if flipped[k] == target_b]
            picks = rng.integers(0, 1 << q, len(population)).tolist()
            in_slot: dict[int, list[int]] = {}
            for k, slot in zip(population, picks):
                in_slot.setdefault(slot, []).append(k)
            replies = 0
            adjusted = False
            for slot in range(1 << q):
                head = command if slot == 0 else query_rep
                here = in_slot.get(slot, ())
                if not here:
                    outcome, tail = 0, empty
                elif len(here) == 1 and rng.random() < p[here[0]]:
                    outcome, tail = 1, single
                else:  # a collision, or one reply the reader could not decode
                    outcome, tail = 2, collided
                if t + head + tail > t1:  # the dwell ends: the reader switches antenna mid-slot
                    reader.q_fp[antenna] = q_fp
                    return reads_t, reads_tag
                if outcome == 1:
                    reads_t.append(t + head + read_delay)
                    reads_tag.append(int(tags[here[0]]))
                    flipped[here[0]] = not target_b
                replies += outcome > 0
                t += head + tail
                q_fp = q_step(q_fp, q, outcome)
                if int(math.floor(q_fp + 0.5)) != q:
                    adjusted = True
                    break
            command = query_adjust if adjusted else query
            if not adjusted and q == 0 and replies == 0:
                target_b = not target_b  # nobody left with this target: dual-target search turns

    def _reader_chunk(self, reader: _Reader, t_end_s: float) -> None:
        """Runs ``reader`` until a dwell ends at or after ``t_end_s``; its reads go to ``pending``."""
        opt, rng = self.options, reader.rng
        start, length, antenna = self._dwells(reader, t_end_s)
        middle = start + 0.5 * length
        positions = self._positions(middle)  # (tags, dwells, 3)
        ant_xyz = np.array([self.antenna_xyz[a] for a in antenna])
        face_xy = np.array([self.face_xy[a] for a in antenna])
        boresight = np.array([self.boresight[a] for a in antenna])
        n_tags = positions.shape[0]
        flat_ant = np.broadcast_to(ant_xyz, positions.shape).reshape(-1, 3)
        distance = np.linalg.norm(positions - ant_xyz[None], axis=2)
        gain = beam_gain(flat_ant, np.broadcast_to(boresight, (n_tags, boresight.size)).ravel(), positions.reshape(-1, 3)).reshape(distance.shape)
        loss = PARTITION_LOSS_DB * self.hall.partitions_crossed(face_xy[None], positions[..., :2])
        rssi = mean_rssi_dbm(distance, gain) - loss
        energised = rssi > READER_SENSITIVITY_DBM - ENERGISED_MARGIN_DB
        energised[: len(self.walks)] &= ~self._own_body(start, start + length, antenna)
        energised &= ~self._other_bodies(rng, ant_xy=ant_xyz[:, :2], tag_xy=positions[..., :2], candidates=energised)
        p_decode = read_probability(rssi)
        times: list[float] = []
        tag_of: list[int] = []
        ant_of: list[int] = []
        dwell_of: list[int] = []
        for d in range(start.size):
            tags = np.flatnonzero(energised[:, d])
            if not tags.size:
                continue
            t, who = self._inventory(reader, start[d] + ANTENNA_SWITCH_S, start[d] + length[d], int(antenna[d]), tags, p_decode[tags, d])
            times.extend(t)
            tag_of.extend(who)
            ant_of.extend([int(antenna[d])] * len(t))
            dwell_of.extend([d] * len(t))
        self._dwell_log.setdefault(reader.truth.name, []).append(
            (self._to_ns(start), self._to_ns(start + length), antenna.astype(np.int64))
        )
        if not times:
            return
        t_s, tag, ant, dwell = np.asarray(times), np.asarray(tag_of), np.asarray(ant_of), np.asarray(dwell_of)
        tag_xyz = np.empty((t_s.size, 3))
        for k in np.unique(tag):
            here = tag == k
            tag_xyz[here] = self._positions_of(int(k), t_s[here])
        a_xyz = np.array([self.antenna_xyz[a] for a in ant])
        freq = reader.hops.frequency_at(t_s)
        offset = np.array([self.offsets_rad[(int(a), float(f))] for a, f in zip(ant, freq)])
        clean = backscatter_phase(a_xyz, tag_xyz, freq, self.scatterers) + offset
        phase = report_phase(clean, rng, opt.phase_sigma_rad, opt.phase_wrap_rad)
        gain = beam_gain(a_xyz, np.array([self.boresight[a] for a in ant]), tag_xyz)
        loss = PARTITION_LOSS_DB * self.hall.partitions_crossed(np.array([self.face_xy[a] for a in ant]), tag_xyz[:, :2])
        rssi_read = mean_rssi_dbm(np.linalg.norm(tag_xyz - a_xyz, axis=1), gain) - loss + rng.normal(0.0, 2.0, t_s.size)
        t_ns = self._to_ns(t_s)
        name = reader.truth.name
        reader.pending.extend(
            {
                "t_ns": int(t_ns[i]),
                "epc": self.epcs[tag[i]],
                "antenna": int(ant[i]),
                "phase_rad": float(phase[i]),
                "frequency_hz": float(freq[i]),
                "rssi_dbm": round(float(rssi_read[i]), 2),
                "doppler_hz": None,
                "reader": name,
            }
            for i in range(t_s.size)
        )
        if self.write_logs:
            self._log_reports(reader, t_ns, dwell, start + length, tag, ant, phase, freq, rssi_read)

    def _positions_of(self, tag: int, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        if tag >= len(self.walks):
            return np.broadcast_to(self.static_xyz[tag - len(self.walks)], (t_s.size, 3))
        return np.column_stack([self.walks[tag].position(t_s), np.full(t_s.size, TAG_HEIGHT_M)])

    # -- raw reader logs --------------------------------------------------------------------

    def _log_reports(self, reader: _Reader, t_ns, dwell, dwell_end_s, tag, ant, phase, freq, rssi) -> None:
        """The reader's tag reports as sllurp logs them: one report per dwell, sent as the dwell
        ends, logged by the host on arrival (its own time as the line's prefix)."""
        r = reader.truth
        reader_us = r.reader_time_ns(t_ns, self.t0_ns) // 1000
        port = {a: p for p, a in r.antennas.items()}
        channel = {float(f): k + 1 for k, f in enumerate(self.plan.frequencies_hz)}
        steps = np.round(phase / TWO_PI * IMPINJ_PHASE_STEPS).astype(np.int64) % IMPINJ_PHASE_STEPS
        for d in np.unique(dwell):
            rows = np.flatnonzero(dwell == d)
            sent_ns = int(self._to_ns(dwell_end_s[d]))
            latency_ns = int((0.8e-3 + self.latency_rng.exponential(3e-3)) * 1e9)
            host_ns = max(sent_ns + r.host_offset_ns + latency_ns, reader.last_host_ns)
            reader.last_host_ns = host_ns
            reports = [
                {
                    "EPC-96": self.epcs[tag[i]],
                    "AntennaID": port[int(ant[i])],
                    "ChannelIndex": channel[float(freq[i])],
                    "ImpinjRFPhaseAngle": int(steps[i]),
                    "ImpinjPeakRSSI": int(round(rssi[i] * 100)),
                    "LastSeenTimestampUTC": int(reader_us[i]),
                    "TagSeenCount": 1,
                }
                for i in rows
            ]
            stamp = datetime.fromtimestamp(host_ns // 10**6 / 1e3, tz=timezone.utc)
            prefix = stamp.strftime("%Y-%m-%d %H:%M:%S,") + f"{stamp.microsecond // 1000:03d}"
            reader.log_lines.append((host_ns, f"{prefix} INFO sllurp.{r.name}: saw tag(s): {json.dumps(reports)}"))

    # -- chunks -------------------------------------------------------------------------------

    def chunks(self, keep: bool) -> Iterator[tuple[Messages, dict[str, dict[str, NDArray[Any]]]]]:
        """Yields ``(messages, track truth)`` for successive stretches of time; each reader's
        log lines of the stretch are left in its ``log_lines``. ``keep``: collect the truth
        of dwells and dropouts too (else nothing grows with the recording's length)."""
        self.keep_truth = keep
        references = [{"t_ns": self.t0_ns, "epc": e, "x": x, "y": y, "z": z} for e, (x, y, z) in self.reference_tags.items()]
        duration = self.options.duration_s
        while self._t_s < duration:
            t_b = min(self._t_s + CHUNK_S, duration)
            self._draw_dropouts(t_b + 5.0)
            for reader in self.readers:
                if reader.t_s < t_b:
                    self._reader_chunk(reader, t_b)
            last = t_b >= duration
            cut = self._to_ns(np.asarray(t_b)) if not last else None
            reads: list[dict[str, Any]] = []
            for reader in self.readers:
                keep_for_later = [m for m in reader.pending if cut is not None and m["t_ns"] >= cut]
                reads.extend(m for m in reader.pending if cut is None or m["t_ns"] < cut)
                reader.pending = keep_for_later
            reads.sort(key=lambda m: m["t_ns"])
            truth_msgs, tracks = self._truth(t_b, keep)
            truth_msgs[:0] = references
            references = []
            self._t_s = t_b
            if not keep:
                self._dwell_log = {}
            yield {TRUTH_TAG_POSITION: truth_msgs, READS: reads}, tracks

    def _truth(self, t_b: float, keep: bool) -> tuple[list[dict[str, Any]], dict[str, dict[str, NDArray[Any]]]]:
        rate = self.options.truth_rate_hz
        k_end = math.ceil(t_b * rate - 1e-9)
        t = np.arange(self._truth_next, k_end) / rate
        self._truth_next = max(self._truth_next, k_end)
        t_ns = self._to_ns(t)
        tracks: dict[str, dict[str, NDArray[Any]]] = {}
        if not t.size:
            return [], tracks
        xy = np.stack([walk.position(t) for walk in self.walks]) if self.walks else np.zeros((0, t.size, 2))
        msgs = [
            {"t_ns": int(t_ns[i]), "epc": epc, "x": float(xy[v, i, 0]), "y": float(xy[v, i, 1]), "z": TAG_HEIGHT_M}
            for i in range(t.size)
            for v, epc in enumerate(self.visitor_epcs)
        ]
        if keep:
            for v, epc in enumerate(self.visitor_epcs):
                tracks[epc] = {"t_ns": t_ns, "x": xy[v, :, 0], "y": xy[v, :, 1], "z": np.full(t.size, TAG_HEIGHT_M)}
        return msgs, tracks


def simulate_museum(
    visitors: int,
    seed: int,
    out: str | Path | None = None,
    *,
    options: MuseumOptions | None = None,
    reader_logs: str | Path | None = None,
    keep_messages: bool = False,
    **overrides: Any,
) -> MuseumSimulation:
    """Simulates ``visitors`` visitors, each carrying a tag, in a museum of R readers.

    Args:
        visitors: number of visitors (0 or more; reference tags are extra).
        seed: the random seed; the same seed (and options) gives byte-identical output.
        out: the ``.mcap`` file to write (streamed, in time order), or ``None``.
        options: the installation and readers (``MuseumOptions``).
        reader_logs: a folder to write each reader's raw log into (``reader-k.log``, sllurp
            JSON lines on the reader's own clock, host times as line prefixes).
        keep_messages: keep the messages and the per-sample truth (tracks, dwells, dropouts)
            in the result; leave ``False`` for long recordings, which are only streamed.
        **overrides: ``MuseumOptions`` fields to change, e.g. ``readers=3``.

    Returns:
        What was written: the setup, the messages (when kept), the truth, the messages per
        topic, and the raw logs' paths.

    Raises:
        SimulationError: a bad option, a negative number of visitors, or a reader-log folder
            that cannot be written.
    """
    if visitors < 0:
        raise SimulationError(f"visitors must be >= 0, not {visitors!r}")
    opt = MuseumOptions.with_overrides(options, overrides)
    world = _MuseumWorld(int(visitors), seed, opt, write_logs=reader_logs is not None)
    setup = world.setup()
    kept: Messages = {TRUTH_TAG_POSITION: [], READS: []}
    counts = {TRUTH_TAG_POSITION: 0, READS: 0}
    tracks: dict[str, list[dict[str, NDArray[Any]]]] = {}
    logs: dict[str, Path] = {}
    with ExitStack() as stack:
        writer = stack.enter_context(RecordingWriter(out, setup)) if out is not None else None
        if writer is not None:
            writer.declare(READS, TRUTH_TAG_POSITION)
        files: dict[str, TextIO] = {}
        if reader_logs is not None:
            folder = Path(reader_logs)
            try:
                folder.mkdir(parents=True, exist_ok=True)
                for reader in world.readers:
                    logs[reader.truth.name] = folder / f"{reader.truth.name}.log"
                    files[reader.truth.name] = stack.enter_context(open(logs[reader.truth.name], "w", encoding="utf-8"))
            except OSError as exc:
                raise SimulationError(f"cannot write the reader logs into {folder}: {exc.strerror}") from None
        for messages, chunk_tracks in world.chunks(keep_messages):
            for topic, msgs in messages.items():
                counts[topic] += len(msgs)
            if writer is not None:
                for _, topic, message in time_ordered(messages):
                    writer.write(topic, message)
            for reader in world.readers:
                if reader.truth.name in files:
                    files[reader.truth.name].writelines(line + "\n" for _, line in reader.log_lines)
                reader.log_lines = []
            if keep_messages:
                for topic, msgs in messages.items():
                    kept[topic].extend(msgs)
                for epc, track in chunk_tracks.items():
                    tracks.setdefault(epc, []).append(track)
    truth = world.truth()
    if keep_messages:
        truth.tracks = {epc: {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} for epc, parts in tracks.items()}
        truth.dwells = {
            name: {k: np.concatenate([part[i] for part in parts]) for i, k in enumerate(("start_ns", "end_ns", "antenna"))}
            for name, parts in world._dwell_log.items()
        }
        truth.dropouts = list(world.dropout_log)
    return MuseumSimulation(setup, kept, truth, counts, logs)
