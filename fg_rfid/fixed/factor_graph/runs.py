"""Channel runs: the stretches of one (antenna, carrier) channel's reads that share one phase
offset, and the pair links between the overlapping runs of a pair's two antennas."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.fixed.factor_graph.intervals import Interval
from fg_rfid.fixed.factor_graph.options import COARSE_IDS, COARSE_RUN_S


@dataclass
class Run:
    """An open run: its id (its offset variable's), its first and its latest read."""

    run_id: int
    start_ns: int
    last_ns: int


class ChannelRuns:
    """Cuts each (antenna, carrier) channel's reads into runs and links the overlapping runs of
    the two antennas of a pair (pair links wait until the calibration knows both antennas'
    offsets at the carrier).

    A run ends where its antenna misses the tag for more than ``gap_s`` and after ``max_s``.

    Args:
        pairs: the antenna pairs ``(a, b)``; a link is ``o_a - o_b``.
        calibration: the phase offsets the links carry.
        gap_s: the longest gap within a run.
        max_s: the longest run.
        first_id: the first run id handed out.
    """

    def __init__(
        self,
        pairs: Sequence[tuple[int, int]],
        calibration: PhaseOffsetCalibration,
        gap_s: float,
        max_s: float,
        first_id: int = 0,
    ):
        self._partner: dict[int, list[tuple[int, bool]]] = {}
        for a, b in pairs:
            self._partner.setdefault(int(a), []).append((int(b), True))
            self._partner.setdefault(int(b), []).append((int(a), False))
        self._calibration = calibration
        self._gap_ns, self._max_ns = gap_s * 1e9, max_s * 1e9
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
        reads = zip(interval.t_ns.tolist(), interval.port.tolist(), interval.freq_key.tolist())
        for i, (t, port, f) in enumerate(reads):
            r = self._active.get((port, f))
            if r is None or t - r.last_ns > self._gap_ns or t - r.start_ns > self._max_ns:
                r = Run(self._next_id, t, t)
                self._next_id += 1
                self._active[(port, f)] = r
                new.append(r.run_id)
                for partner, first in self._partner.get(port, []):
                    other = self._active.get((partner, f))
                    if other is not None and t - other.last_ns <= self._gap_ns:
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
    gap_s: float,
) -> list[Interval]:
    """Copies of consecutive intervals cut into runs of about one reader dwell: the phase then
    carries no displacement from dwell to dwell, and a window's likelihood has a wide basin
    around the hyperbolas."""
    runs = ChannelRuns(pairs, calibration, gap_s, COARSE_RUN_S, first_id=COARSE_IDS)
    coarse = [replace(iv) for iv in intervals]
    for interval in coarse:
        runs.assign(interval)
    return coarse
