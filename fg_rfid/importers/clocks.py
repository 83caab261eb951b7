"""Several readers' clocks onto one: offset and drift of each reader's clock, fitted robustly.

A reader stamps its reads with its own clock, off the installation's by an offset (seconds to
hours, if it was set at all) and running fast or slow by tens of ppm. ``import`` puts every
reader's reads on one clock, ``t = t_reader + offset + drift (t_reader - origin)``, fitted one
of two ways:

- **Host timestamps** (:func:`fit_host_clock`): the host that logged a reader's reports wrote
  its own time on each (sllurp lines prefixed by the logging time), on a clock shared by every
  host (NTP). A report reaches its host a few ms after its last read, never before, so the
  fit follows the lower envelope of ``host - reader``: the least difference in each of up to
  ``MAX_WINDOWS`` windows of time, and a Theil-Sen line through those (robust to a stalled
  network). The installation's clock is then the hosts'.
- **A reference tag** (:func:`fit_reference_clock`): a static tag two readers read (a setup's
  ``reference_tags``). Its read rate dips whenever someone passes close to it, for both readers
  at once; the cross-correlation of the two readers' read-rate series (``BIN_S`` bins,
  smoothed over ``SMOOTH_S``, slow changes over ``DETREND_S`` removed) peaks at their clock
  offset. The peak over every lag the logs allow gives the offset to a bin; the peaks in
  windows of ``WINDOW_S``, refined to a fraction of a bin, give a Theil-Sen line whose slope
  is the drift, kept only where it stands out of the windows' scatter (the peak is a fraction
  of a second wide: tens of ppm over a few minutes are beyond it, and a drift fitted to noise
  would do more harm than none). The installation's clock is then the first reader's (in
  input order), and each other reader is fitted against a reader already on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import ClockAlignmentError

#: Most windows of a host-timestamp fit (each gives one point of the lower envelope).
MAX_WINDOWS = 60
#: Reports per window at least, for a window's least latency to be near the true least.
REPORTS_PER_WINDOW = 20
#: Reference-tag fit: bin of the read-rate series, smoothing, detrending.
BIN_S = 0.02
SMOOTH_S = 0.4
DETREND_S = 10.0
#: Windows of the fine lags, searched this far around the coarse one; a drift is kept when
#: the windows' line tells it from their scatter by this many sigmas, and up to this much
#: (two crystals of +-50 ppm and some).
WINDOW_S = 60.0
WINDOW_SEARCH_S = 1.0
DRIFT_SIGNIFICANCE = 3.0
MIN_DRIFT_WINDOWS = 8
MAX_DRIFT_PPM = 150.0
#: Least overlap of the two series, and how far (in robust standard deviations of the
#: correlation over all lags) the overall peak must stand out.
MIN_OVERLAP_S = 30.0
MIN_PEAK_Z = 6.0
#: At least this many windows (of up to ``WINDOW_S``, a quarter of the series at most), whose
#: lags scatter by at most this much about their line.
MIN_WINDOWS = 3
MAX_LAG_SCATTER_S = 0.1
#: Least reads of the reference tag per reader.
MIN_REFERENCE_READS = 50


@dataclass(frozen=True)
class ClockFit:
    """A reader's clock against the installation's: ``t = t_reader + offset_ns + drift *
    (t_reader - origin_ns)``.

    Attributes:
        reader: the reader.
        method: ``host timestamps``, ``reference tag`` or ``reference clock`` (the reader whose
            clock the installation's is).
        offset_ns: installation minus reader time at ``origin_ns``.
        drift: the installation's clock rate against the reader's, minus 1 (a reader 50 ppm
            fast has about ``-50e-6``).
        origin_ns: the reader time the offset holds at (its first read).
        points: the windows the fit used.
        quality: host timestamps: the median latency above the fitted envelope, in ms;
            reference tag: how far the correlation's peak stands out, in robust sigmas.
        epc: the reference tag (``reference tag`` only).
        against: the reader fitted against (``reference tag`` only).
    """

    reader: str
    method: str
    offset_ns: int
    drift: float
    origin_ns: int
    points: int
    quality: float | None = None
    epc: str | None = None
    against: str | None = None

    def apply(self, t_ns: NDArray[np.int64]) -> NDArray[np.int64]:
        """Reader times onto the installation's clock."""
        t = np.asarray(t_ns, dtype=np.int64)
        return t + self.offset_ns + np.round((t - self.origin_ns) * self.drift).astype(np.int64)

    def to_json(self) -> dict[str, object]:
        out: dict[str, object] = {
            "reader": self.reader, "method": self.method, "offset_ns": self.offset_ns,
            "drift_ppm": round(self.drift * 1e6, 4), "origin_ns": self.origin_ns, "points": self.points,
        }
        if self.quality is not None:
            out["latency_ms" if self.method == "host timestamps" else "peak_sigmas"] = round(self.quality, 3)
        if self.epc is not None:
            out["epc"], out["against"] = self.epc, self.against
        return out


def _theil_sen(x: NDArray[np.float64], y: NDArray[np.float64]) -> tuple[float, float]:
    """``(slope, intercept)`` of the Theil-Sen line: the median of every pairwise slope."""
    if x.size < 3:
        return 0.0, float(np.median(y))
    i, j = np.triu_indices(x.size, 1)
    dx = x[j] - x[i]
    ok = dx != 0
    slope = float(np.median((y[j] - y[i])[ok] / dx[ok])) if ok.any() else 0.0
    return slope, float(np.median(y - slope * x))


def fit_host_clock(reader: str, reader_ns: NDArray[np.int64], host_ns: NDArray[np.int64]) -> ClockFit:
    """Fits a reader's clock to its host's from its reports.

    Args:
        reader: the reader's name (for messages).
        reader_ns: each report's latest read time, on the reader's clock.
        host_ns: the time the host logged each report, on the hosts' clock.

    Raises:
        ClockAlignmentError: no report.
    """
    r = np.asarray(reader_ns, dtype=np.int64)
    h = np.asarray(host_ns, dtype=np.int64)
    if not r.size:
        raise ClockAlignmentError(f"{reader}: no report with a host timestamp to align its clock by")
    origin = int(r.min())
    x = (r - origin).astype(float)
    d = h - r
    d0 = int(np.median(d))
    y = (d - d0).astype(float)
    windows = int(np.clip(r.size // REPORTS_PER_WINDOW, 1, MAX_WINDOWS))
    edges = np.linspace(0.0, x.max() + 1.0, windows + 1)
    which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, windows - 1)
    xs, ys = [], []
    for w in range(windows):
        here = np.flatnonzero(which == w)
        if here.size:
            k = here[np.argmin(y[here])]
            xs.append(x[k])
            ys.append(y[k])
    slope, intercept = _theil_sen(np.asarray(xs), np.asarray(ys))
    spread = float(np.median(y - (intercept + slope * x))) / 1e6
    return ClockFit(reader, "host timestamps", d0 + int(round(intercept)), slope, origin, len(xs), quality=spread)


def _rate_series(t_ns: NDArray[np.int64], start_ns: int, bins: int, bin_s: float) -> NDArray[np.float64]:
    """The read rate in ``bins`` bins of ``bin_s`` from ``start_ns``: smoothed, detrended,
    scaled to unit variance."""
    k = np.floor((np.asarray(t_ns) - start_ns) / (bin_s * 1e9)).astype(np.int64)
    k = k[(k >= 0) & (k < bins)]
    rate = np.bincount(k, minlength=bins).astype(float)

    def box(x: NDArray[np.float64], seconds: float) -> NDArray[np.float64]:
        width = max(int(round(seconds / bin_s)), 1)
        c = np.concatenate([[0.0], np.cumsum(x)])
        lo = np.clip(np.arange(x.size) - width // 2, 0, x.size)
        hi = np.clip(lo + width, 0, x.size)
        return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)

    smooth = box(rate, SMOOTH_S)
    series = smooth - box(smooth, DETREND_S)
    std = series.std()
    return series / std if std > 0 else series


def _peak(values: NDArray[np.float64]) -> float:
    """Index of the largest value, refined by a parabola through it and its neighbours."""
    k = int(np.argmax(values))
    if 0 < k < values.size - 1:
        a, b, c = values[k - 1], values[k], values[k + 1]
        denom = a - 2 * b + c
        if denom < 0:
            return k + 0.5 * (a - c) / denom
    return float(k)


def fit_reference_clock(
    reader: str, against: str, epc: str, reference_ns: NDArray[np.int64], reader_ns: NDArray[np.int64]
) -> ClockFit:
    """Fits ``reader``'s clock to ``against``'s (already on the installation's clock) from both
    readers' reads of the static tag ``epc``.

    Args:
        reader: the reader to fit.
        against: the reader whose clock is the installation's (or already fitted to it).
        epc: the reference tag.
        reference_ns: ``against``'s reads of ``epc``, on the installation's clock.
        reader_ns: ``reader``'s reads of ``epc``, on its own clock.

    Raises:
        ClockAlignmentError: too few reads of the tag, too little overlap, or no clear peak of
            the correlation (nothing passed by the tag, or the logs do not overlap in time).
    """
    a = np.sort(np.asarray(reference_ns, dtype=np.int64))
    b = np.sort(np.asarray(reader_ns, dtype=np.int64))
    what = f"cannot align {reader}'s clock to {against}'s by reference tag {epc}"
    if min(a.size, b.size) < MIN_REFERENCE_READS:
        raise ClockAlignmentError(f"{what}: {min(a.size, b.size)} reads by one of them, fewer than {MIN_REFERENCE_READS}")
    bins_a = int((a[-1] - a[0]) / (BIN_S * 1e9)) + 1
    bins_b = int((b[-1] - b[0]) / (BIN_S * 1e9)) + 1
    sa, sb = _rate_series(a, int(a[0]), bins_a, BIN_S), _rate_series(b, int(b[0]), bins_b, BIN_S)
    # Lag k (bins): b's bin i + k against a's bin i, i.e. b's clock = a's + (b0 - a0) + k bins.
    n = 1 << int(np.ceil(np.log2(bins_a + bins_b)))
    corr = np.fft.irfft(np.conj(np.fft.rfft(sa, n)) * np.fft.rfft(sb, n), n)
    lags = np.concatenate([np.arange(0, bins_b), np.arange(-bins_a + 1, 0)])
    corr = np.concatenate([corr[:bins_b], corr[n - bins_a + 1 :]])
    # k = -lag in bins of a; overlap of the two series at each lag.
    shift = -lags
    overlap = np.minimum(bins_a, shift + bins_b) - np.maximum(0, shift)
    min_overlap = min(MIN_OVERLAP_S / BIN_S, 0.3 * min(bins_a, bins_b))
    usable = overlap >= min_overlap
    if not usable.any():
        raise ClockAlignmentError(f"{what}: the two logs overlap by less than {MIN_OVERLAP_S:.0f} s of reads")
    normalised = np.where(usable, corr / np.maximum(overlap, 1), -np.inf)
    best = int(np.argmax(normalised))
    values = normalised[usable]
    mad = float(np.median(np.abs(values - np.median(values)))) * 1.4826
    z = (normalised[best] - float(np.median(values))) / mad if mad > 0 else 0.0
    if z < MIN_PEAK_Z:
        raise ClockAlignmentError(
            f"{what}: its reads show no common pattern (correlation peak {z:.1f} robust sigmas, "
            f"needs {MIN_PEAK_Z:.0f}); give logs with host timestamps"
        )
    coarse_ns = int(b[0] - a[0]) - int(shift[best] * BIN_S * 1e9)
    # The lag in windows along a's series, each to a fraction of a bin, near the coarse lag.
    search = int(WINDOW_SEARCH_S / BIN_S)
    # a's bins i whose b bins i + off (at the coarse lag) exist, with room to search about.
    off = int(round((a[0] + coarse_ns - b[0]) / (BIN_S * 1e9)))
    first, last = max(0, search - off), min(bins_a, bins_b - search - off)
    per_window = int(min(WINDOW_S / BIN_S, max(last - first, 0) // (MIN_WINDOWS + 1)))
    xs, ys = [], []
    for lo in range(first, last - per_window + 1, max(per_window, 1)) if per_window > 0 else ():
        piece = sa[lo : lo + per_window]
        scores = np.array([piece @ sb[lo + off + k : lo + off + k + per_window] for k in range(-search, search + 1)])
        if scores.max() <= 0:
            continue
        k_best = _peak(scores) - search  # b's bin lo + off + k_best lines up with a's bin lo
        xs.append((lo + 0.5 * per_window) * BIN_S * 1e9)
        ys.append(float(b[0] - a[0]) + (off + k_best) * BIN_S * 1e9)
    if len(xs) < MIN_WINDOWS:
        raise ClockAlignmentError(f"{what}: the two logs overlap by fewer than {MIN_WINDOWS} windows of {per_window * BIN_S:.0f} s")
    x, y = np.asarray(xs), np.asarray(ys)
    x0 = float(np.median(x))
    slope, lag0 = _theil_sen(x - x0, y)
    sigma = 1.4826 * float(np.median(np.abs(y - (lag0 + slope * (x - x0)))))
    if sigma > MAX_LAG_SCATTER_S * 1e9:
        # A chance peak of the whole series: its windows do not agree on a lag.
        raise ClockAlignmentError(
            f"{what}: the lags of its windows scatter by {sigma / 1e6:.0f} ms (a true one by a few ms); "
            "give logs with host timestamps"
        )
    spread = float(np.sqrt(np.sum((x - x0) ** 2)))
    if x.size < MIN_DRIFT_WINDOWS or abs(slope) * spread < DRIFT_SIGNIFICANCE * max(sigma, BIN_S * 1e9 / 10):
        # A drift the windows cannot tell from their scatter: none (the lags' median).
        slope, lag0 = 0.0, float(np.median(y))
    slope = float(np.clip(slope, -MAX_DRIFT_PPM * 1e-6, MAX_DRIFT_PPM * 1e-6))
    # reader time = installation time + lag0 + slope (t - t0), t0 = a[0] + x0: inverted.
    origin = int(round(a[0] + x0 + lag0))
    return ClockFit(
        reader, "reference tag", -int(round(lag0)), -slope / (1.0 + slope) if slope else 0.0, origin, len(xs), quality=float(z), epc=epc, against=against,
    )
