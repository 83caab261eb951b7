"""``sllurp`` tag reports: LLRP tag-report dicts, as JSON or as logged Python dicts.

One report (or a list of reports, as sllurp's ``saw tag(s): [...]`` log line holds) per
line; a report pretty-printed over several lines (``pprint``, indented JSON) is read as one
row carrying the line it starts on. Text before the first ``{`` (a log prefix) is ignored;
lines without ``{`` are log chatter, skipped and counted. Python dicts are parsed with
``ast.literal_eval``, never ``eval``. Old sllurp wraps each value in a 1-tuple, ``(1,)``;
those are unwrapped. A JSON array of reports is read the same way, whether on one line or
pretty-printed (each element is then a row on the line of its opening ``{``).

Keys (matched ignoring case and punctuation, so ``EPC-96`` and ``epc96`` are one key):

| field | keys, in order of preference | unit |
| --- | --- | --- |
| EPC | ``EPC``, ``EPC-96``, ``EPCData``/``EPC`` | hex text, or ``bytes`` (ASCII hex or raw) |
| antenna | ``AntennaID`` | 1-based port |
| time | ``LastSeenTimestampUTC``, ``FirstSeenTimestampUTC`` (``...Uptime`` likewise) / ``t_ns`` | microseconds / ns |
| phase | ``ImpinjRFPhaseAngle`` / ``phase_rad`` | 0..4095 / radians |
| frequency | ``frequency_hz`` / ``ChannelInMhz``, ``frequency_mhz`` / ``ChannelIndex`` | Hz / MHz / 1-based index into the hop table |
| RSSI | ``ImpinjPeakRSSI`` / ``PeakRSSI``, ``rssi_dbm`` | 1/100 dBm / dBm |
| Doppler | ``ImpinjRFDopplerFrequency`` / ``doppler_hz`` | 1/16 Hz / Hz |
| folded reads | ``TagSeenCount`` | count |

A line that starts with a date and time (Python logging's ``2023-11-14 22:13:20,123``, or ISO
8601, UTC unless it carries a zone) gives the host time of the reports on it (``host_t_ns``),
which ``import`` uses to put several readers on one clock (:mod:`fg_rfid.importers.clocks`).

A ``ChannelIndex`` outside the hop table rejects its row; reports that need a hop table when
none is given refuse the file. A read is timed at LastSeen when the report has it: the two are equal unless the report folds
several reads (``TagSeenCount`` > 1), which is kept as one read and flagged.
"""

from __future__ import annotations

import ast
import json
import os
import re
from typing import Any

import fg_rfid.importers.rows as R
from fg_rfid.errors import ImportFormatError, RowRejected
from fg_rfid.importers.text_files import header_key, open_text
from fg_rfid.importers.timebase import parse_time_ns

#: Longest run of lines one pretty-printed report may span.
MAX_REPORT_LINES = 200

_EPC_KEYS = ("EPC", "EPC-96", "EPCData")
#: A log line's leading date and time: the logging host's time of the report.
_HOST_TIME = re.compile(r"^\s*(\d{4}-\d{2}-\d{2}[ T]\d{2}:\d{2}:\d{2}(?:[.,]\d{1,9})?(?:Z|[+-]\d{2}:?\d{2})?)")
_TIME_KEYS = ("LastSeenTimestampUTC", "FirstSeenTimestampUTC", "LastSeenTimestampUptime", "FirstSeenTimestampUptime")


def read_sllurp(path: str | os.PathLike[str], hop_table_hz: list[float] | None) -> R.ParsedInput:
    """Parses a sllurp log into reads.

    Args:
        path: the log.
        hop_table_hz: the reader's hop table, for reports that give ``ChannelIndex``.

    Raises:
        ImportFormatError: the file cannot be read, holds no tag report, or its reports need a
            hop table and none is given.
    """
    with open_text(path, "sllurp") as f:
        lines = f.read().split("\n")
    if lines[-1] == "":
        lines.pop()  # the newline ending the last line
    parsed = R.ParsedInput(str(path))
    found_report = False
    i = 0
    while i < len(lines):
        start = lines[i].find("{")
        if start < 0:
            parsed.skipped += 1
            i += 1
            continue
        reports, used = _parse_block(lines, i, start)
        if reports is None:
            parsed.rows_in += 1
            parsed.reject(i + 1, RowRejected("not a tag report (unparsable dict)", lines[i].strip()[:40]))
            i += 1
            continue
        host_t_ns = _host_time_ns(lines[i])
        for report in reports:
            parsed.rows_in += 1
            try:
                if not isinstance(report, dict):
                    raise RowRejected("not a tag report (not a dict)", type(report).__name__)
                fields = {header_key(str(k)): _unwrap(v) for k, v in report.items()}
                found_report |= any(header_key(k) in fields for k in _EPC_KEYS)
                row = _report_to_read(fields, i + 1, hop_table_hz, parsed.name)
                row.host_t_ns = host_t_ns
                parsed.rows.append(row)
            except RowRejected as exc:
                parsed.reject(i + 1, exc)
            except RecursionError:
                parsed.reject(i + 1, RowRejected("not a tag report (nested too deeply)"))
        i += used
    if not found_report:
        raise ImportFormatError(
            f"{path} holds no sllurp tag report (expected one JSON object or Python dict with an EPC per line)"
        )
    return parsed


def _host_time_ns(line: str) -> int | None:
    """The host time a log line starts with, or ``None``."""
    match = _HOST_TIME.match(line)
    if match is None:
        return None
    try:
        return parse_time_ns(match.group(1).replace(",", "."), "s")
    except RowRejected:
        return None


def _parse_block(lines: list[str], i: int, start: int) -> tuple[list[Any] | None, int]:
    """Reports in the block starting at line ``i``, and the number of lines it spans.

    A report runs on over later lines until its brackets balance. Returns ``(None, 1)``
    when the block does not parse: only its first line is then rejected, and the lines after
    it are read again on their own.
    """
    head = lines[i]
    # sllurp logs a list: keep the '[' that opens it.
    before = head[:start].rstrip()
    if before.endswith("["):
        start = len(before) - 1
    text = head[start:]
    depth, used = _depth(text), 1
    while depth > 0 and used < MAX_REPORT_LINES and i + used < len(lines):
        text += "\n" + lines[i + used]
        depth += _depth(lines[i + used])
        used += 1
    value = _parse_value(text) if depth <= 0 else None
    if value is None:
        return None, 1
    return (value if isinstance(value, list) else [value]), used


def _depth(text: str) -> int:
    return sum(text.count(c) for c in "{[(") - sum(text.count(c) for c in "}])")


def _parse_value(text: str) -> Any:
    payload = text.strip().rstrip(",").strip()
    if not payload:
        return None
    try:
        return json.loads(payload)
    except (ValueError, RecursionError):
        pass
    try:
        value = ast.literal_eval(payload)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return None
    return value if isinstance(value, (dict, list)) else None


def _unwrap(value: Any) -> Any:
    """Old sllurp's 1-tuples, ``(1,)``, to their value; nested dicts (``EPCData``) likewise."""
    if isinstance(value, (tuple, list)) and len(value) == 1:
        return _unwrap(value[0])
    if isinstance(value, dict):
        return {header_key(str(k)): _unwrap(v) for k, v in value.items()}
    return value


def _first(fields: dict[str, Any], *keys: str) -> tuple[str | None, Any]:
    for key in keys:
        value = fields.get(header_key(key))
        if not R.is_missing(value):
            return key, value
    return None, None


def _report_to_read(fields: dict[str, Any], line: int, hop_table_hz: list[float] | None, name: str) -> R.ReadRow:
    _, epc = _first(fields, *_EPC_KEYS)
    if isinstance(epc, dict):
        epc = epc.get("epc")
    epc = R.epc_hex(epc)
    antenna = R.antenna_port(_first(fields, "AntennaID", "antenna")[1])
    key, t = _first(fields, *_TIME_KEYS, "t_ns")
    if key is None:
        raise RowRejected("no timestamp (enable FirstSeenTimestamp or LastSeenTimestamp on the reader)")
    t_ns = parse_time_ns(t, "ns" if key == "t_ns" else "us")
    key, phase = _first(fields, "ImpinjRFPhaseAngle", "phase_rad")
    if key is None:
        raise RowRejected("no phase (enable ImpinjEnableRFPhaseAngle on the reader)")
    phase_rad = R.phase_rad(phase, "impinj" if key == "ImpinjRFPhaseAngle" else "rad")
    key, freq = _first(fields, "frequency_hz", "ChannelInMhz", "frequency_mhz", "ChannelIndex")
    if key is None:
        raise RowRejected("no frequency or ChannelIndex")
    if key == "ChannelIndex":
        if not hop_table_hz:
            raise ImportFormatError(
                f"{name}: the tag reports give ChannelIndex but no hop table is known: pass --hop-table FILE "
                "or set hop_table_hz in the setup"
            )
        frequency_hz = R.channel_frequency_hz(freq, hop_table_hz)
    else:
        frequency_hz = R.frequency_hz(freq, "hz" if key == "frequency_hz" else "mhz")
    key, rssi = _first(fields, "ImpinjPeakRSSI", "PeakRSSI", "rssi_dbm")
    rssi_dbm = R.rssi_dbm(rssi, "centidbm" if key == "ImpinjPeakRSSI" else "dbm")
    key, doppler = _first(fields, "ImpinjRFDopplerFrequency", "doppler_hz")
    doppler_hz = R.doppler_hz(doppler, "impinj" if key == "ImpinjRFDopplerFrequency" else "hz")
    seen = R.seen_count(_first(fields, "TagSeenCount")[1])
    return R.ReadRow(line, t_ns, epc, antenna, phase_rad, frequency_hz, rssi_dbm, doppler_hz, seen)
