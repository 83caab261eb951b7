"""fg_rfid.importers.octane_csv: Octane and ItemTest CSV exports."""

from __future__ import annotations

from pathlib import Path

import pytest

from fg_rfid.errors import ImportFormatError
from fg_rfid.importers import import_logs
from fg_rfid.recording import READS, open_recording
from tests.importers.logs import DATA, FIXED, assert_accounted, read_messages, rejected_lines


def test_octane_csv(tmp_path: Path) -> None:
    src = DATA / "octane.csv"
    out = tmp_path / "octane.mcap"
    report = import_logs("octane-csv", [src], out, setup=FIXED)
    assert report.rows_in == {str(src): 7} and report.rows_out == {READS: 4}
    assert rejected_lines(report) == {
        4: "phase not a finite number",
        5: "no EPC",
        6: "frequency outside 840-960 MHz",
    }
    assert_accounted(report)
    messages = read_messages(out, READS)
    assert messages[0]["frequency_hz"] == pytest.approx(902.75e6)
    assert messages[0]["phase_rad"] == pytest.approx(1.5708)
    assert messages[1]["doppler_hz"] == pytest.approx(-1.25)
    folded = next(m for m in messages if "seen_count" in m)
    assert folded["seen_count"] == 2 and folded["t_ns"] == 1_716_200_000_080_000_000
    assert 0.0 <= folded["phase_rad"] < 1e-4  # 6.2832 (2 pi, rounded) wraps to 0
    assert len(open_recording(out).reads()) == 4


def test_itemtest_csv_with_preamble_iso_times_and_loose_header(tmp_path: Path) -> None:
    src = DATA / "itemtest.csv"
    out = tmp_path / "itemtest.mcap"
    report = import_logs("octane-csv", [src], out, setup=FIXED)
    assert report.rows_in == {str(src): 4} and report.rows_out == {READS: 3}
    assert rejected_lines(report) == {7: "time is neither a number nor an ISO 8601 datetime"}
    messages = read_messages(out, READS)
    start = 1_716_200_130 * 10**9  # 2024-05-20T10:15:30Z
    assert [m["t_ns"] for m in messages] == [start, start + 20_000_000, start + 40_000_000]
    assert messages[0]["epc"] == "E2801160600002054E8B3C1A"
    assert messages[0]["rssi_dbm"] == pytest.approx(-49.0)


def test_octane_csv_without_a_header_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "noheader.csv"
    src.write_text("1,2,3\n4,5,6\n")
    with pytest.raises(ImportFormatError, match="no header"):
        import_logs("octane-csv", [src], tmp_path / "x.mcap", setup=FIXED)


def test_octane_csv_missing_a_needed_column_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "nophase.csv"
    src.write_text("Epc,AntennaPortNumber,ChannelInMhz,FirstSeenTime\nAB,1,866.9,1716200000000000\n")
    with pytest.raises(ImportFormatError, match="PhaseAngleInRadians"):
        import_logs("octane-csv", [src], tmp_path / "x.mcap", setup=FIXED)
