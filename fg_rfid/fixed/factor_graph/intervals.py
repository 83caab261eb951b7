"""The tracker's time base and its intervals: the reads between two consecutive states, with
what the factors need of each read, and the radial velocity of every reader dwell among them."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fg_rfid import _kernels
from fg_rfid.factors import IntervalRows
from fg_rfid.fixed.factor_graph.options import DWELL_GAP_S, DWELL_INFLATION, MIN_DWELL_READS, MIN_DWELL_S
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import wavelength_m

_NONE, _NO_XYZ, _NO_RUNS = np.zeros(0), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)


class StateClock:
    """The states' times: state ``k`` at ``origin_ns + k / state_rate_hz``.

    Args:
        state_rate_hz: states per second.
        origin_ns: time of state 0; ``None`` until :meth:`start` (the first read of the tag).
    """

    def __init__(self, state_rate_hz: float, origin_ns: int | None = None):
        self.dt_ns = int(round(1e9 / state_rate_hz))
        self.dt_s = self.dt_ns * 1e-9
        self.origin_ns = origin_ns

    @property
    def started(self) -> bool:
        return self.origin_ns is not None

    def start(self, t_ns: int) -> None:
        """Puts state 0 at ``t_ns`` unless the clock runs already."""
        if self.origin_ns is None:
            self.origin_ns = int(t_ns)

    def t(self, k: int) -> int:
        """Time of state ``k``, ns."""
        return self.origin_ns + k * self.dt_ns

    def stamp(self, t_ns: int) -> float:
        """Seconds since state 0 (the fixed-lag smoother's timestamps)."""
        return (t_ns - self.origin_ns) * 1e-9

    def steps(self, t_ns: NDArray[np.int64]) -> NDArray[np.int64]:
        """The interval ``[t_k, t_k+1)`` each time falls in."""
        return (t_ns - self.origin_ns) // self.dt_ns

    def state_times_s(self, intervals: Sequence[Interval]) -> NDArray[np.float64]:
        """Stamps of the states of consecutive intervals: each one's start, and the last one's end."""
        return np.array([self.stamp(self.t(iv.k)) for iv in intervals] + [self.stamp(self.t(intervals[-1].k + 1))])


@dataclass
class Interval:
    """One interval ``[t_k, t_k+1)``: its reads, their runs and the pair links it brings.

    Attributes:
        k: the interval's number (it ends at state ``k + 1``).
        t_ns, port, freq_key, phase_rad: the reads (carrier rounded to the hertz).
        alpha: each read's place in the interval, ``(t - t_k) / dt`` in ``[0, 1)``.
        antenna_xyz, kappa: each read's antenna position and ``4 pi / lambda``.
        dwell_alpha, dwell_xyz, dwell_rate, dwell_sigma: the reader dwells' mean ``alpha``,
            antenna, radial velocity (m/s) and its standard deviation.
        run, new_runs, links: each read's run, the runs the interval opens, and the pair links
            ``(run_a, run_b, o_a - o_b)`` it brings (:class:`~.runs.ChannelRuns`).
        rows, rows_sigma: the factor rows of the reads and dwells and their standard
            deviations, made once (they are the same for every cut into runs).
    """

    k: int
    t_ns: NDArray[np.int64]
    port: NDArray[np.int64]
    freq_key: NDArray[np.int64]
    alpha: NDArray[np.float64]
    antenna_xyz: NDArray[np.float64]
    kappa: NDArray[np.float64]
    phase_rad: NDArray[np.float64]
    # (the empty defaults are shared: these arrays are replaced, never changed in place)
    dwell_alpha: NDArray[np.float64] = field(default_factory=lambda: _NONE)
    dwell_xyz: NDArray[np.float64] = field(default_factory=lambda: _NO_XYZ)
    dwell_rate: NDArray[np.float64] = field(default_factory=lambda: _NONE)
    dwell_sigma: NDArray[np.float64] = field(default_factory=lambda: _NONE)
    run: NDArray[np.int64] = field(default_factory=lambda: _NO_RUNS)
    new_runs: list[int] = field(default_factory=list)
    links: list[tuple[int, int, float]] = field(default_factory=list)
    rows: IntervalRows | None = None
    rows_sigma: NDArray[np.float64] | None = None

    @classmethod
    def empty(cls, k: int) -> Interval:
        """Interval ``k`` without reads."""
        return cls(k, _NO_RUNS, _NO_RUNS, _NO_RUNS, _NONE, _NO_XYZ, _NONE, _NONE)

    @property
    def n_reads(self) -> int:
        return int(self.alpha.size)

    @property
    def last_read_ns(self) -> int | None:
        return int(self.t_ns[-1]) if self.t_ns.size else None

    def part(self, k: int, lo: int, hi: int) -> Interval:
        """The reads ``lo:hi`` as (part of) interval ``k``."""
        return Interval(k, self.t_ns[lo:hi], self.port[lo:hi], self.freq_key[lo:hi], self.alpha[lo:hi],
                        self.antenna_xyz[lo:hi], self.kappa[lo:hi], self.phase_rad[lo:hi])

    @staticmethod
    def join(k: int, parts: Sequence[Interval]) -> Interval:
        """Parts of interval ``k`` (pushed in separate chunks) as one."""
        if len(parts) == 1:
            return parts[0]
        columns = ("t_ns", "port", "freq_key", "alpha", "antenna_xyz", "kappa", "phase_rad")
        return Interval(k, *(np.concatenate([getattr(p, c) for p in parts]) for c in columns))


#: An interval without reads (the missing following one of a state's initial velocity).
NO_INTERVAL = Interval.empty(-1)


class IntervalReads:
    """Cuts a tag's reads into intervals and measures their dwells.

    Args:
        clock: the states' times (started).
        antennas: port -> antenna position ``(x, y, z)``.
        wrap_rad: the reader's phase wrap.
        phase_sigma_rad: one read's phase standard deviation (scales the dwells' sigmas).
    """

    def __init__(self, clock: StateClock, antennas: Mapping[int, NDArray[np.float64]], wrap_rad: float,
                 phase_sigma_rad: float):
        self.clock = clock
        self.wrap_rad = float(wrap_rad)
        self.phase_sigma_rad = phase_sigma_rad
        self._antenna_table = np.zeros((max(antennas) + 1, 3))  # port -> position
        for port, xyz in antennas.items():
            self._antenna_table[port] = xyz

    def columns(self, reads: TagReads, step: NDArray[np.int64]) -> Interval:
        """What the factors need of each read, for reads in the intervals ``step`` (each read's
        ``alpha`` in its own): computed once per pushed chunk, then cut into intervals
        (:meth:`Interval.part`)."""
        clock = self.clock
        return Interval(
            k=int(step[0]),
            t_ns=reads.t_ns,
            port=reads.antenna,
            freq_key=np.round(reads.frequency_hz).astype(np.int64),
            alpha=(reads.t_ns - (clock.origin_ns + step * clock.dt_ns)) / clock.dt_ns,
            antenna_xyz=self._antenna_table[reads.antenna],
            kappa=4.0 * np.pi / wavelength_m(reads.frequency_hz),
            phase_rad=reads.phase_rad.astype(float),
        )

    def interval(self, k: int, reads: TagReads | None) -> Interval:
        """Interval ``k`` of reads that all fall in it (``None``: no reads), its dwells measured."""
        interval = Interval.empty(k) if reads is None else self.columns(reads, np.full(len(reads), k))
        self.measure_dwells(interval)
        return interval

    def measure_dwells(self, interval: Interval) -> None:
        """Radial velocity of every reader dwell of the interval.

        Within one dwell on an antenna (a few reads over some tens of milliseconds) the phase
        moves by much less than half a wrap, so it unwraps safely, and its slope is the radial
        velocity ``slope / kappa``: unambiguous, unlike the phase from one dwell to the next,
        which is what recovers the track when the tag turns sharply.
        """
        if interval.n_reads < MIN_DWELL_READS:
            return
        # the dwells: stretches of reads of one antenna on one carrier without a long gap (the reads
        # are in time order; a stable sort by antenna keeps them so), each unwrapped on its own
        # (np.unwrap's rule); the least-squares slope of phase over time over kappa, and its
        # standard deviation, inflated: the same reads are phase residuals too, and are not to
        # be counted twice
        first, alpha, rate, sigma = _kernels.reader_dwells(
            interval.t_ns, interval.port, interval.freq_key, interval.phase_rad, interval.alpha, interval.kappa,
            self.wrap_rad, DWELL_GAP_S * 1e9, MIN_DWELL_READS, MIN_DWELL_S,
            DWELL_INFLATION * self.phase_sigma_rad,
        )
        if first.size:
            interval.dwell_alpha, interval.dwell_xyz = alpha, interval.antenna_xyz[first]
            interval.dwell_rate, interval.dwell_sigma = rate, sigma
