"""fg_rfid.importers.timebase: the clock rule across inputs."""

from __future__ import annotations

from pathlib import Path

import pytest

from fg_rfid.errors import ImportFormatError
from fg_rfid.importers import CLOCK_SET_AFTER_NS, import_logs
from fg_rfid.recording import READS, YAW, open_recording
from tests.importers.logs import DATA, FIXED, rejected_lines


def test_inputs_on_different_clocks_are_refused(tmp_path: Path) -> None:
    imu = tmp_path / "imu.csv"
    imu.write_text("t,yaw_rad\n0.0,0.1\n0.1,0.2\n")
    with pytest.raises(ImportFormatError, match="not on one clock"):
        import_logs("octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap", imu=imu)


def test_imu_on_the_reader_clock_is_kept_absolute(tmp_path: Path) -> None:
    imu = tmp_path / "imu.csv"
    imu.write_text("t_us,yaw_rad\n1716200000000000,0.1\n1716200000050000,0.2\n")
    report = import_logs("octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap", imu=imu)
    assert report.rows_out[YAW] == 2 and report.time_offset_ns == 0
    assert open_recording(tmp_path / "x.mcap").yaw().t_ns[0] == 1_716_200_000_000_000_000


def test_one_unset_clock_row_in_a_set_clock_log_is_rejected(tmp_path: Path) -> None:
    src = tmp_path / "outlier.csv"
    lines = (DATA / "octane.csv").read_text().splitlines()
    lines.append("E2801160600002054E8B3C1A,1,903.75,5,5,-51.5,0.1,0,1")
    src.write_text("\n".join(lines) + "\n")
    report = import_logs("octane-csv", [src], tmp_path / "x.mcap", setup=FIXED)
    assert rejected_lines(report)[9] == "time before 2010 in a log whose clock is set"
    assert report.rows_out == {READS: 4}
    assert CLOCK_SET_AFTER_NS == 1_262_304_000 * 10**9
