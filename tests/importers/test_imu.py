"""fg_rfid.importers.imu: IMU logs, yaw as logged or from a Madgwick filter."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fg_rfid.importers import import_logs
from fg_rfid.importers.imu import madgwick_yaw
from fg_rfid.recording import COMMAND, YAW, open_recording
from tests.importers.logs import DATA, HANDHELD_MAP, rejected_lines


def test_imu_nine_axis_log_gives_yaw_from_madgwick(tmp_path: Path) -> None:
    imu = DATA / "imu_marg.csv"  # flat, turning counter-clockwise at 0.5 rad/s for 2 s
    out = tmp_path / "marg.mcap"
    report = import_logs("csv", [DATA / "handheld_reads.csv"], out, imu=imu, mapping=HANDHELD_MAP)
    assert report.rows_in[str(imu)] == 102 and report.rows_out[YAW] == 101
    assert rejected_lines(report)[52] == "IMU value not a finite number"
    assert report.flag("missing_topics").details["topics"] == [COMMAND]
    yaw = open_recording(out).yaw()
    assert yaw.yaw_rad[0] == pytest.approx(0.3, abs=1e-3)  # the magnetometer fixes the start
    assert np.unwrap(yaw.yaw_rad)[-1] - yaw.yaw_rad[0] == pytest.approx(1.0, abs=0.03)


@pytest.mark.parametrize("with_magnetometer", [True, False])
def test_madgwick_constant_rate_rotation(with_magnetometer: bool) -> None:
    rate, duration, psi0 = -0.8, 4.0, 1.0
    t = np.arange(0.0, duration + 1e-9, 0.01)
    psi = psi0 + rate * t
    field = np.array([0.2, 0.0, -0.45])
    mag = np.stack([np.cos(psi) * field[0], -np.sin(psi) * field[0], np.full(t.size, field[2])], axis=1)
    samples = np.hstack([np.tile([0.0, 0.0, rate], (t.size, 1)), np.tile([0.0, 0.0, 9.81], (t.size, 1))])
    if with_magnetometer:
        samples = np.hstack([samples, mag])
    yaw = madgwick_yaw(np.round(t * 1e9).astype(np.int64), samples)
    assert np.unwrap(yaw)[-1] - yaw[0] == pytest.approx(rate * duration, abs=0.03)
