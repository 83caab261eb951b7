"""Simulated known-trajectory recordings for the tests: antennas on a straight pass that face
one side (a robot), with a beam, RSSI and pi-ambiguous phase."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fg_rfid.recording import DEVICE_POSE, READS, DevicePoses, Setup, TagReads, write_recording
from fg_rfid.signal import wavelength_m

FREQUENCY_HZ = 920.625e6
LANE_AREA = {"x_min": -1.0, "x_max": 5.0, "y_min": -2.5, "y_max": 2.5}
POSE_DT_NS = 20_000_000


def straight_pass(
    seed: int,
    tag: np.ndarray,
    boresight_rad: float,
    *,
    antenna_z_m: float = 1.0,
    step_m: float = 0.03,
    noise_rad: float = 0.1,
    wrap_rad: float = np.pi,
    back_gain_db: float = -15.0,
    length_m: float = 4.0,
    rssi_level_db: float = -45.0,
    elevation_curvature_db: float = 0.0,
) -> tuple[TagReads, DevicePoses]:
    """One antenna driven along y = 0 in +x, facing ``boresight_rad``, reading one tag.

    A read every ``step_m`` of path; RSSI ``rssi_level_db`` plus a cosine beam in azimuth
    (``back_gain_db`` behind), a two-way elevation pattern ``-elevation_curvature_db e^2`` and
    the round-trip spreading; phase ``4 pi d / lambda + offset + noise`` modulo ``wrap_rad``.
    A ``tag`` of three coordinates gives its height, of two the antenna's.
    """
    rng = np.random.default_rng(seed)
    n_poses = int(round(length_m / 0.005)) + 1
    x = np.linspace(0.0, length_m, n_poses)
    t_pose = np.arange(n_poses, dtype=np.int64) * POSE_DT_NS
    poses = DevicePoses(
        t_ns=t_pose,
        x=x,
        y=np.zeros(n_poses),
        z=np.full(n_poses, antenna_z_m),
        yaw_rad=np.full(n_poses, boresight_rad),
    )
    read_x = np.arange(0.01, length_m - 0.01, step_m) + rng.uniform(-0.2, 0.2) * step_m
    t = np.interp(read_x, x, t_pose.astype(float)).astype(np.int64)
    antenna = np.column_stack([read_x, np.zeros_like(read_x), np.full_like(read_x, antenna_z_m)])
    d = np.linalg.norm(antenna - np.append(tag, antenna_z_m)[:3][None, :], axis=1)
    off = np.arctan2(tag[1] - antenna[:, 1], tag[0] - antenna[:, 0]) - boresight_rad
    gain_db = np.maximum(20 * np.log10(np.clip(np.cos(off), 1e-6, None)), back_gain_db)
    horizontal = np.hypot(tag[0] - antenna[:, 0], tag[1] - antenna[:, 1])
    elevation = np.arctan2(np.append(tag, antenna_z_m)[2] - antenna_z_m, horizontal)
    gain_db = gain_db - elevation_curvature_db * elevation**2
    rssi = rssi_level_db + gain_db - 40 * np.log10(d) + rng.normal(0, 1.0, d.size)
    heard = rssi > -75.0
    phase = 4 * np.pi * d / wavelength_m(FREQUENCY_HZ) + 1.3 + rng.normal(0, noise_rad, d.size)
    count = int(np.count_nonzero(heard))
    reads = TagReads(
        t_ns=t[heard],
        epc=np.full(count, "E200"),
        antenna=np.ones(count, dtype=np.int64),
        phase_rad=np.mod(phase[heard], wrap_rad),
        frequency_hz=np.full(count, FREQUENCY_HZ),
        rssi_dbm=np.round(rssi[heard] * 2) / 2,
        doppler_hz=np.full(count, np.nan),
    )
    return reads, poses


def write_pass(path: Path, reads: TagReads, poses: DevicePoses, wrap_rad: float = np.pi, **setup: object) -> Path:
    """Writes a single-antenna known_trajectory recording (poses with their boresight)."""
    pose_messages = [
        {"t_ns": int(t), "x": float(x), "y": float(y), "z": float(z), "yaw_rad": float(w)}
        for t, x, y, z, w in zip(poses.t_ns, poses.x, poses.y, poses.z, poses.yaw_rad)
    ]
    write_recording(
        path,
        Setup(mode="known_trajectory", phase_wrap_rad=wrap_rad, area=LANE_AREA, **setup),  # type: ignore[arg-type]
        {READS: reads.to_messages(), DEVICE_POSE: pose_messages},
    )
    return path
