"""Octane SDK / ItemTest CSV exports of tag reports.

The header is found among the first lines (ItemTest may write a preamble) as the first row
naming an EPC column; names are matched ignoring case, spaces and punctuation:

| field | header names | unit |
| --- | --- | --- |
| EPC | ``Epc``, ``EPC``, ``EPC-96`` | hex |
| antenna | ``AntennaPortNumber``, ``Antenna``, ``AntennaPort``, ``AntennaID`` | 1-based port |
| phase | ``PhaseAngleInRadians``, ``PhaseAngle (radians)``, ``PhaseAngle``, ``Phase`` | radians |
| frequency | ``ChannelInMhz``, ``Channel (MHz)``, ``FrequencyMhz`` | MHz |
| RSSI | ``PeakRssiInDbm``, ``PeakRssi``, ``RSSI`` | dBm |
| Doppler | ``RfDopplerFrequency``, ``DopplerFrequency``, ``Doppler`` | Hz |
| time | ``LastSeenTime``, ``FirstSeenTime`` (``...Utc`` likewise), ``Timestamp`` | microseconds, or an ISO 8601 datetime |
| folded reads | ``TagSeenCount`` | count |

As for sllurp, a read is timed at LastSeenTime when the file has it.
"""

from __future__ import annotations

import os

import fg_rfid.importers.rows as R
from fg_rfid.errors import ImportFormatError, RowRejected
from fg_rfid.importers.text_files import CsvTable, find_column
from fg_rfid.importers.timebase import parse_time_ns

#: Lines before the header that are tolerated (ItemTest's preamble).
MAX_PREAMBLE_LINES = 20

COLUMNS: dict[str, tuple[str, ...]] = {
    "epc": ("Epc", "EPC-96", "EpcHex"),
    "antenna": ("AntennaPortNumber", "Antenna", "AntennaPort", "AntennaID"),
    "phase": ("PhaseAngleInRadians", "PhaseAngleRadians", "PhaseAngle", "Phase", "PhaseRad"),
    "frequency": ("ChannelInMhz", "ChannelMhz", "FrequencyMhz", "FrequencyInMhz"),
    "rssi": ("PeakRssiInDbm", "PeakRssiDbm", "PeakRssi", "Rssi", "RssiDbm"),
    "doppler": ("RfDopplerFrequency", "RfDopplerFrequencyHz", "DopplerFrequency", "Doppler", "DopplerHz"),
    "time": (
        "LastSeenTime",
        "LastSeenTimeUtc",
        "LastSeen",
        "FirstSeenTime",
        "FirstSeenTimeUtc",
        "FirstSeen",
        "Timestamp",
    ),
    "seen_count": ("TagSeenCount", "SeenCount"),
}
_REQUIRED = ("antenna", "phase", "frequency", "time")


def read_octane_csv(path: str | os.PathLike[str]) -> R.ParsedInput:
    """Parses an Octane SDK / ItemTest CSV into reads.

    Raises:
        ImportFormatError: unreadable, no header, or a needed column is missing.
    """
    table = CsvTable(
        path,
        "Octane CSV",
        lambda cells: find_column(cells, *COLUMNS["epc"]) is not None,
        expected="an Epc column",
        max_preamble=MAX_PREAMBLE_LINES,
    )
    index = {name: find_column(table.header, *aliases) for name, aliases in COLUMNS.items()}
    missing = [name for name in _REQUIRED if index[name] is None]
    if missing:
        names = ", ".join("FirstSeenTime or LastSeenTime" if m == "time" else COLUMNS[m][0] for m in missing)
        raise ImportFormatError(f"{path}: the Octane CSV header lacks {names} (columns: {', '.join(table.header)})")
    parsed = R.ParsedInput(str(path))
    for line, cells in table.rows():
        parsed.rows_in += 1
        try:
            cells = R.row_cells(table, cells)
            parsed.rows.append(_row_to_read(line, cells, index))
        except RowRejected as exc:
            parsed.reject(line, exc)
    parsed.skipped = table.skipped
    return parsed


def _row_to_read(line: int, cells: list[str], index: dict[str, int | None]) -> R.ReadRow:
    def cell(name: str) -> str | None:
        i = index[name]
        return None if i is None else cells[i]

    return R.ReadRow(
        line=line,
        epc=R.epc_hex(cell("epc")),
        antenna=R.antenna_port(cell("antenna")),
        t_ns=parse_time_ns(cell("time"), "us"),
        phase_rad=R.phase_rad(cell("phase"), "rad"),
        frequency_hz=R.frequency_hz(cell("frequency"), "mhz"),
        rssi_dbm=R.rssi_dbm(cell("rssi"), "dbm"),
        doppler_hz=R.doppler_hz(cell("doppler"), "hz"),
        seen_count=R.seen_count(cell("seen_count")),
    )
