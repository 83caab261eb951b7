"""One tag read as every reader format yields it, and the checks its fields go through.

Each format parses its own syntax and hands the raw values to the functions here, which
convert units (through :mod:`fg_rfid.signal` for Impinj's) and check ranges. A value that
cannot be a valid read raises :class:`RowRejected` with a reason rows are grouped by.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from fg_rfid.errors import RowRejected
from fg_rfid.importers.report import Flag, Rejection
from fg_rfid.signal import (
    FREQUENCY_RANGE_HZ,
    TWO_PI,
    impinj_doppler_to_hz,
    impinj_phase_to_rad,
    impinj_rssi_to_dbm,
)

PHASE_UNITS = ("rad", "deg", "impinj")
FREQUENCY_UNITS_HZ = {"hz": 1.0, "khz": 1e3, "mhz": 1e6}
RSSI_UNITS = ("dbm", "centidbm")
DOPPLER_UNITS = ("hz", "impinj")
#: LLRP AntennaID and TagSeenCount are 16-bit.
MAX_UINT16 = 65535
#: Slack for phase written as rounded text (6.2832 for 2 pi).
PHASE_TEXT_TOLERANCE_RAD = 1e-3


def row_cells(table: Any, cells: list[str] | None) -> list[str]:
    """A CSV row's cells, or ``RowRejected`` when the line is malformed or does not have the
    header's columns (``table`` is a ``text_files`` CSV table)."""
    if cells is None:
        raise RowRejected("malformed CSV line")
    if not table.cells_match_header(cells):
        raise RowRejected("row does not have the header's columns", f"{len(cells)} cells")
    return cells


@dataclass(slots=True)
class ReadRow:
    """A tag read in contract units; ``phase_rad`` is in ``[0, 2 pi)`` until the setup's wrap
    is applied. ``seen_count`` > 1 marks a report that folds several reads into one.
    ``host_t_ns`` is when the logging host wrote the report down (on the host's clock), where
    the log says; ``reader`` names the reader that made the read, once known."""

    line: int | None
    t_ns: int
    epc: str
    antenna: int
    phase_rad: float
    frequency_hz: float
    rssi_dbm: float | None
    doppler_hz: float | None
    seen_count: int = 1
    host_t_ns: int | None = None
    reader: str | None = None

    def to_message(self) -> dict[str, Any]:
        message: dict[str, Any] = {
            "t_ns": self.t_ns,
            "epc": self.epc,
            "antenna": self.antenna,
            "phase_rad": self.phase_rad,
            "frequency_hz": self.frequency_hz,
            "rssi_dbm": self.rssi_dbm,
            "doppler_hz": self.doppler_hz,
        }
        if self.seen_count > 1:
            message["seen_count"] = self.seen_count
        if self.reader is not None:
            message["reader"] = self.reader
        return message


@dataclass
class ParsedInput:
    """One input file after parsing: its rows (reads, IMU samples or command markers, each with
    ``line`` and ``t_ns``), how many data rows it had, and those it rejected."""

    name: str
    rows: list[Any] = field(default_factory=list)
    rows_in: int = 0
    skipped: int = 0
    rejected: list[Rejection] = field(default_factory=list)
    flags: list[Flag] = field(default_factory=list)

    def reject(self, line: int | None, error: RowRejected) -> None:
        self.rejected.append(Rejection(self.name, line, error.reason, error.detail))


def is_missing(value: Any) -> bool:
    """Absent, null, or an empty CSV cell."""
    return value is None or (isinstance(value, str) and not value.strip())


def as_number(value: Any, what: str) -> float:
    """A finite float from a number or numeric text."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise RowRejected(f"{what} not a number", type(value).__name__)
    try:
        number = float(value)
    except (ValueError, OverflowError):
        raise RowRejected(f"{what} not a number", str(value)[:40]) from None
    if not math.isfinite(number):
        raise RowRejected(f"{what} not a finite number", str(value)[:40])
    return number


def as_int(value: Any, what: str, low: int, high: int) -> int:
    """An integer in ``[low, high]`` from an integer, an integral float, or such text."""
    number = as_number(value, what)
    if number != int(number) or not low <= number <= high:
        raise RowRejected(f"{what} not an integer in {low}..{high}", str(value)[:40])
    return int(number)


def epc_hex(value: Any) -> str:
    """An EPC as upper-case hex without separators.

    ``bytes`` holding ASCII hex (as sllurp writes ``EPC-96``) are read as that text; other
    ``bytes`` are the raw EPC and are hex-encoded.
    """
    if is_missing(value):
        raise RowRejected("no EPC")
    if isinstance(value, (bytes, bytearray)):
        raw = bytes(value)
        try:
            text = raw.decode("ascii")
        except UnicodeDecodeError:
            text = ""
        if not text or len(text) % 2 or any(c not in "0123456789abcdefABCDEF" for c in text):
            text = raw.hex()
    elif isinstance(value, str):
        text = value.strip()
        if text[:2] in ("0x", "0X"):
            text = text[2:]
        text = text.replace(" ", "").replace("-", "").replace(":", "")
    else:
        raise RowRejected("EPC is not hex", type(value).__name__)
    if not text or any(c not in "0123456789abcdefABCDEF" for c in text):
        raise RowRejected("EPC is not hex", text[:40])
    return text.upper()


def antenna_port(value: Any) -> int:
    """A 1-based antenna port."""
    if is_missing(value):
        raise RowRejected("no antenna port")
    return as_int(value, "antenna port", 1, MAX_UINT16)


def phase_rad(value: Any, unit: str) -> float:
    """Reported phase in radians, ``[0, 2 pi)``.

    ``impinj`` is 0..4095 for 0..2 pi. Radians and degrees may be in ``[0, 2 pi]`` or, for
    readers reporting ``[-pi, pi)``, negative down to ``-pi``; both are folded into
    ``[0, 2 pi)``. Anything else is a unit mistake and rejected.
    """
    if is_missing(value):
        raise RowRejected("no phase")
    raw = as_number(value, "phase")
    if unit == "impinj":
        try:
            return float(impinj_phase_to_rad(raw))
        except ValueError:
            raise RowRejected("phase outside 0..4095 (Impinj units)", str(value)[:40]) from None
    rad = math.radians(raw) if unit == "deg" else raw
    if not -math.pi - PHASE_TEXT_TOLERANCE_RAD <= rad <= TWO_PI + PHASE_TEXT_TOLERANCE_RAD:
        span = "-180..360 deg" if unit == "deg" else "-pi..2pi rad"
        raise RowRejected(f"phase outside {span} (wrong unit?)", str(value)[:40])
    folded = math.fmod(rad, TWO_PI)
    folded = folded + TWO_PI if folded < 0 else folded
    return 0.0 if folded >= TWO_PI else folded


def frequency_hz(value: Any, unit: str) -> float:
    """A carrier frequency in Hz, within :data:`FREQUENCY_RANGE_HZ`."""
    if is_missing(value):
        raise RowRejected("no frequency")
    return checked_frequency_hz(as_number(value, "frequency") * FREQUENCY_UNITS_HZ[unit], str(value))


def checked_frequency_hz(hz: float, shown: str) -> float:
    if not FREQUENCY_RANGE_HZ[0] <= hz <= FREQUENCY_RANGE_HZ[1]:
        raise RowRejected("frequency outside 840-960 MHz", shown[:40])
    return hz


def channel_frequency_hz(value: Any, hop_table_hz: list[float]) -> float:
    """The frequency of a 1-based ``ChannelIndex``: entry ``i - 1`` of the hop table."""
    if is_missing(value):
        raise RowRejected("no ChannelIndex")
    index = as_number(value, "ChannelIndex")
    if index != int(index) or not 1 <= index <= len(hop_table_hz):
        raise RowRejected(f"ChannelIndex outside the hop table (1..{len(hop_table_hz)})", str(value)[:40])
    return hop_table_hz[int(index) - 1]


def rssi_dbm(value: Any, unit: str) -> float | None:
    """Peak RSSI in dBm; ``None`` where the reader reported none."""
    if is_missing(value):
        return None
    raw = as_number(value, "RSSI")
    return float(impinj_rssi_to_dbm(raw)) if unit == "centidbm" else raw


def doppler_hz(value: Any, unit: str) -> float | None:
    """Doppler shift in Hz (``impinj``: 1/16 Hz); ``None`` where the reader reported none."""
    if is_missing(value):
        return None
    raw = as_number(value, "Doppler")
    return float(impinj_doppler_to_hz(raw)) if unit == "impinj" else raw


def seen_count(value: Any) -> int:
    """How many reads a report folds (``TagSeenCount``); 1 when absent."""
    if is_missing(value):
        return 1
    return as_int(value, "TagSeenCount", 1, MAX_UINT16)
