"""One session's logs (reader, IMU, command markers) into one recording: :func:`import_logs`."""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import fg_rfid.importers.rows as R
from fg_rfid.errors import ImportFormatError, RecordingError
from fg_rfid.importers.commands import command_messages, read_commands
from fg_rfid.importers.csv_reads import MappedColumn, checked_mapping, parse_mapping, read_mapped_csv
from fg_rfid.importers.imu import read_imu
from fg_rfid.importers.formats import READER_FORMATS
from fg_rfid.importers.octane_csv import read_octane_csv
from fg_rfid.importers.report import Flag, ImportReport
from fg_rfid.importers.readers import align_clocks, assign_antennas, input_readers
from fg_rfid.importers.sllurp import read_sllurp
from fg_rfid.importers.timebase import settle_time_base
from fg_rfid.recording import COMMAND, READS, YAW, Setup, write_recording
from fg_rfid.recording.schemas import FORMAT_VERSION, REQUIRED_TOPICS
from fg_rfid.signal import FREQUENCY_RANGE_HZ, wrap_phase

#: Hop-table values below this are taken as MHz (a hop-table file may list 902.75 for 902.75 MHz).
HOP_TABLE_MHZ_BELOW = 1e4

PathLike = str | os.PathLike[str]


def import_logs(
    format: str,
    inputs: Sequence[PathLike],
    out: PathLike,
    *,
    setup: PathLike | Mapping[str, Any] | None = None,
    imu: PathLike | None = None,
    commands: PathLike | None = None,
    mapping: str | Mapping[str, Any] | None = None,
    hop_table: PathLike | Sequence[float] | None = None,
    readers: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> ImportReport:
    """Turns one session's reader logs (and IMU log and command markers) into a recording.

    Every data row of every input becomes one message or one rejection in the report (see
    :class:`ImportReport`). All inputs must be on one clock; an unset reader clock rebases every
    topic (:mod:`fg_rfid.importers.timebase`).

    Args:
        format: the reader log format: ``sllurp``, ``octane-csv`` or ``csv``.
        inputs: reader logs, all of ``format``; their reads are merged.
        out: the recording to write (overwritten).
        setup: a JSON file (or a dict) of setup keys (docs/contract.md section 2); values may be
            JSON values or the contract's strings. Without ``mode`` the mode is ``handheld``
            when ``imu`` or ``commands`` is given, else ``fixed`` when the setup lists
            ``antennas``; otherwise the mode must be given.
        imu: an IMU CSV (:mod:`fg_rfid.importers.imu`), written as ``/imu/yaw``.
        commands: a command-marker CSV (:mod:`fg_rfid.importers.commands`), written as
            ``/handheld/command``.
        mapping: for ``csv`` only: the column mapping, as ``--map`` text
            (:func:`parse_mapping`) or a dict.
        hop_table: the reader's hop table, for ``ChannelIndex``: a file (a JSON list, a JSON
            object with ``hop_table_hz``, or numbers separated by spaces, commas or lines, with
            ``#`` comments) or a list; values below 10 000 are MHz, others Hz. It takes
            precedence over the setup's ``hop_table_hz`` and is written into the recording's setup.
        readers: each input's reader, in input order (names in the setup's ``antennas``
            ``reader`` entries): reads get installation-wide antenna ids and ``reader``, and
            several readers' clocks are put on one (:mod:`fg_rfid.importers.readers`). Without
            it, every input is the setup's only reader.
        progress: called with a short line as each stage starts (the CLI prints them on stderr).

    Returns:
        The report: rows in per input, messages out per topic, rejections, flags.

    Raises:
        ImportFormatError: an input is unreadable or not of its format, the options do not fit
            together, the inputs are on different clocks, or no tag read survives (the
            exception's ``report`` attribute then holds the rejections). Its subclasses
            ``UnknownReaderError`` (a reader the setup does not know, inputs whose readers are
            not named) and ``ClockAlignmentError`` (readers that cannot be put on one clock).
        RecordingError: ``out`` cannot be written.
    """
    say = progress or (lambda _line: None)
    if format not in READER_FORMATS:
        raise ImportFormatError(f"unknown import format {format!r}: use {', '.join(READER_FORMATS)}")
    paths = [str(p) for p in inputs]
    if not paths:
        raise ImportFormatError("give at least one reader log to import")
    column_map = _column_map(format, mapping)
    _check_output(out, [*paths, imu, commands, None if isinstance(setup, Mapping) else setup])
    setup_data, setup_name = _load_setup(setup)
    hop_table_hz, hop_flags = _hop_table(hop_table, setup_data, setup_name)
    rec_setup = _build_setup(setup_data, setup_name, hop_table_hz, handheld_logs=imu is not None or commands is not None)

    parsed_reads = []
    for path in paths:
        say(f"reading {format} log {path}")
        if format == "sllurp":
            parsed_reads.append(read_sllurp(path, hop_table_hz))
        elif format == "octane-csv":
            parsed_reads.append(read_octane_csv(path))
        else:
            parsed_reads.append(read_mapped_csv(path, column_map, hop_table_hz))  # type: ignore[arg-type]
    names = input_readers(readers, paths, rec_setup)
    clock_flag = None
    if names is not None:
        assign_antennas(parsed_reads, names, rec_setup)
        if len(set(names)) > 1:
            say(f"putting {len(set(names))} readers on one clock")
        clock_flag = align_clocks(parsed_reads, names, [str(t["epc"]).upper() for t in rec_setup.reference_tags or []])
    imu_log = marker_log = None
    if imu is not None:
        say(f"reading IMU log {imu}")
        imu_log = read_imu(imu)
    if commands is not None:
        say(f"reading command markers {commands}")
        marker_log = read_commands(commands)
    everything = [*parsed_reads, *([imu_log.parsed] if imu_log else []), *([marker_log] if marker_log else [])]
    base = settle_time_base(everything)

    report = ImportReport(format=format, output=str(out), mode=rec_setup.mode, time_offset_ns=base.offset_ns)
    report.flagged.extend(hop_flags + ([clock_flag] if clock_flag else []) + base.flags)
    topics = {READS: _read_messages(parsed_reads, rec_setup.phase_wrap_rad, report)}
    if imu_log is not None:
        say(f"taking yaw from {imu}" if imu_log.kind == "yaw" else f"computing yaw from {imu} (Madgwick filter)")
        topics[YAW] = imu_log.yaw_messages()
    if marker_log is not None:
        topics[COMMAND] = command_messages(marker_log)
    for p in everything:
        report.rows_in[p.name] = report.rows_in.get(p.name, 0) + p.rows_in
        report.skipped_lines[p.name] = report.skipped_lines.get(p.name, 0) + p.skipped
        report.rejected.extend(sorted(p.rejected, key=lambda r: (r.line is None, r.line or 0)))
        report.flagged.extend(p.flags)
    report.rows_out = {topic: 0 for topic in topics}
    if not topics[READS]:
        raise _nothing_to_import(paths, parsed_reads, report)
    missing = [t for t in REQUIRED_TOPICS[rec_setup.mode] if not topics.get(t)]
    if missing:
        report.flagged.append(
            Flag(
                "missing_topics",
                f"a {rec_setup.mode} recording needs {', '.join(missing)}, which this import does not hold; "
                "estimators will refuse it until they are added",
                len(missing),
                details={"topics": missing},
            )
        )
    say(f"writing {out}")
    report.rows_out = write_recording(out, rec_setup, topics)
    return report


def _nothing_to_import(paths: list[str], parsed_reads: list[R.ParsedInput], report: ImportReport) -> ImportFormatError:
    n = sum(p.rows_in for p in parsed_reads)
    reasons: dict[str, int] = {}
    for p in parsed_reads:
        for r in p.rejected:
            reasons[r.reason] = reasons.get(r.reason, 0) + 1
    why = "; ".join(f"{k}x {reason}" for reason, k in sorted(reasons.items(), key=lambda kv: -kv[1])[:3])
    error = ImportFormatError(
        f"{', '.join(paths)}: no tag read to import" + (f": all {n} rows rejected ({why})" if n else " (no data rows)")
    )
    error.report = report  # type: ignore[attr-defined]
    return error


def _column_map(format: str, mapping: str | Mapping[str, Any] | None) -> dict[str, MappedColumn] | None:
    if format != "csv":
        if mapping is not None:
            raise ImportFormatError(f"a column mapping (--map) applies to the csv format only, not {format}")
        return None
    if mapping is None:
        raise ImportFormatError("the csv format needs a column mapping: --map t=COLUMN[:UNIT],epc=COLUMN,...")
    return parse_mapping(mapping) if isinstance(mapping, str) else checked_mapping(mapping)


def _check_output(out: PathLike, inputs: list[Any]) -> None:
    target = Path(out).resolve()
    for path in inputs:
        if path is not None and Path(path).resolve() == target:
            raise ImportFormatError(f"the output {out} is also an input; choose another --out")


def _load_setup(setup: PathLike | Mapping[str, Any] | None) -> tuple[dict[str, Any], str]:
    if setup is None:
        return {}, "setup"
    if isinstance(setup, Mapping):
        return dict(setup), "setup"
    name = f"setup {setup}"
    try:
        data = json.loads(Path(setup).read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        raise ImportFormatError(f"{name}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ImportFormatError(f"{name}: cannot read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise ImportFormatError(f"{name} is not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ImportFormatError(f"{name} must hold a JSON object of setup keys (docs/contract.md section 2)")
    return data, name


def _hop_table(
    hop_table: PathLike | Sequence[float] | None, setup_data: dict[str, Any], setup_name: str
) -> tuple[list[float] | None, list[Flag]]:
    from_setup = setup_data.get("hop_table_hz")
    if isinstance(from_setup, str):
        try:
            from_setup = json.loads(from_setup)
        except json.JSONDecodeError:
            raise ImportFormatError(f"{setup_name}: hop_table_hz is not a JSON list") from None
    setup_table = None if from_setup is None else _checked_table(from_setup, f"{setup_name}: hop_table_hz", mhz=False)
    if hop_table is None:
        return setup_table, []
    if isinstance(hop_table, (str, os.PathLike)):
        table = _checked_table(_read_hop_table_file(hop_table), f"hop table {hop_table}", mhz=True)
    else:
        table = _checked_table(list(hop_table), "hop table", mhz=True)
    flags = []
    if setup_table is not None and setup_table != table:
        flags.append(Flag("hop_table_overrides_setup", "the hop table given replaces the setup's hop_table_hz"))
    return table, flags


def _read_hop_table_file(path: PathLike) -> Any:
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ImportFormatError(f"hop table {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ImportFormatError(f"hop table {path}: cannot read ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        uncommented = "\n".join(line.split("#", 1)[0] for line in text.splitlines())
        return [item for item in re.split(r"[\s,;]+", uncommented) if item]
    return data.get("hop_table_hz") if isinstance(data, dict) else data


def _checked_table(values: Any, what: str, mhz: bool) -> list[float]:
    if not isinstance(values, list) or not values:
        raise ImportFormatError(f"{what} must be a non-empty list of frequencies")
    table = []
    for v in values:
        try:
            hz = float(v)
        except (TypeError, ValueError):
            raise ImportFormatError(f"{what}: {str(v)[:40]!r} is not a frequency") from None
        if mhz and hz < HOP_TABLE_MHZ_BELOW:
            hz *= 1e6
        if not (math.isfinite(hz) and FREQUENCY_RANGE_HZ[0] <= hz <= FREQUENCY_RANGE_HZ[1]):
            units = "Hz, or MHz below 10000" if mhz else "Hz"
            raise ImportFormatError(f"{what}: {str(v)[:40]} is outside 840-960 MHz (values are {units})")
        table.append(hz)
    return table


def _build_setup(data: dict[str, Any], name: str, hop_table_hz: list[float] | None, handheld_logs: bool) -> Setup:
    metadata = {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in data.items() if v is not None}
    metadata.setdefault("format_version", FORMAT_VERSION)
    if "mode" not in metadata:
        if handheld_logs:
            metadata["mode"] = "handheld"
        elif data.get("antennas"):
            metadata["mode"] = "fixed"
        else:
            raise ImportFormatError(
                "cannot tell the recording's mode: give \"mode\" (handheld, fixed or known_trajectory) in the "
                "setup JSON (--setup), or --imu / --commands for a handheld session"
            )
    if hop_table_hz is not None:
        metadata["hop_table_hz"] = json.dumps(hop_table_hz)
    try:
        setup = Setup.from_metadata(metadata)
        if setup.antennas is not None:
            setup.antenna_positions()
    except RecordingError as exc:
        raise ImportFormatError(f"{name}: {exc}") from None
    except (KeyError, TypeError, ValueError, AttributeError):
        raise ImportFormatError(f"{name}: antennas must be a list of {{\"port\", \"x\", \"y\", \"z\"}} objects") from None
    return setup


def _read_messages(parsed_reads: list[R.ParsedInput], wrap_rad: float, report: ImportReport) -> list[dict[str, Any]]:
    """``/rfid/reads`` messages in time order (ties keep input order), phase in ``[0, wrap)``."""
    folded_rows = [(p.name, r.line, r.seen_count) for p in parsed_reads for r in p.rows if r.seen_count > 1]
    if folded_rows:
        total = sum(n for _, _, n in folded_rows)
        report.flagged.append(
            Flag(
                "folded_reads",
                f"{len(folded_rows)} report(s) fold several reads (TagSeenCount > 1, {total} reads in all); each is "
                "kept as one read with the count in the extra field seen_count",
                len(folded_rows),
                [(name, line) for name, line, _ in folded_rows],
                details={"reads_folded": total},
            )
        )
    reads = sorted((r for p in parsed_reads for r in p.rows), key=lambda r: r.t_ns)
    phase = np.array([r.phase_rad for r in reads], dtype=float)
    folded = int(np.count_nonzero(phase >= wrap_rad))
    if folded:
        report.flagged.append(
            Flag(
                "phase_folded",
                f"{folded} reads had phase in [{wrap_rad:.4f}, 2pi) and were folded modulo the setup's "
                f"phase_wrap_rad ({wrap_rad:.4f})",
                folded,
            )
        )
    for r, p in zip(reads, wrap_phase(phase, wrap_rad)):
        r.phase_rad = float(p)
    return [r.to_message() for r in reads]
