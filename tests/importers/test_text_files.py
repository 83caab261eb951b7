"""fg_rfid.importers.text_files: text encodings of the logs."""

from __future__ import annotations

from pathlib import Path

from fg_rfid.importers import import_logs
from fg_rfid.recording import READS
from tests.importers.logs import DATA, FIXED


def test_utf16_csv_from_windows(tmp_path: Path) -> None:
    src = tmp_path / "utf16.csv"
    src.write_text((DATA / "octane.csv").read_text(), encoding="utf-16")
    report = import_logs("octane-csv", [src], tmp_path / "x.mcap", setup=FIXED)
    assert report.rows_out == {READS: 4} and len(report.rejected) == 3
