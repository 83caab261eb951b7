"""Any CSV of tag reads, given a mapping from read fields to its columns and their units.

The first line that is not blank or a ``#`` / ``//`` comment is the header. On the command
line the mapping is ``--map FIELD=COLUMN[:UNIT],...``, e.g.::

    --map t=time_s:s,epc=tag,antenna=ant,phase=phase_deg:deg,frequency=freq_mhz:mhz,rssi=rssi

| field | meaning | units (default first) |
| --- | --- | --- |
| ``t`` | read time (required) | ``s``, ``ms``, ``us``, ``ns`` (ISO 8601 text is read as a datetime in any unit) |
| ``epc`` | tag EPC, hex (required) | |
| ``phase`` | reported phase (required) | ``rad``, ``deg``, ``impinj`` (0..4095) |
| ``frequency`` | carrier frequency (this or ``channel``) | ``hz``, ``khz``, ``mhz`` |
| ``channel`` | 1-based ChannelIndex into the hop table (this or ``frequency``) | |
| ``antenna`` | 1-based antenna port (without it every read is on port 1, and flagged) | |
| ``rssi`` | peak RSSI | ``dbm``, ``centidbm`` |
| ``doppler`` | Doppler shift | ``hz``, ``impinj`` (1/16 Hz) |
| ``seen_count`` | reads folded into the row (TagSeenCount) | |

A column is found by its exact name, else ignoring case, spaces and punctuation. A column name
holding ``:``, ``,`` or ``=`` cannot be given on the command line (from Python, give the
mapping as a dict). From Python, a mapping is a dict of field -> column name (default unit),
``(column, unit)`` or :class:`MappedColumn`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import fg_rfid.importers.rows as R
from fg_rfid.errors import ImportFormatError, RowRejected
from fg_rfid.importers.report import Flag
from fg_rfid.importers.text_files import CsvTable, header_key
from fg_rfid.importers.timebase import TIME_UNITS_NS, parse_time_ns

#: field -> its units, the default first (an empty tuple: the field has no unit).
FIELD_UNITS: dict[str, tuple[str, ...]] = {
    "t": tuple(TIME_UNITS_NS),
    "epc": (),
    "phase": R.PHASE_UNITS,
    "frequency": tuple(R.FREQUENCY_UNITS_HZ),
    "channel": (),
    "antenna": (),
    "rssi": R.RSSI_UNITS,
    "doppler": R.DOPPLER_UNITS,
    "seen_count": (),
}
_REQUIRED = ("t", "epc", "phase")


@dataclass(frozen=True)
class MappedColumn:
    """The CSV column a read field comes from, and its unit (``""`` for unitless fields)."""

    column: str
    unit: str = ""


def parse_mapping(text: str) -> dict[str, MappedColumn]:
    """Parses ``FIELD=COLUMN[:UNIT],...`` (the ``--map`` option) into a checked mapping.

    Example::

        parse_mapping("t=time_s:s,epc=tag,phase=phase_deg:deg,frequency=freq_mhz:mhz")

    Raises:
        ImportFormatError: bad syntax, an unknown field or unit, a field given twice, or a
            required field missing.
    """
    mapping: dict[str, Any] = {}
    for item in text.split(","):
        if not item.strip():
            continue
        field, eq, spec = item.partition("=")
        field, spec = field.strip(), spec.strip()
        if not eq or not field or not spec:
            raise ImportFormatError(f"--map item {item.strip()!r} is not FIELD=COLUMN[:UNIT]")
        if field in mapping:
            raise ImportFormatError(f"--map gives the field {field!r} twice")
        column, colon, unit = spec.rpartition(":")
        mapping[field] = (column.strip(), unit.strip().lower()) if colon else spec
    return checked_mapping(mapping)


def checked_mapping(mapping: Mapping[str, Any]) -> dict[str, MappedColumn]:
    """A mapping given as a dict (column names, ``(column, unit)`` pairs or
    :class:`MappedColumn`), checked and with default units filled in.

    Raises:
        ImportFormatError: an unknown field or unit, or a required field missing.
    """
    out: dict[str, MappedColumn] = {}
    for field, spec in mapping.items():
        if field not in FIELD_UNITS:
            raise ImportFormatError(f"--map field {field!r} is unknown: use {', '.join(FIELD_UNITS)}")
        if isinstance(spec, MappedColumn):
            column, unit = spec.column, spec.unit
        elif isinstance(spec, str):
            column, unit = spec, ""
        elif isinstance(spec, (tuple, list)) and len(spec) == 2 and all(isinstance(s, str) for s in spec):
            column, unit = spec
        else:
            raise ImportFormatError(f"--map field {field!r}: give a column name or (column, unit), not {spec!r}")
        units = FIELD_UNITS[field]
        unit = unit.lower() or (units[0] if units else "")
        if unit and unit not in units:
            allowed = f"one of {', '.join(units)}" if units else "no unit"
            raise ImportFormatError(f"--map {field}={column}:{unit}: the unit of {field} is {allowed}")
        if not column:
            raise ImportFormatError(f"--map field {field!r} names no column")
        out[field] = MappedColumn(column, unit)
    missing = [f for f in _REQUIRED if f not in out]
    if missing:
        raise ImportFormatError(f"--map lacks the field(s) {', '.join(missing)} (t, epc and phase are required)")
    if ("frequency" in out) == ("channel" in out):
        raise ImportFormatError("--map needs exactly one of frequency (carrier frequency) or channel (ChannelIndex)")
    return out


def read_mapped_csv(
    path: str | os.PathLike[str], mapping: dict[str, MappedColumn], hop_table_hz: list[float] | None
) -> R.ParsedInput:
    """Parses a CSV of reads with a column mapping (see the module docstring).

    Raises:
        ImportFormatError: unreadable, a mapped column missing from the header, or a
            ``channel`` mapping without a hop table.
    """
    if "channel" in mapping and not hop_table_hz:
        raise ImportFormatError(
            f"{path}: --map gives channel (a ChannelIndex) but no hop table is known: pass --hop-table FILE "
            "or set hop_table_hz in the setup"
        )
    table = CsvTable(path, "CSV", lambda cells: True, expected="column names")
    index: dict[str, int] = {}
    for field, mapped in mapping.items():
        i = _column_index(table.header, mapped.column)
        if i is None:
            raise ImportFormatError(
                f"{path}: column {mapped.column!r} (mapped to {field}) is not in the header "
                f"(columns: {', '.join(table.header)})"
            )
        index[field] = i
    parsed = R.ParsedInput(str(path))
    for line, cells in table.rows():
        parsed.rows_in += 1
        try:
            cells = R.row_cells(table, cells)
            parsed.rows.append(_row_to_read(line, cells, index, mapping, hop_table_hz))
        except RowRejected as exc:
            parsed.reject(line, exc)
    parsed.skipped = table.skipped
    if "antenna" not in mapping:
        parsed.flags.append(
            Flag("antenna_assumed", f"{path}: no antenna column is mapped; every read is on port 1", len(parsed.rows))
        )
    return parsed


def _column_index(header: list[str], column: str) -> int | None:
    if column in header:
        return header.index(column)
    keys = [header_key(h) for h in header]
    wanted = header_key(column)
    return keys.index(wanted) if wanted and wanted in keys else None


def _row_to_read(
    line: int,
    cells: list[str],
    index: dict[str, int],
    mapping: dict[str, MappedColumn],
    hop_table_hz: list[float] | None,
) -> R.ReadRow:
    def cell(field: str) -> str | None:
        return cells[index[field]] if field in index else None

    epc = R.epc_hex(cell("epc"))
    antenna = R.antenna_port(cell("antenna")) if "antenna" in mapping else 1
    t_ns = parse_time_ns(cell("t"), mapping["t"].unit)
    phase_rad = R.phase_rad(cell("phase"), mapping["phase"].unit)
    if "channel" in mapping:
        frequency_hz = R.channel_frequency_hz(cell("channel"), hop_table_hz or [])
    else:
        frequency_hz = R.frequency_hz(cell("frequency"), mapping["frequency"].unit)
    rssi_dbm = R.rssi_dbm(cell("rssi"), mapping["rssi"].unit) if "rssi" in mapping else None
    doppler_hz = R.doppler_hz(cell("doppler"), mapping["doppler"].unit) if "doppler" in mapping else None
    seen = R.seen_count(cell("seen_count"))
    return R.ReadRow(line, t_ns, epc, antenna, phase_rad, frequency_hz, rssi_dbm, doppler_hz, seen)
