"""Antenna pairs of a fixed installation: time alignment, phase differences, candidate sequences.

This is section II-A and the first steps of section IV-A of [P2] (``docs/references.md``; "the
paper" below), written out for arrays:

1. **Alignment** (IV-A). The reader cycles its antennas, so no two antennas are read at the same
   instant. Every antenna's phase is linearly interpolated onto a common, uniform time base.
   A time of the base is dropped when, for even one antenna, interpolation "fails": the window
   around it holds fewer than ``min_reads_per_window`` reads of that antenna ("time slots where
   a high read rate per tag is observed"), or the two reads that bracket it are more than
   ``max_gap_s`` apart or on different carrier frequencies.
2. **Differences** (eq. 5): ``dphi_ab = phi_a - phi_b`` of the two wrapped phases, in
   ``(-wrap, wrap)``.
3. **2 pi jump correction** (II-A2, Fig. 2): whenever one of the two phases wraps, the
   difference jumps by a whole wrap; the jumps are removed so the sequence is continuous.
4. **Candidate sequences** (II-A3, Fig. 2 and 13c): the corrected sequence is known only up to
   a whole wrap, so it has two readings for a pair spaced below lambda / 2 (both inside the
   bound ``|dphi| <= 4 pi d_ab / lambda`` of II-A1); sequences that leave the bound are
   rejected before any trajectory is computed.

Choices where the paper is silent or ambiguous (each is tested in ``tests/fixed/test_pairs.py``):

- *Interpolating wrapped phase.* Linear interpolation needs to know how many wraps the phase
  made between two reads. Taking the shorter way round the circle (``phase_interpolation=
  'shortest'``) is right only while the phase moves less than half a wrap between two reads
  of one antenna; a reader that cycles four antennas, dwelling 25-50 ms on each, leaves
  100-150 ms between an antenna's dwells, in which a tag walking at 1 m/s moves the phase by
  up to 5 rad, so the shorter way is often the wrong one (measured on the simulator's
  straight path: p90 phase error 1.7 rad at the common times). The default, ``'rate'``,
  takes the shorter way only within a dwell (reads with gaps up to ``dwell_gap_s``); across a
  longer gap it takes the wrap count that the phase rate predicts, measured within the
  dwells on both sides and within the pair partner's dwells in the gap (the partner is a
  fraction of a wavelength away and sees nearly the same rate). A gap where the prediction
  misses by more than ``WRAP_TOLERANCE`` of a wrap counts as a failed interpolation, and the
  times it covers are dropped. On the simulator's four paths this leaves about 0.1 % of the
  bridged gaps with a wrong count (2.1 % with the dwells' own rates alone), and the whole
  pipeline's mean error on them (twin-free geometry of ``comparisons/fixed_nn_kf.py``,
  seeds 0-1) is 0.07 m, against 1.07 m with ``'shortest'``. Either way the
  interpolated phase is wrapped back into ``[0, wrap)``, so the differences keep the wrapped
  form of eq. (5). This is our reading of "linear interpolation" for wrapped phase; the paper
  says nothing about it.
- *Jump correction.* A value is moved by whole wraps to the one nearest the median of the
  few values corrected before it, not only the previous one, so that a short glitch (a
  wrong wrap count that slipped through) cannot shift the rest of the sequence by a wrap
  (same runs: 0.07 m, against 0.32 m when comparing with the previous value only).
- *The two candidate sequences.* The paper attributes them to the unknown "order of arrival"
  of the phases, i.e. the unknown sign of the wrapped difference. We read that as: the
  difference of two ``[0, 2 pi)`` phases is only known modulo ``2 pi``; with ``d_ab < lambda/2``
  the true difference lies in ``(-2 pi, 2 pi)``, where a value ``r`` in ``[0, 2 pi)`` has
  exactly two representatives, ``r`` and ``r - 2 pi``. After jump correction the sequence is
  shifted by whole wraps so that its median lies in ``[0, wrap)``; the candidates are the
  shifts ``j`` (``dd + j * step``) that keep every value inside the bound (``j = 0, -1`` for a
  narrow pair). Wider pairs and pi-wrapping readers simply get more candidates (the ``2 k pi``
  shifts of section II-D).
- *Frequency hopping.* The paper works at one frequency. Here each difference is taken
  between phases of one carrier frequency (alignment never interpolates across a hop), then
  turned into a distance difference ``dd = lambda_f / (4 pi) * dphi`` (eq. 8). The jump
  correction and the candidates work on ``dd``, where the ambiguity step is
  ``wrap * lambda_f / (4 pi)`` (lambda / 2 for a 2 pi wrap); a network trained at another
  frequency gets ``4 pi dd / lambda_model``, i.e. the difference scaled to its frequency.
- *Gaps.* Jump correction cannot bridge a long gap (the tag may move by more than a quarter
  wavelength of distance difference meanwhile), so the kept times are split into *trust
  intervals* at gaps longer than ``trust_gap_s``; each one is independent
  (section IV-C) with its own candidates.
- *Offsets.* The paper assumes calibrated phase. ``reference_offsets`` estimates per-antenna,
  per-frequency offsets from static reference tags at known places (the circular mean of
  ``phase - 4 pi d / lambda``); without reference tags the offsets are taken as zero.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import EstimationError
from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import TWO_PI, wavelength_m, wrap_centred, wrap_phase

#: Spacing of the common time base (20 Hz); the paper does not give one.
DEFAULT_DT_S = 0.05
#: Length of the windows in which every antenna must have been read often enough.
DEFAULT_WINDOW_S = 0.5
#: Reads of each antenna a window needs for interpolation to count as reliable there.
DEFAULT_MIN_READS_PER_WINDOW = 2
#: Longest interval between two reads of an antenna that linear interpolation may bridge.
DEFAULT_MAX_GAP_S = 0.25
#: Gap between kept times beyond which the jump correction starts a new trust interval.
DEFAULT_TRUST_GAP_S = 0.5
#: The 2 pi jump correction compares each value with the median of this many corrected values.
DEFAULT_JUMP_REFERENCE_SAMPLES = 5
#: Tolerance on the bound |dd| <= d_ab of section II-A1 for noisy sequences, in metres.
DEFAULT_BOUND_MARGIN_M = 0.01
#: Reads of one antenna closer than this are one dwell of the cycling reader on it; within
#: a dwell the phase moves less than half a wrap (2.2 rad in 60 ms at 1 m/s).
DEFAULT_DWELL_GAP_S = 0.05
#: How the wrap count between two reads of one antenna is chosen: "rate" or "shortest".
PHASE_INTERPOLATIONS = ("rate", "shortest")
#: Across a gap between dwells, the first read after it must lie within this fraction of a
#: wrap of the predicted phase (1.5 rad for a 2 pi wrap) for the gap to count as bridged.
WRAP_TOLERANCE = 0.24

#: Carrier frequencies closer than this are the same channel.
_SAME_FREQUENCY_HZ = 1.0


@dataclass(frozen=True)
class AlignedPhases:
    """Every antenna's wrapped phase on one common time base.

    Attributes:
        t_ns: kept times of the common base, increasing, shape (m,).
        phase_rad: port -> interpolated phase in ``[0, wrap)`` at ``t_ns``, shape (m,).
        frequency_hz: carrier frequency at each kept time, shape (m,).
        trust_interval: index of the trust interval (contiguous kept times) of each kept time,
            shape (m,).
        wrap_rad: the reader's phase wrap.
    """

    t_ns: NDArray[np.int64]
    phase_rad: dict[int, NDArray[np.float64]]
    frequency_hz: NDArray[np.float64]
    trust_interval: NDArray[np.int64]
    wrap_rad: float

    def __len__(self) -> int:
        return int(self.t_ns.size)


@dataclass(frozen=True)
class PairDifference:
    """One antenna pair's jump-corrected distance difference and its ambiguity step.

    Attributes:
        pair: ``(a, b)``: the difference is ``d_a - d_b``.
        wrapped_rad: eq. (5), ``phi_a - phi_b`` in ``(-wrap, wrap)``, shape (m,).
        dd_m: jump-corrected distance difference (one reading of it, median in ``[0, step)``
            per trust interval), shape (m,).
        step_m: the ambiguity of ``dd_m``: ``wrap * lambda / (4 pi)`` at each time, shape (m,).
        bound_m: the largest possible ``|d_a - d_b|``, the antennas' distance (section II-A1).
    """

    pair: tuple[int, int]
    wrapped_rad: NDArray[np.float64]
    dd_m: NDArray[np.float64]
    step_m: NDArray[np.float64]
    bound_m: float

    def candidate(self, shift: int) -> NDArray[np.float64]:
        """The candidate sequence ``dd + shift * step``."""
        return self.dd_m + shift * self.step_m


def _frequency_runs(t_ns: NDArray[np.int64], frequency_hz: NDArray[np.float64]) -> NDArray[np.int64]:
    """Index of the run of constant carrier frequency each read (in time order) belongs to."""
    change = np.ones(t_ns.size, dtype=bool)
    change[1:] = np.abs(np.diff(frequency_hz)) > _SAME_FREQUENCY_HZ
    return np.cumsum(change) - 1


@dataclass(frozen=True)
class _Dwells:
    """One antenna's reads of one frequency cut into dwells, each unwrapped and line-fitted."""

    t_s: NDArray[np.float64]
    unwrapped: NDArray[np.float64]
    starts: NDArray[np.int64]
    ends: NDArray[np.int64]
    slope: NDArray[np.float64]
    information: NDArray[np.float64]
    mid_s: NDArray[np.float64]


def _dwells(t_s: NDArray[np.float64], phase_rad: NDArray[np.float64], wrap_rad: float, dwell_gap_s: float) -> _Dwells:
    starts = np.flatnonzero(np.r_[True, np.diff(t_s) > dwell_gap_s])
    ends = np.r_[starts[1:], t_s.size]
    out = np.asarray(phase_rad, dtype=float).copy()
    slope, information, mid = np.zeros(starts.size), np.zeros(starts.size), np.zeros(starts.size)
    for j, (s, e) in enumerate(zip(starts, ends)):
        out[s:e] = np.unwrap(out[s:e], period=wrap_rad)
        mid[j] = np.mean(t_s[s:e])
        tc = t_s[s:e] - mid[j]
        information[j] = float(tc @ tc)
        if information[j] > 0:
            # least-squares phase rate of the dwell
            slope[j] = float(tc @ (out[s:e] - np.mean(out[s:e]))) / information[j]
    return _Dwells(t_s, out, starts, ends, slope, information, mid)


def unwrap_dwells(
    t_ns: NDArray[np.int64],
    phase_rad: NDArray[np.float64],
    wrap_rad: float,
    dwell_gap_s: float = DEFAULT_DWELL_GAP_S,
    partner: tuple[NDArray[np.int64], NDArray[np.float64]] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Unwraps one antenna's reads of one carrier frequency, bridging the gaps between dwells.

    Within a dwell (reads less than ``dwell_gap_s`` apart) consecutive reads are taken to be
    less than half a wrap apart. Across a longer gap the wrap count is the one that brings
    the first read after the gap nearest to ``phase_before + rate * gap``. ``rate`` is the
    least-squares phase rate of the dwells on both sides of the gap and of the partner
    antenna's dwells inside it (the other antenna of the pair, a fraction of a wavelength
    away, sees nearly the same phase rate, and a cycling reader reads it in the middle of
    the gap), weighted by their information (sum of squared time deviations). A gap is
    *unreliable* when the first read after it misses the prediction by more than
    ``WRAP_TOLERANCE`` of a wrap: the wrap count is then a guess, and interpolation across the
    gap is said to fail.

    Args:
        t_ns: read times, increasing.
        phase_rad: wrapped phases.
        wrap_rad: the phase wrap.
        dwell_gap_s: longest gap within a dwell.
        partner: ``(t_ns, phase_rad)`` of the partner antenna's reads of the same frequency.

    Returns:
        ``(unwrapped, unreliable)``: the phases plus whole wraps, and for every read whether
        the gap before it could not be bridged reliably.
    """
    t0 = int(t_ns[0])
    own = _dwells((np.asarray(t_ns, dtype=np.int64) - t0) * 1e-9, phase_rad, wrap_rad, dwell_gap_s)
    other = None
    if partner is not None and len(partner[0]):
        other = _dwells((np.asarray(partner[0], dtype=np.int64) - t0) * 1e-9, partner[1], wrap_rad, dwell_gap_s)
    out, t = own.unwrapped, own.t_s
    unreliable = np.zeros(t.size, dtype=bool)
    for j in range(1, own.starts.size):
        before, after = own.ends[j - 1] - 1, own.starts[j]
        gap = t[after] - t[before]
        slopes = [own.slope[j - 1], own.slope[j]]
        weights = [own.information[j - 1], own.information[j]]
        if other is not None:
            inside = (other.mid_s > t[before]) & (other.mid_s < t[after])
            slopes += other.slope[inside].tolist()
            weights += other.information[inside].tolist()
        total = float(np.sum(weights))
        rate = float(np.dot(weights, slopes)) / total if total > 0 else 0.0
        miss = out[before] + rate * gap - out[after]
        k = np.round(miss / wrap_rad)
        unreliable[after] = abs(miss - k * wrap_rad) > WRAP_TOLERANCE * wrap_rad
        out[own.starts[j] : own.ends[j]] += k * wrap_rad
    return out, unreliable


def align_reads(
    reads: TagReads,
    pairs: Sequence[tuple[int, int]],
    *,
    wrap_rad: float = TWO_PI,
    dt_s: float = DEFAULT_DT_S,
    window_s: float = DEFAULT_WINDOW_S,
    min_reads_per_window: int = DEFAULT_MIN_READS_PER_WINDOW,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
    trust_gap_s: float = DEFAULT_TRUST_GAP_S,
    phase_interpolation: str = "rate",
    dwell_gap_s: float = DEFAULT_DWELL_GAP_S,
) -> AlignedPhases:
    """Interpolates every antenna's phase onto a common time base ([P2] IV-A, Fig. 13a).

    Args:
        reads: one tag's reads (any antennas; those in no pair are ignored).
        pairs: the antenna pairs; every antenna of them is aligned.
        wrap_rad: the reader's phase wrap (``2 pi`` or ``pi``).
        dt_s: spacing of the common time base.
        window_s: length of the windows the read-rate test works on.
        min_reads_per_window: reads every antenna needs in a window for it to be kept.
        max_gap_s: longest gap between two reads of an antenna that interpolation bridges.
        trust_gap_s: a gap longer than this between kept times starts a new trust interval.
        phase_interpolation: ``rate`` (wrap counts from the phase rate, see
            :func:`unwrap_dwells`) or ``shortest`` (the shorter way round between two reads).
        dwell_gap_s: longest gap within a dwell of reads (``rate`` only).

    Returns:
        The aligned phases on the kept times.

    Raises:
        EstimationError: an antenna of the pairs is never read, or no time can be kept.
    """
    if phase_interpolation not in PHASE_INTERPOLATIONS:
        raise EstimationError(
            f"phase_interpolation {phase_interpolation!r} is not one of {', '.join(PHASE_INTERPOLATIONS)}"
        )
    ports = sorted({int(p) for pair in pairs for p in pair})
    partners = {p: sorted({int(b) for a, b in pairs if a == p} | {int(a) for a, b in pairs if b == p}) for p in ports}
    keep = np.isin(reads.antenna, ports)
    order = np.argsort(reads.t_ns[keep], kind="stable")
    t_all = reads.t_ns[keep][order]
    ant_all = reads.antenna[keep][order]
    phase_all = reads.phase_rad[keep][order]
    freq_all = reads.frequency_hz[keep][order]
    missing = [p for p in ports if not np.any(ant_all == p)]
    if missing:
        raise EstimationError(
            f"antenna(s) {', '.join(map(str, missing))} never read the tag; the pairs need every antenna"
        )
    run_all = _frequency_runs(t_all, freq_all)

    t0 = int(t_all[0])
    dt_ns = int(round(dt_s * 1e9))
    window_ns = int(round(window_s * 1e9))
    grid = np.arange(t0, int(t_all[-1]) + 1, dt_ns, dtype=np.int64)
    window = (grid - t0) // window_ns
    n_windows = int(window[-1]) + 1
    valid = np.ones(grid.size, dtype=bool)
    grid_run = np.full(grid.size, -1, dtype=np.int64)
    phases: dict[int, NDArray[np.float64]] = {}
    for port in ports:
        mine = ant_all == port
        tp, php, runp = t_all[mine], phase_all[mine], run_all[mine]
        counts = np.bincount((tp - t0) // window_ns, minlength=n_windows)[:n_windows]
        # the bracketing reads tp[i0] <= t <= tp[i1]
        i1 = np.searchsorted(tp, grid, side="left")
        exact = (i1 < tp.size) & (tp[np.minimum(i1, tp.size - 1)] == grid)
        i0 = np.where(exact, i1, i1 - 1)
        inside = (i0 >= 0) & (i1 < tp.size)
        i0c, i1c = np.clip(i0, 0, tp.size - 1), np.clip(i1, 0, tp.size - 1)
        gap_ok = (tp[i1c] - tp[i0c]) <= max_gap_s * 1e9
        same_run = runp[i0c] == runp[i1c]
        ok = inside & gap_ok & same_run & (counts[window] >= min_reads_per_window)
        span = (tp[i1c] - tp[i0c]).astype(float)
        alpha = np.where(span > 0, (grid - tp[i0c]) / np.where(span > 0, span, 1.0), 0.0)
        if phase_interpolation == "rate":
            unwrapped = np.empty_like(php)
            unreliable = np.zeros(php.size, dtype=bool)
            mates = np.isin(ant_all, partners[port])
            for r in np.unique(runp):
                here = np.flatnonzero(runp == r)
                mate = mates & (run_all == r)
                unwrapped[here], unreliable[here] = unwrap_dwells(
                    tp[here], php[here], wrap_rad, dwell_gap_s, (t_all[mate], phase_all[mate])
                )
            step = unwrapped[i1c] - unwrapped[i0c]
            ok &= ~(unreliable[i1c] & (i1c != i0c))
        else:
            step = wrap_centred(php[i1c] - php[i0c], wrap_rad)
        # all antennas must interpolate within the same run of one carrier frequency
        ok &= (grid_run < 0) | (grid_run == runp[i0c])
        grid_run = np.where(ok, runp[i0c], grid_run)
        valid &= ok
        # linear interpolation, wrapped back into [0, wrap) (the form of eq. 1)
        phases[port] = wrap_phase(php[i0c] + alpha * step, wrap_rad)

    if not np.any(valid):
        raise EstimationError(
            "no time where every antenna of the pairs read the tag often enough "
            f"(at least {min_reads_per_window} reads per {window_s:g} s window, gaps up to {max_gap_s:g} s)"
        )
    t_kept = grid[valid]
    run_freq = np.array([freq_all[run_all == r][0] for r in range(int(run_all[-1]) + 1)])
    new_interval = np.ones(t_kept.size, dtype=bool)
    new_interval[1:] = np.diff(t_kept) > trust_gap_s * 1e9
    return AlignedPhases(
        t_ns=t_kept,
        phase_rad={p: ph[valid] for p, ph in phases.items()},
        frequency_hz=run_freq[grid_run[valid]],
        trust_interval=np.cumsum(new_interval) - 1,
        wrap_rad=float(wrap_rad),
    )


def wrapped_difference(phase_a: NDArray[np.float64], phase_b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Eq. (5): the difference of two wrapped phases, in ``(-wrap, wrap)``."""
    return np.asarray(phase_a, dtype=float) - np.asarray(phase_b, dtype=float)


def correct_jumps(
    wrapped_rad: NDArray[np.float64],
    frequency_hz: NDArray[np.float64],
    trust_interval: NDArray[np.int64],
    wrap_rad: float = TWO_PI,
    reference_samples: int = DEFAULT_JUMP_REFERENCE_SAMPLES,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Removes the whole-wrap jumps of a phase-difference sequence ([P2] II-A2, Fig. 2).

    Works on distance differences (eq. 8), so a sequence that hops between carrier
    frequencies is corrected too: every value is moved by the whole number of steps
    ``wrap * lambda / (4 pi)`` that brings it nearest to a reference, the median of the last
    ``reference_samples`` corrected values. With ``reference_samples=1`` and one frequency
    this is exactly ``np.unwrap(wrapped, period=wrap)``; the median (our choice, the paper
    gives no algorithm) keeps a glitch of a few samples, where interpolation took a wrong
    wrap count, from shifting the rest of the sequence by a whole wrap. Every trust interval is
    then shifted by whole steps so that its median lies in ``[0, step)``, the reading the
    candidates are counted from.

    Args:
        wrapped_rad: eq. (5) differences in ``(-wrap, wrap)``.
        frequency_hz: carrier frequency of each difference.
        trust_interval: trust interval of each difference; each is corrected on its own.
        wrap_rad: the reader's phase wrap.
        reference_samples: how many previous corrected values the reference is the median of.

    Returns:
        ``(dd_m, step_m)``: the corrected distance difference and its ambiguity step.
    """
    wrapped = np.asarray(wrapped_rad, dtype=float)
    # eq. (8): dd = lambda / (4 pi) * dphi
    scale = wavelength_m(frequency_hz) / (4.0 * np.pi)
    step = wrap_rad * scale
    raw = wrapped * scale
    out = np.empty_like(raw)
    m = max(int(reference_samples), 1)
    for s in np.unique(trust_interval):
        idx = np.flatnonzero(trust_interval == s)
        seq, st = raw[idx], step[idx]
        corrected = np.empty_like(seq)
        corrected[0] = seq[0]
        for i in range(1, seq.size):
            reference = corrected[i - 1] if m == 1 else np.median(corrected[max(0, i - m) : i])
            corrected[i] = seq[i] + np.round((reference - seq[i]) / st[i]) * st[i]
        corrected -= np.floor(np.median(corrected / st)) * st
        out[idx] = corrected
    return out, step


def candidate_shifts(
    sequence_m: NDArray[np.float64],
    step_m: NDArray[np.float64],
    bound_m: float,
    margin_m: float = DEFAULT_BOUND_MARGIN_M,
) -> list[int]:
    """The whole-step shifts ``j`` for which ``sequence + j * step`` stays within the bound.

    Section II-A3: "If there are values exceeding the phase difference limits the
    corresponding phase difference sequence is rejected". For a pair spaced below lambda / 2
    and a sequence with its median in ``[0, step)`` the answer is at most ``[0, -1]``.
    When noise pushes every reading over the bound somewhere, the shifts that exceed it the
    least are kept rather than none (a choice: the paper never meets that case).

    Args:
        sequence_m: a (smoothed) distance-difference sequence.
        step_m: its ambiguity step at each time.
        bound_m: the largest possible ``|d_a - d_b|``.
        margin_m: tolerance on the bound.

    Returns:
        The surviving shifts, in the order 0, -1, 1, -2, 2, ...
    """
    seq = np.asarray(sequence_m, dtype=float)
    step = np.asarray(step_m, dtype=float)
    reach = int(np.ceil((bound_m + margin_m + np.max(np.abs(seq))) / np.min(step))) + 1
    shifts = [0]
    for k in range(1, reach + 1):
        shifts += [-k, k]
    excess = np.array([np.max(np.abs(seq + j * step)) - (bound_m + margin_m) for j in shifts])
    inside = [j for j, e in zip(shifts, excess) if e <= 0.0]
    if inside:
        return inside
    best = np.min(excess)
    return [j for j, e in zip(shifts, excess) if e <= best + 1e-12]


def pair_differences(
    aligned: AlignedPhases,
    pairs: Sequence[tuple[int, int]],
    antenna_positions: Mapping[int, Sequence[float]],
    offsets_rad: Mapping[tuple[int, float], float] | None = None,
    reference_samples: int = DEFAULT_JUMP_REFERENCE_SAMPLES,
) -> list[PairDifference]:
    """Phase differences of every pair, jump-corrected, as distance differences.

    Args:
        aligned: the aligned phases.
        pairs: antenna pairs ``(a, b)``; the difference is ``d_a - d_b``.
        antenna_positions: port -> ``(x, y, z)``, for the bound ``d_ab`` of each pair.
        offsets_rad: ``(port, frequency_hz) -> offset`` subtracted from the phases before
            differencing (calibration); missing entries are zero.
        reference_samples: see :func:`correct_jumps`.

    Returns:
        One :class:`PairDifference` per pair, in the order of ``pairs``.
    """
    calibrated = {}
    for port, phase in aligned.phase_rad.items():
        offset = np.zeros(len(aligned))
        if offsets_rad:
            for (p, f), value in offsets_rad.items():
                if p == port:
                    offset[np.abs(aligned.frequency_hz - f) <= _SAME_FREQUENCY_HZ] = value
        calibrated[port] = wrap_phase(phase - offset, aligned.wrap_rad)
    out = []
    for a, b in pairs:
        wrapped = wrapped_difference(calibrated[a], calibrated[b])
        dd, step = correct_jumps(
            wrapped, aligned.frequency_hz, aligned.trust_interval, aligned.wrap_rad, reference_samples
        )
        bound = float(np.linalg.norm(np.asarray(antenna_positions[a], float) - np.asarray(antenna_positions[b], float)))
        out.append(PairDifference(pair=(int(a), int(b)), wrapped_rad=wrapped, dd_m=dd, step_m=step, bound_m=bound))
    return out


def reference_offsets(
    reads: TagReads,
    reference_tags: Sequence[Mapping[str, float]],
    antenna_positions: Mapping[int, Sequence[float]],
    wrap_rad: float = TWO_PI,
) -> dict[tuple[int, float], float]:
    """Per-antenna, per-frequency phase offsets from static reference tags at known places.

    For every read of a reference tag, ``phase - 4 pi d / lambda`` ([P2] eq. 1 without noise) is an
    observation of the offset of its (antenna, frequency); the offset is their circular mean
    over all reads and reference tags (on the circle of circumference ``wrap``), as the
    factor-graph tracker computes it (:class:`fg_rfid.fixed.calibration.PhaseOffsetCalibration`).

    Args:
        reads: reads of all EPCs (those of the reference tags are used).
        reference_tags: the setup's ``reference_tags``: ``{"epc", "x", "y", "z"}``.
        antenna_positions: port -> ``(x, y, z)``.
        wrap_rad: the reader's phase wrap.

    Returns:
        ``(port, frequency_hz) -> offset`` in ``[0, wrap)``; empty when no reference tag is read.
    """
    calibration = PhaseOffsetCalibration(reference_tags, antenna_positions, wrap_rad)
    calibration.add(reads)
    return calibration.offsets()
