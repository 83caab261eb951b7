"""Logs, constants and checks the importer tests share (files in tests/data/import/)."""

from __future__ import annotations

from pathlib import Path

from fg_rfid.importers import ImportReport
from fg_rfid.recording import open_recording

DATA = Path(__file__).parents[1] / "data" / "import"
ETSI_HZ = [865.7e6, 866.3e6, 866.9e6, 867.5e6]
HANDHELD_MAP = "t=time_s:s,epc=tag,antenna=ant,phase=phase_deg:deg,frequency=freq_mhz:mhz,rssi=rssi"
FIXED = {"mode": "fixed", "antennas": [{"port": 1, "x": 0.0, "y": 0.0, "z": 1.0}]}


def assert_accounted(report: ImportReport) -> None:
    """Every input row is either written or rejected."""
    assert sum(report.rows_in.values()) == sum(report.rows_out.values()) + len(report.rejected)


def rejected_lines(report: ImportReport) -> dict[int | None, str]:
    return {r.line: r.reason for r in report.rejected}


def read_messages(path: Path, topic: str) -> list[dict]:
    return [m for _, m in open_recording(path).messages([topic])]
