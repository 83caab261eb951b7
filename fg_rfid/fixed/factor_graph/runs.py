"""Channel runs: the stretches of one (antenna, carrier) channel's reads that share one phase
offset, and the pair links between the overlapping runs of a pair's two antennas."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.fixed.factor_graph.intervals import Interval
from fg_rfid.fixed.factor_graph.options import (
    COARSE_IDS,
    COARSE_RUN_S,
    COHERENT_GAP_S,
    COHERENT_SHARE,
    COUPLE_S,
    PATTERN_READS,
)


@dataclass
class Run:
    """An open run: its id (its offset variable's), its first and its latest read, and whether
    a sparse pair link holds it already."""

    run_id: int
    start_ns: int
    last_ns: int
    linked: bool = False


class ReadPattern:
    """How densely the tag is read, measured from its reads: the share of coherent reads (reads
    that follow their antenna's previous read within ``COHERENT_GAP_S``) over about the latest
    ``PATTERN_READS`` reads (an exponential average; a plain mean until then).

    A reader that reads the tag several times per dwell (every few milliseconds while it dwells
    on an antenna) gives mostly coherent reads; a reader shared with many tags, which reads each
    about once per dwell or less, gives few. Nothing about the recording is assumed: the share
    follows the reads as the crowd around the tag changes.
    """

    def __init__(self) -> None:
        self._last_ns: dict[int, int] = {}
        self._share = 1.0
        self._count = 0

    @property
    def several_per_dwell(self) -> bool:
        """Whether the dwells hold several reads of the tag (true until reads say otherwise)."""
        return self._share >= COHERENT_SHARE

    @property
    def coherent_share(self) -> float:
        """The measured share of coherent reads."""
        return self._share

    def observe(self, interval: Interval) -> None:
        """Counts an interval's reads (each interval once, in time order)."""
        gap_ns = COHERENT_GAP_S * 1e9
        for t, port in zip(interval.t_ns.tolist(), interval.port.tolist()):
            last = self._last_ns.get(port)
            self._last_ns[port] = t
            if last is None:
                continue
            self._count += 1
            coherent = 1.0 if t - last <= gap_ns else 0.0
            self._share += (coherent - self._share) / min(self._count, PATTERN_READS)


class ChannelRuns:
    """Cuts each (antenna, carrier) channel's reads into runs and links the overlapping runs of
    the two antennas of a pair (pair links wait until the calibration knows both antennas'
    offsets at the carrier).

    A run ends where its antenna misses the tag for more than ``gap_s`` and after ``max_s``,
    and, when ``pattern`` measures sparse reads, at every gap beyond ``COHERENT_GAP_S``; a new
    run is then linked to the partner's run only if the partner was read within ``COUPLE_S``
    and that run holds no link yet (see ``COHERENT_SHARE``).

    Args:
        pairs: the antenna pairs ``(a, b)``; a link is ``o_a - o_b``.
        calibration: the phase offsets the links carry.
        gap_s: the longest gap within a run.
        max_s: the longest run.
        pattern: the measured density of the reads; ``None``: dense.
        first_id: the first run id handed out.
    """

    def __init__(
        self,
        pairs: Sequence[tuple[int, int]],
        calibration: PhaseOffsetCalibration,
        gap_s: float,
        max_s: float,
        pattern: ReadPattern | None = None,
        first_id: int = 0,
    ):
        self._partner: dict[int, list[tuple[int, bool]]] = {}
        for a, b in pairs:
            self._partner.setdefault(int(a), []).append((int(b), True))
            self._partner.setdefault(int(b), []).append((int(a), False))
        self._calibration = calibration
        self._gap_ns, self._max_ns = gap_s * 1e9, max_s * 1e9
        self._pattern = pattern
        self._next_id = first_id
        self._active: dict[tuple[int, int], Run] = {}
        self._waiting: list[tuple[int, int, int, int, int]] = []  # (run_a, run_b, port_a, port_b, freq_key)

    def reset(self) -> None:
        """Forgets the open runs and waiting links (a track ended)."""
        self._active.clear()
        self._waiting.clear()

    def assign(self, interval: Interval) -> None:
        """Fills the interval's ``run``, ``new_runs`` and ``links``."""
        runs = np.empty(interval.n_reads, dtype=np.int64)
        new: list[int] = []
        sparse = self._pattern is not None and not self._pattern.several_per_dwell
        gap_ns = COHERENT_GAP_S * 1e9 if sparse else self._gap_ns
        link_ns = COUPLE_S * 1e9 if sparse else self._gap_ns
        reads = zip(interval.t_ns.tolist(), interval.port.tolist(), interval.freq_key.tolist())
        for i, (t, port, f) in enumerate(reads):
            r = self._active.get((port, f))
            if r is None or t - r.last_ns > gap_ns or t - r.start_ns > self._max_ns:
                r = Run(self._next_id, t, t)
                self._next_id += 1
                self._active[(port, f)] = r
                new.append(r.run_id)
                for partner, first in self._partner.get(port, []):
                    other = self._active.get((partner, f))
                    if other is None or t - other.last_ns > link_ns or (sparse and (other.linked or r.linked)):
                        continue
                    other.linked = r.linked = sparse
                    if first:
                        self._waiting.append((r.run_id, other.run_id, port, partner, f))
                    else:
                        self._waiting.append((other.run_id, r.run_id, partner, port, f))
            r.last_ns = t
            runs[i] = r.run_id
        interval.run = runs
        interval.new_runs = new
        interval.links = []
        still = []
        for waiting in self._waiting:
            run_a, run_b, port_a, port_b, f = waiting
            oa, ob = self._calibration.offset(port_a, f), self._calibration.offset(port_b, f)
            if oa is None or ob is None:
                still.append(waiting)
            else:
                interval.links.append((run_a, run_b, oa - ob))
        self._waiting = still


def coarse_intervals(
    intervals: Sequence[Interval], pairs: Sequence[tuple[int, int]], calibration: PhaseOffsetCalibration,
    gap_s: float, pattern: ReadPattern | None = None,
) -> list[Interval]:
    """Copies of consecutive intervals cut into runs of about one reader dwell: the phase then
    carries no displacement from dwell to dwell, and a window's likelihood has a wide basin
    around the hyperbolas."""
    runs = ChannelRuns(pairs, calibration, gap_s, COARSE_RUN_S, pattern, first_id=COARSE_IDS)
    coarse = [replace(iv) for iv in intervals]
    for interval in coarse:
        runs.assign(interval)
    return coarse
