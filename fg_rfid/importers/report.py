"""What an import did: rows read per input, messages written per topic, every rejected row.

Every data row of every input ends up either as one message in the recording or as one
:class:`Rejection` naming its input, line and reason, so for every import::

    sum(report.rows_in.values()) == sum(report.rows_out.values()) + len(report.rejected)
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

#: Rows listed per reason (or per flag) in ``to_json``; the counts are always complete.
DEFAULT_LINES_LISTED = 100


@dataclass(frozen=True)
class Rejection:
    """One input row that did not become a message.

    ``reason`` is the category rows are grouped by ("phase outside 0..4095 (Impinj units)");
    ``detail`` is what this row held ("5000").
    """

    input: str
    line: int | None
    reason: str
    detail: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"input": self.input, "line": self.line, "detail": self.detail}


@dataclass
class Flag:
    """Something kept but worth knowing: folded reads, a rebased clock, a missing topic.

    ``rows`` lists the rows concerned as ``(input, line)`` where that applies; ``count`` is
    the number of rows (or events) concerned.
    """

    kind: str
    message: str
    count: int = 0
    rows: list[tuple[str, int | None]] = field(default_factory=list)
    details: dict[str, Any] = field(default_factory=dict)

    def to_json(self, max_rows: int | None = DEFAULT_LINES_LISTED) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "message": self.message, "count": self.count, **self.details}
        if self.rows:
            listed = self.rows if max_rows is None else self.rows[:max_rows]
            out["rows"] = [{"input": i, "line": line} for i, line in listed]
            out["rows_listed"] = len(listed)
        return out


@dataclass
class ImportReport:
    """The outcome of :func:`fg_rfid.importers.import_logs`.

    Attributes:
        format: the reader log format (``sllurp``, ``octane-csv``, ``csv``).
        output: the recording written.
        mode: the recording's mode (from the setup, or inferred).
        rows_in: input path -> data rows read (tag reports, IMU samples, command markers).
        skipped_lines: input path -> lines that hold no data row (blank, comment, header,
            log chatter without a tag report).
        rows_out: topic -> messages written.
        rejected: every row that was not written, in input order.
        flagged: notes about rows that were written (folded reads, clock rebase, ...).
        time_offset_ns: subtracted from every input time (non-zero only after a rebase).
    """

    format: str
    output: str
    mode: str
    rows_in: dict[str, int] = field(default_factory=dict)
    skipped_lines: dict[str, int] = field(default_factory=dict)
    rows_out: dict[str, int] = field(default_factory=dict)
    rejected: list[Rejection] = field(default_factory=list)
    flagged: list[Flag] = field(default_factory=list)
    time_offset_ns: int = 0

    def rejected_by_reason(self) -> dict[str, list[Rejection]]:
        """Reason -> the rows rejected for it, most frequent reason first."""
        groups: dict[str, list[Rejection]] = {}
        for r in self.rejected:
            groups.setdefault(r.reason, []).append(r)
        return dict(sorted(groups.items(), key=lambda kv: -len(kv[1])))

    def flag(self, kind: str) -> Flag | None:
        """The flag of ``kind``, if the import raised one."""
        return next((f for f in self.flagged if f.kind == kind), None)

    def to_json(self, max_lines_per_reason: int | None = DEFAULT_LINES_LISTED) -> dict[str, Any]:
        """The report as one JSON document (what ``fg-rfid import --json`` prints).

        Args:
            max_lines_per_reason: rows listed per rejection reason or flag; ``None`` lists all.
                Counts are always complete.
        """
        reasons = []
        for reason, rows in self.rejected_by_reason().items():
            listed = rows if max_lines_per_reason is None else rows[:max_lines_per_reason]
            reasons.append(
                {"reason": reason, "count": len(rows), "rows": [r.to_json() for r in listed], "rows_listed": len(listed)}
            )
        return {
            "format": self.format,
            "output": self.output,
            "mode": self.mode,
            "in": dict(self.rows_in),
            "skipped_lines": dict(self.skipped_lines),
            "out": dict(self.rows_out),
            "rejected": {"total": len(self.rejected), "reasons": reasons},
            "flagged": [f.to_json(max_lines_per_reason) for f in self.flagged],
            "time_offset_ns": self.time_offset_ns,
        }

    def to_text(self) -> str:
        """A few human-readable lines (what ``fg-rfid import`` prints without ``--json``)."""
        lines = [f"imported {self.format} logs into {self.output} ({self.mode} mode)"]
        for path, n in self.rows_in.items():
            skipped = self.skipped_lines.get(path, 0)
            lines.append(f"  read     {n:>9} rows   {path}" + (f" ({skipped} other lines skipped)" if skipped else ""))
        for topic, n in self.rows_out.items():
            lines.append(f"  wrote    {n:>9} msgs   {topic}")
        lines.append(f"  rejected {len(self.rejected):>9} rows")
        for reason, rows in self.rejected_by_reason().items():
            per_input = Counter(r.input for r in rows)
            first = rows[0]
            where = f"first at {first.input}:{first.line}" if first.line is not None else f"in {first.input}"
            lines.append(f"    {len(rows):>9} {reason} ({where}{'' if len(per_input) == 1 else ', several inputs'})")
        for f in self.flagged:
            lines.append(f"  note: {f.message}")
        return "\n".join(lines)
