"""Several readers' logs in one import: each input's reader, antenna ids, one clock.

- Each input is one reader's log: ``--readers NAME,...`` names them in input order; without it,
  every input is the setup's only reader (an error when the setup's ``antennas`` name several).
- A read's ``antenna`` is its port on its reader; the setup's ``antennas`` entries map
  (``reader``, ``reader_port``) to the installation-wide antenna id the recording carries
  (:meth:`fg_rfid.recording.Setup.reader_antennas`), and every read carries ``reader``. A port
  the setup does not list for that reader rejects the row.
- With more than one reader, every reader's times are put on one clock
  (:mod:`fg_rfid.importers.clocks`): by the host timestamps when every read has one, else by
  the setup's reference tags, readers fitted one by one against readers already on the
  installation's clock (the first input's reader's). The report's ``clocks_aligned`` flag says
  which method was used and every reader's fitted offset and drift.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

import fg_rfid.importers.rows as R
from fg_rfid.errors import ClockAlignmentError, RecordingError, RowRejected, UnknownReaderError
from fg_rfid.importers.clocks import ClockFit, fit_host_clock, fit_reference_clock
from fg_rfid.importers.report import Flag
from fg_rfid.recording import Setup


def input_readers(readers: Sequence[str] | None, paths: list[str], setup: Setup) -> list[str] | None:
    """Each input's reader, or ``None`` for a setup without readers and no ``--readers``.

    Raises:
        UnknownReaderError: ``readers`` does not name one reader per input, names a reader the
            setup does not know, or is missing while the setup has several readers.
    """
    named = bool(setup.antennas) and any("reader" in entry for entry in setup.antennas)
    if readers is None and not named:
        return None
    if not setup.antennas:
        raise UnknownReaderError("--readers needs a setup whose antennas name their readers (\"reader\" entries)")
    try:
        known = sorted({reader for reader, _ in setup.reader_antennas()})
    except RecordingError as exc:
        raise UnknownReaderError(f"setup: {exc}") from None
    if readers is None:
        if len(known) > 1:
            raise UnknownReaderError(
                f"the setup's antennas belong to readers {', '.join(known)}: name each input's reader with "
                f"--readers {','.join(known)} (in input order)"
            )
        return [known[0]] * len(paths)
    names = [str(r).strip() for r in readers]
    if len(names) != len(paths):
        raise UnknownReaderError(f"--readers names {len(names)} reader(s) for {len(paths)} input(s): give one per input")
    for name in names:
        if name not in known:
            raise UnknownReaderError(f"reader {name!r} is not in the setup's antennas (readers: {', '.join(known)})")
    return names


def assign_antennas(parsed: list[R.ParsedInput], names: list[str], setup: Setup) -> None:
    """Sets every read's reader and installation-wide antenna id, in place; a read on a port
    the setup does not list for its reader moves to the input's rejections."""
    ports = setup.reader_antennas()
    for inp, name in zip(parsed, names):
        kept = []
        for row in inp.rows:
            antenna = ports.get((name, row.antenna))
            if antenna is None:
                inp.reject(row.line, RowRejected(f"antenna port not in the setup for {name}", str(row.antenna)))
                continue
            row.antenna, row.reader = antenna, name
            kept.append(row)
        inp.rows[:] = kept


def align_clocks(parsed: list[R.ParsedInput], names: list[str], reference_epcs: list[str]) -> Flag | None:
    """Puts every reader's reads on one clock, in place (module docstring). ``None`` for one reader.

    Raises:
        ClockAlignmentError: a reader cannot be aligned (no host timestamps, no usable
            reference tag read by it and an aligned reader).
    """
    order = list(dict.fromkeys(names))
    if len(order) < 2:
        return None
    rows = {name: [r for inp, n in zip(parsed, names) if n == name for r in inp.rows] for name in order}
    empty = [name for name in order if not rows[name]]
    if empty:
        raise ClockAlignmentError(f"no read of {', '.join(empty)} survives: its clock cannot be aligned")
    if all(r.host_t_ns is not None for name in order for r in rows[name]):
        fits = [_host_fit(name, [(inp.name, inp.rows) for inp, n in zip(parsed, names) if n == name]) for name in order]
        method = "host timestamps"
    else:
        fits = _reference_fits(order, rows, reference_epcs)
        method = f"reference tag (the installation's clock is {order[0]}'s)"
    by_name = {f.reader: f for f in fits}
    for name in order:
        t = by_name[name].apply(np.array([r.t_ns for r in rows[name]], dtype=np.int64))
        for r, tn in zip(rows[name], t.tolist()):
            r.t_ns = tn
    described = "; ".join(
        f"{f.reader} {f.offset_ns / 1e9:+.6f} s, {f.drift * 1e6:+.2f} ppm" + (f" (by {f.epc} against {f.against})" if f.epc else "")
        for f in fits
    )
    return Flag(
        "clocks_aligned",
        f"{len(order)} readers put on one clock by {method}: {described}",
        count=sum(len(v) for v in rows.values()),
        details={"method": method.split(" (")[0], "readers": [f.to_json() for f in fits]},
    )


def _host_fit(name: str, inputs: list[tuple[str, list[R.ReadRow]]]) -> ClockFit:
    """A reader's clock against its host's, from each report's (input, line) latest read."""
    latest: dict[tuple[str, int | None, int], int] = {}
    for input_name, rows in inputs:
        for r in rows:
            key = (input_name, r.line, int(r.host_t_ns))  # type: ignore[arg-type]
            latest[key] = max(latest.get(key, r.t_ns), r.t_ns)
    keys = list(latest)
    return fit_host_clock(name, np.array([latest[k] for k in keys], dtype=np.int64), np.array([k[2] for k in keys], dtype=np.int64))


def _reference_fits(order: list[str], rows: dict[str, list[R.ReadRow]], reference_epcs: list[str]) -> list[ClockFit]:
    """Every reader fitted against one already on the first reader's clock, by a reference tag."""
    if not reference_epcs:
        raise ClockAlignmentError(
            f"cannot put {', '.join(order)} on one clock: the logs carry no host timestamps on every read "
            "and the setup lists no reference_tags"
        )
    times = {
        name: {epc: np.array([r.t_ns for r in rows[name] if r.epc == epc], dtype=np.int64) for epc in reference_epcs}
        for name in order
    }
    fits = {order[0]: ClockFit(order[0], "reference clock", 0, 0.0, int(min(r.t_ns for r in rows[order[0]])), 0)}
    aligned = {order[0]: times[order[0]]}
    errors: list[str] = []
    progress = True
    while progress and len(fits) < len(order):
        progress = False
        for name in order:
            if name in fits:
                continue
            for against, their in list(aligned.items()):
                for epc in reference_epcs:
                    if not (times[name][epc].size and their[epc].size):
                        continue
                    try:
                        fit = fit_reference_clock(name, against, epc, their[epc], times[name][epc])
                    except ClockAlignmentError as exc:
                        errors.append(str(exc))
                        continue
                    fits[name] = fit
                    aligned[name] = {e: fit.apply(t) for e, t in times[name].items()}
                    progress = True
                    break
                if name in fits:
                    break
    missing = [name for name in order if name not in fits]
    if missing:
        why = errors[-1] if errors else f"no reference tag ({', '.join(reference_epcs)}) is read by them and an aligned reader"
        raise ClockAlignmentError(f"cannot put {', '.join(missing)} on {order[0]}'s clock without host timestamps: {why}")
    return [fits[name] for name in order]
