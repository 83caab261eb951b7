"""Radio propagation shared by both simulators: paths, multipath, antenna beam, noise, RSSI.

The reader measures the phase of the round-trip (backscatter) channel. With a one-way channel

    h = exp(-j k d) / d  +  sum_s  gamma_s exp(-j k (r1_s + r2_s)) / (r1_s r2_s),   k = 2 pi / lambda

(the direct path plus one bounce off each point scatterer ``s``, ``r1`` antenna-scatterer,
``r2`` scatterer-tag), the backscattered signal is ``h**2`` and the reported phase is
``-angle(h**2) + offset``: ``4 pi d / lambda + offset`` when there is no scatterer, as in the
phase model of the contract (docs/contract.md section 1). Scatterers bend that phase by an
amount that depends on position and frequency, which is what multipath does to real phase
measurements.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fg_rfid.signal import ChannelPlan, wavelength_m, wrap_phase

#: Free-space reference for the RSSI model: received power at 1 m on boresight, in dBm.
RSSI_AT_1M_DBM = -40.0
#: Weakest backscatter a typical reader decodes, in dBm.
READER_SENSITIVITY_DBM = -80.0


@dataclass(frozen=True)
class Scatterers:
    """Point scatterers: positions (n, 3) and complex reflection coefficients (n,)."""

    positions: NDArray[np.float64]
    gamma: NDArray[np.complex128]

    @classmethod
    def none(cls) -> Scatterers:
        return cls(np.zeros((0, 3)), np.zeros(0, dtype=complex))

    @classmethod
    def random(
        cls,
        rng: np.random.Generator,
        n: int,
        bounds: tuple[float, float, float, float],
        z_range: tuple[float, float] = (0.0, 2.5),
        strength: float = 0.3,
    ) -> Scatterers:
        """``n`` scatterers uniformly in the box ``(x_min, x_max, y_min, y_max)``, each with a
        reflection of magnitude up to ``strength`` and a random phase."""
        x0, x1, y0, y1 = bounds
        pos = np.stack(
            [rng.uniform(x0, x1, n), rng.uniform(y0, y1, n), rng.uniform(z_range[0], z_range[1], n)], axis=1
        )
        gamma = strength * rng.uniform(0.3, 1.0, n) * np.exp(1j * rng.uniform(0, 2 * np.pi, n))
        return cls(pos, gamma)


def one_way_channel(
    antenna_xyz: ArrayLike, tag_xyz: ArrayLike, frequency_hz: ArrayLike, scatterers: Scatterers
) -> NDArray[np.complex128]:
    """One-way complex channel antenna -> tag for n links (positions (n, 3), frequency (n,))."""
    a = np.atleast_2d(np.asarray(antenna_xyz, dtype=float))
    t = np.atleast_2d(np.asarray(tag_xyz, dtype=float))
    k = 2.0 * np.pi / wavelength_m(frequency_hz)
    d = np.maximum(np.linalg.norm(t - a, axis=1), 1e-3)
    h = np.exp(-1j * k * d) / d
    if scatterers.positions.shape[0]:
        r1 = np.maximum(np.linalg.norm(scatterers.positions[None, :, :] - a[:, None, :], axis=2), 1e-3)
        r2 = np.maximum(np.linalg.norm(scatterers.positions[None, :, :] - t[:, None, :], axis=2), 1e-3)
        k2 = np.broadcast_to(np.atleast_1d(k), (a.shape[0],))[:, None]
        h = h + np.sum(scatterers.gamma[None, :] * np.exp(-1j * k2 * (r1 + r2)) / (r1 * r2), axis=1)
    return h


def backscatter_phase(
    antenna_xyz: ArrayLike,
    tag_xyz: ArrayLike,
    frequency_hz: ArrayLike,
    scatterers: Scatterers | None = None,
) -> NDArray[np.float64]:
    """Unwrapped-free round-trip phase ``-angle(h^2)``, continuous with ``4 pi d / lambda``.

    Without scatterers this equals ``4 pi d / lambda`` exactly; with them, the direct-path phase
    plus the (wrapped) perturbation the scatterers add, so the result stays unwrapped.
    """
    a = np.atleast_2d(np.asarray(antenna_xyz, dtype=float))
    t = np.atleast_2d(np.asarray(tag_xyz, dtype=float))
    d = np.linalg.norm(t - a, axis=1)
    direct = 4.0 * np.pi * d / wavelength_m(frequency_hz)
    if scatterers is None or scatterers.positions.shape[0] == 0:
        return direct
    h = one_way_channel(a, t, frequency_hz, scatterers)
    k = 2.0 * np.pi / wavelength_m(frequency_hz)
    # Perturbation relative to the direct path, in (-pi, pi] per one-way trip, doubled.
    ratio = h * np.maximum(d, 1e-3) * np.exp(1j * k * d)
    return direct - 2.0 * np.angle(ratio)


def _cos_off_boresight(antenna_xyz: ArrayLike, boresight_rad: ArrayLike, tag_xyz: ArrayLike) -> NDArray[np.float64]:
    """Cosine of the angle in the xy-plane between an antenna's boresight (its heading) and the tag."""
    a = np.atleast_2d(np.asarray(antenna_xyz, dtype=float))
    t = np.atleast_2d(np.asarray(tag_xyz, dtype=float))
    v = t[:, :2] - a[:, :2]
    return np.cos(np.arctan2(v[:, 1], v[:, 0]) - np.asarray(boresight_rad, dtype=float))


def beam_gain(
    antenna_xyz: ArrayLike, boresight_rad: ArrayLike, tag_xyz: ArrayLike, exponent: float = 2.0
) -> NDArray[np.float64]:
    """Power gain of a patch-like antenna, ``cos(off-boresight angle)^exponent`` in front and a
    weak back lobe (-20 dB) behind; ``boresight_rad`` is the antenna's heading in the xy-plane."""
    c = _cos_off_boresight(antenna_xyz, boresight_rad, tag_xyz)
    return np.where(c > 0, np.maximum(c, 0.0) ** exponent, 0.0) + 0.01


def in_beam(antenna_xyz: ArrayLike, boresight_rad: ArrayLike, tag_xyz: ArrayLike, half_width_rad: float) -> NDArray[np.bool_]:
    """Whether the tag lies within ``+-half_width_rad`` of the antenna's boresight (xy-plane): a
    narrow or partly blocked antenna that decodes nothing outside that cone."""
    return _cos_off_boresight(antenna_xyz, boresight_rad, tag_xyz) >= np.cos(half_width_rad)


def mean_rssi_dbm(distance_m: ArrayLike, gain: ArrayLike) -> NDArray[np.float64]:
    """Backscatter RSSI without shadowing: round-trip free-space loss (40 log10 d), antenna gain twice."""
    d = np.maximum(np.asarray(distance_m, dtype=float), 0.05)
    g = np.asarray(gain, dtype=float)
    return RSSI_AT_1M_DBM - 40.0 * np.log10(d) + 20.0 * np.log10(g)


def rssi_dbm(distance_m: ArrayLike, gain: ArrayLike, rng: np.random.Generator, sigma_db: float = 2.0):
    """Backscatter RSSI: ``mean_rssi_dbm`` plus log-normal shadowing of ``sigma_db``."""
    clean = mean_rssi_dbm(distance_m, gain)
    return clean + rng.normal(0.0, sigma_db, np.shape(clean))


def read_probability(rssi: ArrayLike, softness_db: float = 3.0) -> NDArray[np.float64]:
    """Probability that a read at this RSSI is decoded: a soft step at the reader's sensitivity."""
    return 1.0 / (1.0 + np.exp(-(np.asarray(rssi, dtype=float) - READER_SENSITIVITY_DBM) / softness_db))


def report_phase(
    true_phase_rad: ArrayLike,
    rng: np.random.Generator,
    noise_rad: float,
    wrap_rad: float,
    random_pi: bool = False,
) -> NDArray[np.float64]:
    """What the reader reports: the phase plus Gaussian noise, (optionally) plus a random pi,
    wrapped into ``[0, wrap_rad)``."""
    phase = np.asarray(true_phase_rad, dtype=float)
    phase = phase + rng.normal(0.0, noise_rad, phase.shape)
    if random_pi:
        phase = phase + np.pi * rng.integers(0, 2, phase.shape)
    return wrap_phase(phase, wrap_rad)


class PoissonEvents:
    """Events at random (Poisson) times, each with a random mark, drawn lazily in time order.

    ``cumulative(t)`` is the sum of the marks of every event before ``t``: a reader's
    phase reference that slips by pi now and then, or an IMU heading that steps by a few
    degrees where the magnetic field changes, both of which stay until the next event.
    With ``rate_hz == 0`` nothing is ever drawn from ``rng``.
    """

    def __init__(self, rng: np.random.Generator, rate_hz: float, mark: Callable[[np.random.Generator], float]):
        self._rng = rng
        self._rate_hz = float(rate_hz)
        self._mark = mark
        self._times: list[float] = []
        self._sums: list[float] = [0.0]
        self._horizon_s = 0.0

    @property
    def times_s(self) -> NDArray[np.float64]:
        """The event times drawn so far (seconds since the simulation's start)."""
        return np.asarray(self._times)

    def cumulative(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Sum of the marks of the events before ``t_s`` (seconds since the start, >= 0)."""
        t = np.asarray(t_s, dtype=float)
        if self._rate_hz <= 0.0:
            return np.zeros(t.shape)
        end = float(t.max(initial=0.0))
        while self._horizon_s <= end:
            gap = float(self._rng.exponential(1.0 / self._rate_hz))
            self._horizon_s += gap
            self._times.append(self._horizon_s)
            self._sums.append(self._sums[-1] + float(self._mark(self._rng)))
        index = np.searchsorted(np.asarray(self._times), t, side="right")
        return np.asarray(self._sums)[index]


def poisson_read_times(rng: np.random.Generator, t0_s: float, t1_s: float, rate_hz: float) -> NDArray[np.float64]:
    """Read attempt times of a reader reading at a random (Poisson) rate between t0 and t1."""
    n = rng.poisson(max(rate_hz * (t1_s - t0_s), 0.0))
    return np.sort(rng.uniform(t0_s, t1_s, n))


# Shared by both simulators: their error type, seeding, clock, tag identities, human sway and
# the reader's hopping.

#: Epoch-like start of the simulated clocks, in ns (November 2023); each recording adds a
#: seed-dependent offset of up to a day.
CLOCK_START_NS = 1_700_000_000_000_000_000


def seeded_rng(seed: int, *names: str) -> np.random.SeedSequence:
    """The seed sequence of a simulation named ``names`` (simulator, scenario) with ``seed``.

    Built from a SHA-256 of the names and the seed, not Python's ``hash()``, so the same
    seed gives the same recording in every process and on every machine.
    """
    text = ":".join(("fg_rfid.sim", *names, str(int(seed))))
    digest = hashlib.sha256(text.encode()).digest()
    return np.random.SeedSequence([int.from_bytes(digest[i : i + 4], "little") for i in range(0, 32, 4)])


class HopSchedule:
    """The carrier frequency of a hopping reader at any time, hops drawn lazily in time order.

    Hops last ``plan.dwell_s``; the first hop began at a random time before the simulation's
    start (a reader does not switch on when the user does). Each round visits every channel of
    the plan once, in a new random order (``ChannelPlan.hop_sequence``).
    """

    def __init__(self, plan: ChannelPlan, rng: np.random.Generator):
        self.plan = plan
        self._rng = rng
        self._single = len(plan.frequencies_hz) == 1
        self._start_s = 0.0 if self._single else -float(rng.uniform(0.0, plan.dwell_s))
        self._hops: list[float] = []

    def frequency_at(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Carrier frequency in Hz at times ``t_s`` (seconds since the simulation's start, >= 0)."""
        t = np.asarray(t_s, dtype=float)
        if self._single:
            return np.full(t.shape, self.plan.frequencies_hz[0])
        index = np.floor((t - self._start_s) / self.plan.dwell_s).astype(np.int64)
        needed = int(index.max(initial=-1)) + 1
        while len(self._hops) < needed:
            self._hops.extend(self.plan.hop_sequence(self._rng, len(self.plan.frequencies_hz)).tolist())
        return np.asarray(self._hops)[index] if index.size else np.zeros(t.shape)


def random_epc(rng: np.random.Generator) -> str:
    """A 96-bit EPC as 24 upper-case hex digits, with the E280 prefix of common tag chips."""
    return "E280" + "".join(f"{int(v):X}" for v in rng.integers(0, 16, 20))


class SmoothNoise:
    """A smooth zero-mean random signal of standard deviation ``std``, defined at any time: a
    sum of ``n`` sinusoids with random frequencies in ``[f_lo_hz, f_hi_hz]`` and random phases.
    Human wobble and sway: continuous, so nothing jumps where one motion ends and the next begins."""

    def __init__(self, rng: np.random.Generator, std: float, f_lo_hz: float, f_hi_hz: float, n: int = 4):
        self._amplitude = std * np.sqrt(2.0 / n)
        self._omega = 2.0 * np.pi * rng.uniform(f_lo_hz, f_hi_hz, n)
        self._phase = rng.uniform(0.0, 2.0 * np.pi, n)

    def __call__(self, t_s: ArrayLike) -> NDArray[np.float64]:
        return self._amplitude * np.sin(np.outer(np.asarray(t_s, dtype=float), self._omega) + self._phase).sum(axis=1)
