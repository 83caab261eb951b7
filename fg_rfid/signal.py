"""The signal model: wavelength, phase, wrapping and unwrapping, channel plans, reader units.

Conventions (the contract, docs/contract.md section 1):

    phase = (4 pi / lambda) d + offset   (mod wrap),   lambda = c / f

Phase grows with the antenna-tag distance ``d``. ``wrap`` is 2 pi, or pi for readers whose
phase is pi-ambiguous. ``offset`` is unknown and differs per antenna port and per carrier
frequency, which is why phase is unwrapped per (antenna, frequency) and never across channels.

Raw reader units are converted here and nowhere else (Impinj LLRP extensions as ``sllurp``
reports them): phase 0..4095 for 0..2 pi, RSSI in hundredths of a dBm, Doppler in 1/16 Hz,
timestamps in microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

SPEED_OF_LIGHT_M_S = 299_792_458.0
TWO_PI = 2.0 * np.pi

#: Carrier frequencies a UHF RFID recording may contain; anything else is a unit mistake.
FREQUENCY_RANGE_HZ = (840e6, 960e6)


def wavelength_m(frequency_hz: ArrayLike) -> NDArray[np.float64]:
    """Wavelength in metres of a carrier frequency in hertz."""
    return SPEED_OF_LIGHT_M_S / np.asarray(frequency_hz, dtype=float)


def wrap_phase(phase_rad: ArrayLike, wrap_rad: float = TWO_PI) -> NDArray[np.float64]:
    """Wraps phase into ``[0, wrap_rad)``, as a reader reports it."""
    wrapped = np.mod(np.asarray(phase_rad, dtype=float), wrap_rad)
    # np.mod can return wrap_rad itself for tiny negative inputs; fold it back to 0.
    return np.where(wrapped >= wrap_rad, 0.0, wrapped)


def wrap_centred(angle_rad: ArrayLike, wrap_rad: float = TWO_PI) -> NDArray[np.float64]:
    """Wraps an angle or a phase residual into ``[-wrap/2, wrap/2)``; ``wrap_rad`` is the
    reader's wrap (2 pi, or pi for pi-ambiguous readers)."""
    return np.mod(np.asarray(angle_rad, dtype=float) + 0.5 * wrap_rad, wrap_rad) - 0.5 * wrap_rad


def wrap_to_pi(angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Wraps an angle (or a phase residual) into ``[-pi, pi)``."""
    return wrap_centred(angle_rad, TWO_PI)


def wrap_deg(angle_deg: ArrayLike) -> NDArray[np.float64]:
    """Wraps degrees into ``(-180, 180]``, the contract's bearing range."""
    return 180.0 - np.mod(180.0 - np.asarray(angle_deg, dtype=float), 360.0)


def circular_mean(angle_rad: ArrayLike, period_rad: float = TWO_PI, near: float | None = None) -> float:
    """Mean of values known modulo ``period_rad``.

    Args:
        angle_rad: the values.
        period_rad: their period (a reader's phase wrap, or 2 pi for headings).
        near: shift the mean by whole periods to the one nearest this value (pass the plain
            mean of unwrapped values to keep them unwrapped); ``None`` returns it in
            ``(-period/2, period/2]``.
    """
    z = np.mean(np.exp(1j * (TWO_PI / period_rad) * np.asarray(angle_rad, dtype=float)))
    circ = float(np.angle(z)) * period_rad / TWO_PI
    if near is None:
        return circ
    return circ + period_rad * round((near - circ) / period_rad)


def phase_model(
    distance_m: ArrayLike,
    frequency_hz: ArrayLike,
    offset_rad: ArrayLike = 0.0,
    wrap_rad: float | None = None,
) -> NDArray[np.float64]:
    """Round-trip phase of a tag at ``distance_m``: ``4 pi d / lambda + offset``.

    Args:
        distance_m: antenna-tag distance.
        frequency_hz: carrier frequency.
        offset_rad: the hardware phase offset of this antenna port and frequency.
        wrap_rad: wrap the result into ``[0, wrap_rad)`` as a reader would; ``None`` returns
            the unwrapped phase.

    Returns:
        The phase in radians, broadcast over the inputs.
    """
    phase = 4.0 * np.pi * np.asarray(distance_m, dtype=float) / wavelength_m(frequency_hz)
    phase = phase + np.asarray(offset_rad, dtype=float)
    return phase if wrap_rad is None else wrap_phase(phase, wrap_rad)


def unwrap_phase(phase_rad: ArrayLike, wrap_rad: float = TWO_PI) -> NDArray[np.float64]:
    """Unwraps one contiguous series of phase reported modulo ``wrap_rad``.

    Consecutive reads are assumed to differ by less than ``wrap_rad / 2`` in true phase, which
    holds when the read rate is high enough for the motion (Nyquist for the phase). For a
    pi-ambiguous reader (``wrap_rad = pi``) the result is the true phase up to a constant.
    """
    phase = np.asarray(phase_rad, dtype=float)
    if phase.size == 0:
        return phase.copy()
    return np.unwrap(phase, period=wrap_rad)


def fold_random_pi(phase_rad: ArrayLike) -> NDArray[np.float64]:
    """Removes a reader's random pi jumps by reducing 2 pi-wrapped phase modulo pi.

    Some readers report 2 pi-wrapped phase with an extra pi added at random; modulo pi the
    reports are consistent again, and are then unwrapped with ``wrap_rad = pi``.
    """
    return wrap_phase(phase_rad, np.pi)


def unwrap_per_channel(
    t_ns: ArrayLike,
    phase_rad: ArrayLike,
    antenna: ArrayLike,
    frequency_hz: ArrayLike,
    wrap_rad: float = TWO_PI,
    max_gap_s: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Unwraps phase separately for every (antenna, frequency) channel.

    Unwrapping across channels would mix offsets and wavelengths, so each channel is unwrapped
    on its own. A gap longer than ``max_gap_s`` between two reads of the same channel starts a
    new run: across such a gap the phase may have moved by more than half a wrap and the
    two sides cannot be linked, so each run carries its own unknown offset.

    Args:
        t_ns: read times (any order; each channel is taken in time order).
        phase_rad: reported phase in ``[0, wrap_rad)``.
        antenna: antenna port of each read.
        frequency_hz: carrier frequency of each read.
        wrap_rad: the reader's phase wrap (``2 pi`` or ``pi``).
        max_gap_s: longest gap that unwrapping may bridge; ``None`` bridges any gap.

    Returns:
        ``(unwrapped, run)``: the unwrapped phase in the input order, and for every read the
        index of its run, a contiguous stretch of one channel (0, 1, ... in order of first
        appearance in time).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    phase = np.asarray(phase_rad, dtype=float)
    ant = np.asarray(antenna, dtype=np.int64)
    freq = np.asarray(frequency_hz, dtype=float)
    n = t.size
    unwrapped = np.empty(n, dtype=float)
    run = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return unwrapped, run
    keys = np.stack([ant.astype(float), np.round(freq)], axis=1)
    _, channel = np.unique(keys, axis=0, return_inverse=True)
    channel = channel.ravel()
    order = np.lexsort((t, channel))
    c_sorted, t_sorted = channel[order], t[order]
    new_run = np.ones(n, dtype=bool)
    same_channel = c_sorted[1:] == c_sorted[:-1]
    if max_gap_s is None:
        new_run[1:] = ~same_channel
    else:
        gap = np.diff(t_sorted) > max_gap_s * 1e9
        new_run[1:] = ~same_channel | gap
    run_sorted = np.cumsum(new_run) - 1
    starts = np.flatnonzero(new_run)
    ends = np.append(starts[1:], n)
    phase_sorted = phase[order]
    out_sorted = np.empty(n, dtype=float)
    for s, e in zip(starts, ends):
        out_sorted[s:e] = unwrap_phase(phase_sorted[s:e], wrap_rad)
    unwrapped[order] = out_sorted
    raw_run = np.empty(n, dtype=np.int64)
    raw_run[order] = run_sorted
    # Renumber runs by the time of their first read, so numbering is stable and readable.
    first_time = np.full(run_sorted[-1] + 1, np.iinfo(np.int64).max)
    np.minimum.at(first_time, raw_run, t)
    rank = np.empty_like(first_time)
    rank[np.argsort(first_time, kind="stable")] = np.arange(first_time.size)
    run[:] = rank[raw_run]
    return unwrapped, run


@dataclass(frozen=True)
class ChannelPlan:
    """The carrier frequencies a reader uses and how long it dwells on each."""

    name: str
    frequencies_hz: tuple[float, ...]
    dwell_s: float

    def hop_sequence(self, rng: np.random.Generator, n_hops: int) -> NDArray[np.float64]:
        """Frequencies of ``n_hops`` successive dwells: shuffled rounds over every channel,
        as FCC readers hop (each round is a new permutation)."""
        freqs = np.asarray(self.frequencies_hz)
        if freqs.size == 1:
            return np.full(n_hops, freqs[0])
        rounds = -(-n_hops // freqs.size)
        return np.concatenate([rng.permutation(freqs) for _ in range(rounds)])[:n_hops]


ETSI = ChannelPlan("etsi", (865.7e6, 866.3e6, 866.9e6, 867.5e6), dwell_s=4.0)
FCC = ChannelPlan("fcc", tuple(902.75e6 + 0.5e6 * k for k in range(50)), dwell_s=0.4)


def fixed_plan(frequency_hz: float = 866.9e6) -> ChannelPlan:
    """A reader that stays on one carrier frequency."""
    return ChannelPlan("fixed", (float(frequency_hz),), dwell_s=float("inf"))


def channel_plan(name: str, frequency_hz: float = 866.9e6) -> ChannelPlan:
    """The channel plan called ``name``: ``etsi``, ``fcc`` or ``fixed`` (at ``frequency_hz``)."""
    plans = {"etsi": ETSI, "fcc": FCC}
    if name == "fixed":
        return fixed_plan(frequency_hz)
    if name not in plans:
        raise ValueError(f"unknown channel plan {name!r}: use etsi, fcc or fixed")
    return plans[name]


# Raw reader units (Impinj LLRP custom parameters). Each conversion is audited in one place.

IMPINJ_PHASE_STEPS = 4096


def impinj_phase_to_rad(raw: ArrayLike) -> NDArray[np.float64]:
    """ImpinjRFPhaseAngle, 0..4095 for 0..2 pi, to radians in ``[0, 2 pi)``."""
    values = np.asarray(raw, dtype=float)
    if np.any(~np.isfinite(values)) or np.any((values < 0) | (values >= IMPINJ_PHASE_STEPS)):
        raise ValueError("Impinj phase must be an integer in 0..4095")
    return values * (TWO_PI / IMPINJ_PHASE_STEPS)


def impinj_rssi_to_dbm(raw: ArrayLike) -> NDArray[np.float64]:
    """ImpinjPeakRSSI, in hundredths of a dBm, to dBm."""
    return np.asarray(raw, dtype=float) / 100.0


def impinj_doppler_to_hz(raw: ArrayLike) -> NDArray[np.float64]:
    """ImpinjRFDopplerFrequency, in 1/16 Hz, to Hz."""
    return np.asarray(raw, dtype=float) / 16.0


def microseconds_to_ns(raw_us: ArrayLike) -> NDArray[np.int64]:
    """LLRP timestamps, integer microseconds, to integer nanoseconds."""
    return np.asarray(raw_us, dtype=np.int64) * 1000
