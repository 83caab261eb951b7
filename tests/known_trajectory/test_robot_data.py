"""A small regression on the real robot drive (experiment 12, three antennas): three tags."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fg_rfid.known_trajectory import KnownTrajectoryOptions, fit_known_trajectory
from fg_rfid.known_trajectory.platform import merge_platform
from fg_rfid.recording import DEVICE_POSE, READS, open_recording, write_recording

ROBOT = Path(__file__).resolve().parents[2] / "data" / "robot-warehouse-train"
#: The settings comparisons/known_trajectory_robot.py chooses from (its "beam 70 deg").
OPTIONS = KnownTrajectoryOptions(multipath=False, knot_spacing_m=0.1, noise_iterations=1)


def test_three_tags_of_a_real_drive(tmp_path: Path) -> None:
    """The first three tags (EPC order) of drive 12: each recording cut to their reads, merged into
    one platform recording, each tag in front of the antenna, 2-D median error under 0.2 m."""
    truth = json.loads((ROBOT / "truth.json").read_text())["cc12_first.mcap"]
    epcs = sorted(truth)[:3]
    cut = []
    for name in ("first", "second", "third"):
        recording = open_recording(ROBOT / f"cc12_{name}.mcap")
        reads = recording.reads()
        reads = reads.select(np.isin(reads.epc, epcs))
        poses = [
            {"t_ns": int(m["t_ns"]), "x": m["x"], "y": m["y"], "z": m["z"], "yaw_rad": m["yaw_rad"]}
            for _, m in recording.messages([DEVICE_POSE])
        ]
        cut.append(tmp_path / f"{name}.mcap")
        write_recording(cut[-1], recording.setup, {READS: reads.to_messages(), DEVICE_POSE: poses})
    merge_platform(cut, tmp_path / "drive.mcap")
    drive = open_recording(tmp_path / "drive.mcap")
    reads, poses, setup = drive.reads(), drive.device_poses(), drive.setup
    errors, heights = [], []
    for epc in epcs:
        fit = fit_known_trajectory(
            reads.select(reads.epc == epc), poses, setup.area,
            phase_wrap_rad=setup.phase_wrap_rad, antennas=setup.antennas, options=OPTIONS,
        )
        errors.append(float(np.hypot(*(fit.position[:2] - np.asarray(truth[epc][:2])))))
        heights.append(abs(fit.position[2] - truth[epc][2]))
    assert np.median(errors) < 0.2
    assert max(errors) < 1.0  # none on the mirror side of its lane (about 2 m away)
