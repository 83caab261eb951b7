"""The IMU: its yaw smoothed between command markers (``YawTrack``) and the slow wander of an
orientation filter's heading (``HeadingWander``)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fg_rfid import _kernels
from fg_rfid.errors import SessionError
from fg_rfid.handheld.factor_graph.spline import cubic_bspline_basis
from fg_rfid.recording.types import YawSamples


class YawTrack:
    """The IMU yaw, smoothed piecewise between command markers.

    The device's yaw is smooth within a command, but kinks where one starts (a SCAN sweeps off
    from rest), so yaw is smoothed only with samples of the same interval: a local-quadratic
    kernel fit (``yaw_bandwidth_s``) for reads, and the mean of the still pause before a SCAN
    for the facing the SCAN starts with (the contract: the device points straight ahead there).

    Args:
        yaw: unwrapped IMU yaw samples (``Session.yaw``).
        bandwidth_s: kernel width of the local fit.
        noise_rad: white noise of one sample; ``None`` measures it from second differences.
    """

    def __init__(self, yaw: YawSamples, bandwidth_s: float = 0.1, noise_rad: float | None = None):
        if len(yaw) < 2:
            raise SessionError("the session has fewer than 2 IMU yaw samples: rotations cannot be measured")
        self.t_s = (yaw.t_ns - yaw.t_ns[0]).astype(float) * 1e-9
        self.t0_ns = int(yaw.t_ns[0])
        self.yaw = np.asarray(yaw.yaw_rad, dtype=float)
        self.bandwidth_s = float(bandwidth_s)
        self.rate_hz = (len(yaw) - 1) / max(self.t_s[-1] - self.t_s[0], 1e-9)
        if noise_rad is None:
            # White noise e gives second differences of variance 6 sigma^2; the motion's own
            # curvature (a few rad/s^2 times dt^2) is far below that at IMU rates.
            d2 = np.diff(self.yaw, 2)
            mad = np.median(np.abs(d2 - np.median(d2))) if d2.size else 0.0
            noise_rad = 1.4826 * mad / math.sqrt(6.0)
        self.noise_rad = max(float(noise_rad), math.radians(0.05))

    def _sec(self, t_ns: ArrayLike) -> NDArray[np.float64]:
        return (np.asarray(t_ns, dtype=np.int64) - self.t0_ns).astype(float) * 1e-9

    def _interval(self, lo_ns: int, hi_ns: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        lo, hi = self._sec(lo_ns), self._sec(hi_ns)
        i0, i1 = np.searchsorted(self.t_s, [lo, hi], side="left")
        i1 = np.searchsorted(self.t_s, hi, side="right")
        return self.t_s[i0:i1], self.yaw[i0:i1]

    def fit(self, t_ns: ArrayLike, lo_ns: int, hi_ns: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Smoothed yaw and its one-sigma error at ``t_ns``, from the samples in ``[lo, hi]``.

        Local quadratic regression with a Gaussian kernel; ``sigma = noise * ||l||`` with ``l``
        the equivalent kernel, so one-sided fits at an interval's ends come out less certain.
        """
        q = self._sec(t_ns)
        ts, ys = self._interval(lo_ns, hi_ns)
        if ts.size < 4:
            ts, ys = self._interval(lo_ns - int(0.5e9), hi_ns + int(0.5e9))
        if ts.size < 2:
            return np.interp(q, self.t_s, self.yaw), np.full(q.shape, self.noise_rad)
        h = max(self.bandwidth_s, 2.5 / self.rate_hz)
        mean = float(ys.mean())
        fitted, norm = _kernels.local_quadratic(np.ascontiguousarray(q, dtype=float), ts, ys - mean, h)
        return fitted + mean, self.noise_rad * norm

    def still(self, lo_ns: int, hi_ns: int, longest_s: float = 0.6) -> tuple[float, float] | None:
        """Mean yaw of a still interval (its last ``longest_s``) and its sigma; ``None`` if it
        holds fewer than 5 samples."""
        ts, ys = self._interval(max(lo_ns, hi_ns - int(longest_s * 1e9)), hi_ns)
        if ts.size < 5:
            return None
        return float(ys.mean()), self.noise_rad / math.sqrt(ts.size)

    def white_equivalent_sigma(self, read_t_ns: ArrayLike, smoothed_sigma: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per-read rotation sigma that carries the right information when the smoothed errors
        of neighbouring reads are correlated: reads denser than IMU samples share them, so each
        read is worth the IMU samples in its share of time, and never more than its own fit."""
        t = self._sec(read_t_ns)
        if t.size < 2:
            return smoothed_sigma
        spacing = np.gradient(t) if t.size > 2 else np.full(t.size, np.diff(t)[0])
        share = np.maximum(spacing, 1e-4) * self.rate_hz
        return np.maximum(smoothed_sigma, self.noise_rad / np.sqrt(np.maximum(share, 1e-3)))


class HeadingWander:
    """The slow error of an orientation filter's yaw (magnetic disturbances, gyro integration;
    [P1] measured 2 deg), changing over ``time_s``.

    It cancels in a rotation measured over a short time and adds up over a longer one: its
    change over ``dt`` has variance ``2 s^2 (1 - exp(-dt / tau))``.

    Args:
        sigma_deg: the wander's one-sigma size.
        time_s: ``tau``, how long it takes to change.
        knot_s: knot spacing of a SCAN's heading-error spline.
    """

    def __init__(self, sigma_deg: float, time_s: float, knot_s: float):
        self.sigma_deg = float(sigma_deg)
        self.time_s = float(time_s)
        self.knot_s = float(knot_s)

    def variance(self, dt_s: float) -> float:
        """Variance of the wander's change over ``dt_s`` (rad^2)."""
        return 2.0 * math.radians(self.sigma_deg) ** 2 * (1.0 - math.exp(-dt_s / self.time_s))

    def heading_basis(self, t_rel: NDArray[np.float64], duration: float,
                      anchor_rel: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Basis and prior sigmas of the heading error since the anchor pose's facing, at the
        reads' times ``t_rel`` from the segment's start.

        A SCAN's anchor is its own start, where the error is zero by definition: a spline
        ``V(t) = B(t) - B(0)``, its coefficients sized so the error's variance at the end is
        the wander's over the SCAN. A TURN's or MOVE's anchor lies before it: the error is then
        about constant over the segment, one offset sized by the wander since the anchor.
        """
        if anchor_rel >= -1e-6:
            knots = cubic_bspline_basis(np.concatenate([[0.0], [duration], t_rel]), duration, self.knot_s)
            basis = knots[2:] - knots[0]
            spread = float(np.sum((knots[1] - knots[0]) ** 2))
            sigma = math.sqrt(self.variance(duration) / max(spread, 1e-9))
            return basis, np.full(basis.shape[1], sigma)
        mid = 0.5 * duration - anchor_rel
        return np.ones((t_rel.size, 1)), np.array([math.sqrt(self.variance(mid))])
