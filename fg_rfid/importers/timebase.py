"""Input timestamps to integer nanoseconds on one time base shared by every topic.

Time values are parsed exactly (decimal text, never through a float), in the unit the format
states (``s``, ``ms``, ``us``, ``ns``), or as ISO 8601 datetimes (a datetime without a zone is
taken as UTC).

Readers whose clock was never set count from their boot, or from 1970 or 2000, so their
timestamps are implausibly small as Unix times. The rule, for every import:

- An input whose median time is on or after :data:`CLOCK_SET_AFTER_NS` (2010-01-01T00:00:00Z;
  no phase-reporting UHF reader predates it) is on a set clock; otherwise its clock is unset.
- All inputs of one import (reader logs, IMU log, command markers) must be on one clock: a mix
  of set and unset inputs is refused, since nothing relates the two time bases.
- If the clock is set, times are kept as they are (absolute Unix time in ns).
- If it is unset, every topic is rebased by one offset, the earliest time of all inputs, so the
  recording starts at 0 and the inputs stay aligned with each other; the report flags it.
- A row on the wrong side of the threshold for its input (an epoch date in an unset-clock log,
  or a 1970 time in a set-clock log) is rejected, so one bad row cannot rebase a whole session.
"""

from __future__ import annotations

import decimal
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from decimal import Decimal
from typing import Any

from fg_rfid.errors import ImportFormatError, RowRejected
from fg_rfid.importers.report import Flag
from fg_rfid.importers.rows import ParsedInput
from fg_rfid.importers.text_files import header_key

CLOCK_SET_AFTER_NS = 1_262_304_000 * 10**9
TIME_UNITS_NS = {"s": 10**9, "ms": 10**6, "us": 10**3, "ns": 1}
#: Times beyond about 2116 (either sign) are refused, so that differences of times fit 64 bits.
_MAX_T_NS = 2**62
_EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)


def parse_time_ns(value: Any, unit: str) -> int:
    """A timestamp (number, numeric text in ``unit``, or ISO 8601 text) in integer nanoseconds.

    Raises:
        RowRejected: not a time, or beyond what 64-bit nanoseconds hold.
    """
    scale = TIME_UNITS_NS[unit]
    if isinstance(value, bool) or value is None:
        raise RowRejected("time missing or not a number", repr(value))
    if isinstance(value, int):
        t = value * scale
    elif isinstance(value, (float, str)):
        text = str(value).strip()
        if not text:
            raise RowRejected("time missing or not a number", "empty")
        try:
            number = Decimal(text)
        except decimal.InvalidOperation:
            number = None
        if number is None:
            t = _iso_to_ns(text)
        elif not number.is_finite():
            raise RowRejected("time missing or not a number", text[:40])
        elif number.adjusted() > 30:
            raise RowRejected("time out of range", text[:40])
        else:
            t = int(number.scaleb(len(str(scale)) - 1))
    else:
        raise RowRejected("time missing or not a number", type(value).__name__)
    if abs(t) > _MAX_T_NS:
        raise RowRejected("time out of range", str(value)[:40])
    return t


def _iso_to_ns(text: str) -> int:
    try:
        moment = datetime.fromisoformat(text)
    except ValueError:
        raise RowRejected("time is neither a number nor an ISO 8601 datetime", text[:40]) from None
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=timezone.utc)
    try:
        delta = moment - _EPOCH
    except OverflowError:
        raise RowRejected("time out of range", text[:40]) from None
    return ((delta.days * 86_400 + delta.seconds) * 1_000_000 + delta.microseconds) * 1000


@dataclass
class TimeBase:
    """The outcome of :func:`settle_time_base`."""

    offset_ns: int
    clock_set: bool
    flags: list[Flag]


def settle_time_base(inputs: Sequence[ParsedInput]) -> TimeBase:
    """Puts every input on one time base, in place (see the module docstring for the rule).

    Rows rejected here move from their input's ``rows`` to its ``rejected``.

    Raises:
        ImportFormatError: some inputs are on a set clock and others are not.
    """
    votes: dict[str, bool] = {}
    for inp in inputs:
        if inp.rows:
            times = sorted(r.t_ns for r in inp.rows)
            votes[inp.name] = times[len(times) // 2] >= CLOCK_SET_AFTER_NS
    if not votes:
        return TimeBase(0, True, [])
    set_inputs = [name for name, v in votes.items() if v]
    unset_inputs = [name for name, v in votes.items() if not v]
    if set_inputs and unset_inputs:
        raise ImportFormatError(
            f"the inputs are not on one clock: {', '.join(set_inputs)} carry dates after 2010 but "
            f"{', '.join(unset_inputs)} count from an unset clock; export all logs on the same clock"
        )
    clock_set = bool(set_inputs)
    reason = (
        "time before 2010 in a log whose clock is set" if clock_set else "time after 2010 in a log whose clock is unset"
    )
    for inp in inputs:
        kept = []
        for r in inp.rows:
            if (r.t_ns >= CLOCK_SET_AFTER_NS) == clock_set:
                kept.append(r)
            else:
                inp.reject(r.line, RowRejected(reason, str(r.t_ns)))
        inp.rows[:] = kept
    if clock_set:
        return TimeBase(0, True, [])
    offset = min((r.t_ns for inp in inputs for r in inp.rows), default=0)
    for inp in inputs:
        for r in inp.rows:
            r.t_ns -= offset
    flag = Flag(
        "clock_unset",
        f"the clock was never set (times before 2010-01-01): every topic is rebased to start at 0 "
        f"(offset {offset} ns)",
        count=sum(len(inp.rows) for inp in inputs),
        details={"offset_ns": offset},
    )
    return TimeBase(offset, False, [flag])


#: Time column names of IMU and command logs, and the unit each implies.
TIME_COLUMNS: tuple[tuple[str, str], ...] = tuple(
    (f"{stem}{suffix}", unit)
    for suffix, unit in (("_ns", "ns"), ("_us", "us"), ("_ms", "ms"), ("_s", "s"), ("", "s"))
    for stem in ("t", "time", "timestamp")
)


def find_time_column(header: list[str]) -> tuple[int, str] | None:
    """``(index, unit)`` of the time column of an IMU or command log: ``t_ns``, ``t_us``,
    ``t_ms``, ``t_s`` or ``t`` (seconds), ``time...`` and ``timestamp...`` likewise."""
    keys = [header_key(h) for h in header]
    for name, unit in TIME_COLUMNS:
        if header_key(name) in keys:
            return keys.index(header_key(name)), unit
    return None
