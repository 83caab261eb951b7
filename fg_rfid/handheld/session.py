"""A handheld session split into its SCAN, TURN and MOVE segments ([P1] section II).

The reader reads continuously; the device marks where each command starts and ends
(``/handheld/command``). This module turns one recording (or in-memory arrays) into typed
segments that every handheld estimator consumes:

- :class:`Scan`: the measurement set of eq. (18), reads with their phase unwrapped per channel
  and their device rotation ``rot`` relative to the SCAN's start (eq. 8);
- :class:`Turn`: the user's turn angle, unwrapped IMU yaw at the end minus at the start;
- :class:`Move`: the phase change of the step (eq. 30) and the reads taken while walking.

Conventions (docs/conventions.md): a SCAN starts with the device pointing straight ahead, so the
user's facing direction during the SCAN is the IMU yaw at the SCAN's start; angles are
counter-clockwise positive.

Phase is unwrapped within each segment separately for every (antenna, frequency) channel and
never across channels, because every channel carries its own unknown offset. A channel that
goes silent for longer than ``max_gap_s`` (the reader hopped away and back, or the tag left the
beam) starts a new *run* with a new unknown offset: across such a gap the phase may have moved
by more than half a wrap and the two sides cannot be linked. Estimators compare phase only
within one run (``Scan.run``). Within a run, unwrapping follows the phase rate
(:func:`fg_rfid.handheld.unwrap.unwrap_rate_predicted`), because a walking user turns the phase
faster than plain unwrapping can follow at common read rates.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import SessionError
from fg_rfid.handheld.unwrap import unwrap_rate_predicted
from fg_rfid.recording.schemas import COMMAND, COMMANDS, EVENTS, READS, YAW
from fg_rfid.recording.types import Commands, TagReads, YawSamples
from fg_rfid.signal import TWO_PI, unwrap_per_channel, wavelength_m

#: A SCAN with fewer reads of the target than this barely constrains a position (two unknowns
#: plus one offset per run, and the pairwise cost needs a spread of rotations): it is kept and
#: marked weak (``Scan.weak``), and every estimator flags its estimate weak.
MIN_SCAN_READS = 10
#: The fewest reads in one run that a single-scan fit ([P1] cost (11)) can place a target with:
#: two unknowns plus the run's offset. A SCAN without such a run gives a method nothing to fit.
MIN_FIT_READS = 3
#: Longest silence of one channel that phase unwrapping bridges inside a segment. At a sweep of
#: about 1 m/s the round-trip phase moves about 35 rad/s, so a gap much longer than this cannot
#: be unwrapped even with a 2 pi reader; the two sides become separate runs.
MAX_GAP_S = 0.25


@dataclass
class _Segment:
    """Reads of the target between one command's start and end markers."""

    index: int
    t_start_ns: int
    t_end_ns: int
    reads: TagReads
    phase_rad: NDArray[np.float64]
    run: NDArray[np.int64]

    @property
    def t_ns(self) -> NDArray[np.int64]:
        return self.reads.t_ns

    @property
    def frequency_hz(self) -> NDArray[np.float64]:
        return self.reads.frequency_hz

    @property
    def wavelength_m(self) -> NDArray[np.float64]:
        return wavelength_m(self.reads.frequency_hz)

    @property
    def duration_s(self) -> float:
        return (self.t_end_ns - self.t_start_ns) * 1e-9

    def __len__(self) -> int:
        return len(self.reads)

    def largest_run(self) -> NDArray[np.int64]:
        """Indices (in time order) of the run with the most reads; ties go to the earliest run."""
        if len(self) == 0:
            return np.zeros(0, dtype=np.int64)
        counts = np.bincount(self.run)
        return np.flatnonzero(self.run == int(np.argmax(counts)))


@dataclass
class Scan(_Segment):
    """One SCAN: the measurement set ``Meas = [phi_n, rot_n]`` of eq. (18).

    Attributes:
        index: the SCAN's number in the session (0, 1, ...).
        t_start_ns, t_end_ns: the SCAN's start and end markers.
        reads: the target's reads during the SCAN, in time order (raw reported phase).
        phase_rad: phase unwrapped per run (same order as ``reads``).
        run: for every read, its run (one channel, no gap longer than ``max_gap_s``); phase is
            comparable only within a run.
        rot_rad: device rotation at every read relative to the SCAN's start (eq. 8).
        yaw_start_rad: unwrapped IMU yaw at the start, the user's facing direction in the IMU's
            frame during this SCAN.
        weak: fewer reads of the target than the session's ``min_scan_reads``: an estimator
            uses what it can of them and flags its estimate weak.
    """

    rot_rad: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    yaw_start_rad: float = 0.0
    weak: bool = False


@dataclass
class Turn(_Segment):
    """One TURN: ``turn_rad`` is the unwrapped IMU yaw at the end minus at the start (CCW+)."""

    turn_rad: float = 0.0


@dataclass
class Move(_Segment):
    """One MOVE: the user walks straight ahead; the reads give the phase change of eq. (30).

    ``delta_phase_rad`` is ``phi_end - phi_start`` on the run with the most reads, at
    ``move_frequency_hz``; ``coverage`` is the part of the MOVE's duration that run spans (1.0
    when the target was read from the start of the step to its end). ``delta_range_m`` is the
    change of the antenna-tag distance over the whole MOVE: the range change within every run,
    with the hops between runs bridged at the mean range rate of the runs (each run has its own
    offset, so the phase cannot be linked across them). With one run it is
    ``delta_phase_rad * lambda / (4 pi)``. ``heading_change_rad`` is the IMU yaw change during
    the step (ideally zero).
    """

    delta_phase_rad: float = float("nan")
    move_frequency_hz: float = float("nan")
    coverage: float = 0.0
    delta_range_m: float = float("nan")
    heading_change_rad: float = 0.0


@dataclass
class Iteration:
    """One iteration of Algorithm 1: a SCAN, then the TURN and MOVE that follow it, if any."""

    scan: Scan
    turn: Turn | None = None
    move: Move | None = None


@dataclass
class Session:
    """A handheld session: the target's reads split into SCAN, TURN and MOVE segments.

    Attributes:
        epc: the target's EPC.
        phase_wrap_rad: the reader's phase wrap (pi or 2 pi).
        reads: every read of the target, including those outside any segment.
        yaw: the IMU yaw, unwrapped.
        segments: every segment in time order.
        iterations: the segments grouped as Algorithm 1 runs them.
        min_scan_reads: a SCAN with fewer reads of the target is weak (``Scan.weak``).
    """

    epc: str
    phase_wrap_rad: float
    reads: TagReads
    yaw: YawSamples
    segments: list[Scan | Turn | Move]
    iterations: list[Iteration]
    min_scan_reads: int = MIN_SCAN_READS

    @property
    def scans(self) -> list[Scan]:
        return [it.scan for it in self.iterations]

    @property
    def turns(self) -> list[Turn]:
        return [s for s in self.segments if isinstance(s, Turn)]

    @property
    def moves(self) -> list[Move]:
        return [s for s in self.segments if isinstance(s, Move)]

    def __iter__(self) -> Iterator[Iteration]:
        return iter(self.iterations)

    def yaw_at(self, t_ns: NDArray[np.int64] | int) -> NDArray[np.float64]:
        """Unwrapped IMU yaw at ``t_ns``, linearly interpolated (held constant outside)."""
        return _yaw_at(self.yaw, t_ns)


def _yaw_at(yaw: YawSamples, t_ns: NDArray[np.int64] | int) -> NDArray[np.float64]:
    return np.interp(np.asarray(t_ns, dtype=float), yaw.t_ns.astype(float), yaw.yaw_rad)


def _fmt_t(t_ns: int) -> str:
    return f"t={t_ns * 1e-9:.3f} s"


def _pair_markers(commands: Commands) -> list[tuple[str, int, int]]:
    """``(command, t_start_ns, t_end_ns)`` for every marked segment, validating the markers."""
    order = np.argsort(commands.t_ns, kind="stable")
    pairs: list[tuple[str, int, int]] = []
    open_cmd: tuple[str, int] | None = None
    for i in order:
        cmd, event, t = str(commands.command[i]), str(commands.event[i]), int(commands.t_ns[i])
        if cmd not in COMMANDS:
            raise SessionError(f"unknown handheld command {cmd!r} at {_fmt_t(t)}: use one of {', '.join(COMMANDS)}")
        if event not in EVENTS:
            raise SessionError(f"unknown command event {event!r} at {_fmt_t(t)}: use start or end")
        if event == "start":
            if open_cmd is not None:
                raise SessionError(
                    f"{cmd} starts at {_fmt_t(t)} while the {open_cmd[0]} started at {_fmt_t(open_cmd[1])} "
                    "has not ended: segments cannot nest; the end marker is missing"
                )
            open_cmd = (cmd, t)
        else:
            if open_cmd is None:
                raise SessionError(f"{cmd} end at {_fmt_t(t)} has no matching start marker")
            if open_cmd[0] != cmd:
                raise SessionError(
                    f"{cmd} end at {_fmt_t(t)} does not match the open {open_cmd[0]} "
                    f"(started at {_fmt_t(open_cmd[1])})"
                )
            pairs.append((cmd, open_cmd[1], t))
            open_cmd = None
    if open_cmd is not None:
        raise SessionError(f"the {open_cmd[0]} started at {_fmt_t(open_cmd[1])} has no end marker")
    if not pairs:
        raise SessionError("the session has no command markers: a handheld recording needs SCAN/TURN/MOVE markers")
    return pairs


def _group(segments: list[Scan | Turn | Move]) -> list[Iteration]:
    """Groups segments as Algorithm 1 runs them: SCAN, then at most one TURN, then at most one
    MOVE, repeated."""
    iterations: list[Iteration] = []
    for seg in segments:
        name = type(seg).__name__.upper()
        where = f"the {name} at {_fmt_t(seg.t_start_ns)}"
        if isinstance(seg, Scan):
            iterations.append(Iteration(seg))
            continue
        if not iterations:
            raise SessionError(f"{where} comes before the first SCAN: a session starts with a SCAN")
        it = iterations[-1]
        if isinstance(seg, Turn):
            if it.turn is not None or it.move is not None:
                raise SessionError(f"{where} follows a {'MOVE' if it.move else 'TURN'}: expected SCAN, TURN, MOVE order")
            it.turn = seg
        else:
            if it.move is not None:
                raise SessionError(f"{where} follows another MOVE without a SCAN between them")
            it.move = seg
    return iterations


def _move_phase(seg_reads: TagReads, phase: NDArray[np.float64], run: NDArray[np.int64],
                t_start: int, t_end: int) -> tuple[float, float, float, float]:
    """``(delta_phase_rad, frequency_hz, coverage, delta_range_m)`` of a MOVE (see :class:`Move`)."""
    if phase.size < 2:
        return float("nan"), float("nan"), 0.0, float("nan")
    t_ns, freq = seg_reads.t_ns, seg_reads.frequency_hz
    main = np.flatnonzero(run == int(np.argmax(np.bincount(run))))
    # eq. (30), measured: phase at the end of the step minus at its start, on one channel.
    delta_phase = float(phase[main[-1]] - phase[main[0]])
    coverage = float((t_ns[main[-1]] - t_ns[main[0]]) / max(t_end - t_start, 1))
    # Runs of the main run's antenna follow one another in time (one carrier at a time), so their
    # range changes add up; other antennas would count the same motion twice.
    same_antenna = seg_reads.antenna == seg_reads.antenna[main[0]]
    changes, spans = [], []
    for r in np.unique(run[same_antenna]):
        idx = np.flatnonzero(run == r)
        changes.append((phase[idx[-1]] - phase[idx[0]]) * wavelength_m(freq[idx[0]]) / (4.0 * np.pi))
        spans.append((t_ns[idx[-1]] - t_ns[idx[0]]) * 1e-9)
    covered, total = float(np.sum(spans)), float(np.sum(changes))
    # Hops between runs: bridged at the mean range rate; the ends of the step are not extrapolated.
    t_used = t_ns[same_antenna]
    bridged = (int(t_used.max()) - int(t_used.min())) * 1e-9 - covered
    delta_range = total + (total / covered * bridged if covered > 0 else 0.0)
    return delta_phase, float(freq[main[0]]), coverage, float(delta_range)


def build_session(
    reads: TagReads,
    yaw: YawSamples,
    commands: Commands,
    phase_wrap_rad: float = TWO_PI,
    epc: str | None = None,
    min_scan_reads: int = MIN_SCAN_READS,
    max_gap_s: float = MAX_GAP_S,
) -> Session:
    """Splits in-memory handheld arrays into a :class:`Session`.

    Args:
        reads: tag reads (any EPCs; only ``epc``'s are used when it is given).
        yaw: IMU yaw samples (any zero, may be wrapped).
        commands: the command markers.
        phase_wrap_rad: the reader's phase wrap, pi or 2 pi.
        epc: the target; ``None`` uses every read (they must be of one tag).
        min_scan_reads: a SCAN with fewer target reads is weak (``Scan.weak``); it is kept.
        max_gap_s: longest gap of one channel that unwrapping bridges.

    Raises:
        SessionError: markers missing, unmatched, nested or unknown; segments out of order; no
            read of the target in any SCAN; no IMU yaw.
    """
    if epc is not None:
        mask = np.char.lower(reads.epc.astype(str)) == epc.lower()
        reads = reads.select(mask)
    if len(reads) == 0:
        raise SessionError(f"no read of the target{'' if epc is None else ' ' + epc}: it was never in range")
    reads = reads.select(np.argsort(reads.t_ns, kind="stable"))
    target_epc = epc if epc is not None else str(reads.epc[0])
    if len(yaw) == 0:
        raise SessionError("the session has no IMU yaw samples (/imu/yaw): SCAN rotations and TURN angles need them")
    yaw = yaw.select(np.argsort(yaw.t_ns, kind="stable"))
    yaw = YawSamples(t_ns=yaw.t_ns, yaw_rad=np.unwrap(yaw.yaw_rad, period=TWO_PI))

    segments: list[Scan | Turn | Move] = []
    counters = {"SCAN": 0, "TURN": 0, "MOVE": 0}
    for cmd, t0, t1 in _pair_markers(commands):
        idx = np.flatnonzero((reads.t_ns >= t0) & (reads.t_ns <= t1))
        seg_reads = reads.select(idx)
        _, run = unwrap_per_channel(
            seg_reads.t_ns, seg_reads.phase_rad, seg_reads.antenna, seg_reads.frequency_hz,
            wrap_rad=phase_wrap_rad, max_gap_s=max_gap_s,
        )
        phase = unwrap_rate_predicted(seg_reads.t_ns, seg_reads.phase_rad, run, seg_reads.frequency_hz, phase_wrap_rad)
        k = counters[cmd]
        counters[cmd] += 1
        base = dict(index=k, t_start_ns=t0, t_end_ns=t1, reads=seg_reads, phase_rad=phase, run=run)
        if cmd == "SCAN":
            yaw0 = float(_yaw_at(yaw, t0))
            # eq. (8): rot_n = theta_n - theta_start, from the unwrapped, interpolated IMU yaw.
            segments.append(Scan(**base, rot_rad=_yaw_at(yaw, seg_reads.t_ns) - yaw0, yaw_start_rad=yaw0,
                                 weak=len(seg_reads) < min_scan_reads))
        elif cmd == "TURN":
            segments.append(Turn(**base, turn_rad=float(_yaw_at(yaw, t1) - _yaw_at(yaw, t0))))
        else:
            dphi, f, cov, dr = _move_phase(seg_reads, phase, run, t0, t1)
            segments.append(Move(**base, delta_phase_rad=dphi, move_frequency_hz=f, coverage=cov,
                                 delta_range_m=dr, heading_change_rad=float(_yaw_at(yaw, t1) - _yaw_at(yaw, t0))))
    iterations = _group(segments)
    if not any(len(it.scan) for it in iterations):
        raise SessionError(
            f"no SCAN has a read of the target ({len(reads)} reads outside the SCANs): "
            "scan closer to the tag or more slowly"
        )
    return Session(
        epc=target_epc, phase_wrap_rad=float(phase_wrap_rad), reads=reads, yaw=yaw,
        segments=segments, iterations=iterations, min_scan_reads=int(min_scan_reads),
    )


def session_from_messages(messages: Mapping[str, list[dict[str, Any]]], phase_wrap_rad: float = TWO_PI,
                          epc: str | None = None, **options: Any) -> Session:
    """The :class:`Session` of in-memory recording messages (a simulator's ``messages``: topic
    to message dicts); see :func:`build_session` for ``options``.

    Raises:
        SessionError: see :func:`build_session`.
    """
    return build_session(
        TagReads.from_messages(messages[READS]), YawSamples.from_messages(messages[YAW]),
        Commands.from_messages(messages[COMMAND]), phase_wrap_rad=phase_wrap_rad, epc=epc, **options,
    )


def session_from_recording(recording, epc: str | None = None, **options) -> Session:
    """The :class:`Session` of a handheld recording (see :func:`build_session` for ``options``).

    Args:
        recording: an open :class:`fg_rfid.recording.Recording` of mode ``handheld``.
        epc: the target; default the setup's ``target_epc`` or the only EPC read.

    Raises:
        RecordingError: not a handheld recording, or the EPC is never read.
        SessionError: see :func:`build_session`.
    """
    recording.require_mode("handheld")
    target = recording.resolve_epc(epc)
    return build_session(
        recording.reads(target), recording.yaw(), recording.commands(),
        phase_wrap_rad=recording.setup.phase_wrap_rad, epc=target, **options,
    )
