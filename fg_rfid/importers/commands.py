"""Handheld command markers (CSV) to ``/handheld/command``.

Columns: a time column (as for IMU logs: ``t_ns``, ``t_us``, ``t_ms``, ``t_s``/``t`` seconds,
``time...``, ``timestamp...``, or ISO 8601 text), ``command`` (``SCAN``, ``TURN``, ``MOVE``)
and ``event`` (``start``, ``end``), both case-insensitive.

In time order, each command's events must alternate ``start``, ``end``, ``start``, ...: a
``start`` while that command is running, or an ``end`` without a ``start``, is rejected. A
``start`` never ended before the log stops is kept and flagged (the session was cut short).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import fg_rfid.importers.rows as R
from fg_rfid.errors import RowRejected
from fg_rfid.importers.report import Flag
from fg_rfid.importers.text_files import CsvTable, find_column
from fg_rfid.importers.timebase import find_time_column, parse_time_ns
from fg_rfid.recording.schemas import COMMANDS, EVENTS


@dataclass(slots=True)
class CommandMarker:
    line: int | None
    t_ns: int
    command: str
    event: str


def read_commands(path: str | os.PathLike[str]) -> R.ParsedInput:
    """Parses a command-marker CSV (alternation is checked later, by :func:`command_messages`).

    Raises:
        ImportFormatError: unreadable, or no header with time, command and event columns.
    """
    table = CsvTable(
        path,
        "command",
        lambda cells: find_time_column(cells) is not None
        and find_column(cells, "command") is not None
        and find_column(cells, "event") is not None,
        expected="time, command and event columns",
    )
    time_index, time_unit = find_time_column(table.header)  # type: ignore[misc]
    command_index = find_column(table.header, "command")
    event_index = find_column(table.header, "event")
    parsed = R.ParsedInput(str(path))
    for line, cells in table.rows():
        parsed.rows_in += 1
        try:
            cells = R.row_cells(table, cells)
            t_ns = parse_time_ns(cells[time_index], time_unit)
            command = cells[command_index].upper()  # type: ignore[index]
            event = cells[event_index].lower()  # type: ignore[index]
            if command not in COMMANDS:
                raise RowRejected(f"command not one of {', '.join(COMMANDS)}", command[:40])
            if event not in EVENTS:
                raise RowRejected(f"event not one of {', '.join(EVENTS)}", event[:40])
            parsed.rows.append(CommandMarker(line, t_ns, command, event))
        except RowRejected as exc:
            parsed.reject(line, exc)
    parsed.skipped = table.skipped
    return parsed


def command_messages(parsed: R.ParsedInput) -> list[dict[str, Any]]:
    """``/handheld/command`` messages in time order, after the start/end alternation check.

    Out-of-turn markers move from ``parsed.rows`` to ``parsed.rejected``; unterminated starts
    are flagged on ``parsed.flags``.
    """
    running: dict[str, CommandMarker] = {}
    kept: list[CommandMarker] = []
    for marker in sorted(parsed.rows, key=lambda m: m.t_ns):
        if marker.event == "start" and marker.command in running:
            detail = f"{marker.command} since line {running[marker.command].line}"
            parsed.reject(marker.line, RowRejected("start while the command is running", detail))
            continue
        if marker.event == "end" and marker.command not in running:
            parsed.reject(marker.line, RowRejected("end without a start", marker.command))
            continue
        if marker.event == "start":
            running[marker.command] = marker
        else:
            del running[marker.command]
        kept.append(marker)
    parsed.rows[:] = kept
    if running:
        open_markers = sorted(running.values(), key=lambda m: m.t_ns)
        parsed.flags.append(
            Flag(
                "unterminated_commands",
                f"{parsed.name}: {', '.join(m.command for m in open_markers)} started but never ended",
                len(open_markers),
                [(parsed.name, m.line) for m in open_markers],
            )
        )
    return [{"t_ns": m.t_ns, "command": m.command, "event": m.event} for m in kept]
