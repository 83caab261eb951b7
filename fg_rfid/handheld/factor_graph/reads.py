"""A segment's reads prepared for its phase factor: the device's rotation at every read from
the IMU, the splines of the hand's wobble and of the heading error, the MOVE's step profile."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fg_rfid.handheld.factor_graph.imu import HeadingWander, YawTrack
from fg_rfid.handheld.factor_graph.spline import cubic_bspline_basis
from fg_rfid.handheld.factor_graph.variables import UserPose
from fg_rfid.handheld.session import Move, Scan, Turn
from fg_rfid.signal import SPEED_OF_LIGHT_M_S


@dataclass
class SegmentReads:
    """A segment's reads before unwrapping: times from the segment's start, reported phase,
    the session's unwrapped phase and runs, wavenumbers, device rotations and their sigma, the
    MOVE's step fraction, the wobble basis and the heading error's basis and prior sigmas."""

    t_s: NDArray[np.float64]
    reported_rad: NDArray[np.float64]
    session_phase_rad: NDArray[np.float64]
    run: NDArray[np.int64]
    wavenumber: NDArray[np.float64]
    rot_rad: NDArray[np.float64]
    rot_sigma_rad: NDArray[np.float64]
    fraction: NDArray[np.float64] | None
    basis: NDArray[np.float64]
    heading_basis: NDArray[np.float64]
    heading_sigma: NDArray[np.float64]


def segment_reads(seg: Scan | Turn | Move, anchor: UserPose, yaw: YawTrack | None, rot_rad: NDArray[np.float64] | None,
                  moving: bool, wobble_knot_s: float, wander: HeadingWander) -> SegmentReads | None:
    """The segment's reads with device rotations, their sigma, the MOVE fraction and the
    splines' bases; ``None`` when the segment has no read.

    Args:
        seg: the segment.
        anchor: the pose whose facing the rotations are relative to (the SCAN's own, or the
            last pose before a TURN or MOVE).
        yaw: the session's smoothed IMU yaw; ``None`` takes ``rot_rad`` (or a device held
            straight ahead) with the wander's sigma.
        rot_rad: the SCAN's own rotations, used without IMU samples.
        moving: a MOVE: the centre walks from pose to pose on a smooth start-stop profile.
        wobble_knot_s: knot spacing of the wobble spline.
        wander: the IMU's heading wander.
    """
    if len(seg) == 0:
        return None
    t_ns = seg.t_ns
    if yaw is None:
        # No IMU samples: the SCAN's own rotations, or a device held straight ahead.
        rot = np.zeros(len(seg)) if rot_rad is None else rot_rad
        rot_sigma = np.full(len(seg), math.radians(wander.sigma_deg))
    else:
        smoothed, sigma = yaw.fit(t_ns, seg.t_start_ns, seg.t_end_ns)
        rot = smoothed - anchor.yaw_rad
        rot_sigma = yaw.white_equivalent_sigma(t_ns, sigma)
    t_rel = (t_ns - seg.t_start_ns).astype(float) * 1e-9
    duration = max(seg.duration_s, 1e-3)
    heading_basis, heading_sigma = wander.heading_basis(t_rel, duration, (anchor.t_ns - seg.t_start_ns) * 1e-9)
    return SegmentReads(
        t_s=t_rel,
        reported_rad=np.asarray(seg.reads.phase_rad, dtype=float),
        session_phase_rad=np.asarray(seg.phase_rad, dtype=float),
        run=np.asarray(seg.run),
        wavenumber=4.0 * np.pi * seg.frequency_hz / SPEED_OF_LIGHT_M_S,
        rot_rad=rot,
        rot_sigma_rad=rot_sigma,
        fraction=step_fraction(t_rel / duration) if moving else None,
        basis=cubic_bspline_basis(t_rel, duration, wobble_knot_s),
        heading_basis=heading_basis,
        heading_sigma=heading_sigma,
    )


def step_fraction(tau: NDArray[np.float64]) -> NDArray[np.float64]:
    """Fraction of a step done at normalised time tau: people start and stop smoothly."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(tau, 0.0, 1.0))


def reads_within(device_xy: NDArray[np.float64], length_m: float) -> NDArray[np.float64]:
    """For every read, how many reads (itself included) lie within ``length_m / 2`` of it along
    the device's path: they see the same multipath, so they count as one measurement of it."""
    step = np.linalg.norm(np.diff(device_xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(step)])
    lo = np.searchsorted(s, s - 0.5 * length_m, side="left")
    hi = np.searchsorted(s, s + 0.5 * length_m, side="right")
    return (hi - lo).astype(float)
