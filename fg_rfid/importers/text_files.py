"""Opening text logs and walking CSV tables with line numbers.

Text is UTF-8 (a byte-order mark is allowed) or UTF-16 with a byte-order mark, as Windows
tools write; undecodable bytes become U+FFFD and reach the row checks, so one bad byte
rejects one row, not the file. A file with NUL bytes is binary and refused whole.

CSV tables: the delimiter is ``,``, ``;`` or tab, whichever the header line holds most of.
Blank lines and lines starting with ``#`` or ``//`` are skipped (and counted); so are lines
before the header, where a format allows a preamble. Header names are matched leniently:
:func:`header_key` ignores case, spaces and punctuation.
"""

from __future__ import annotations

import csv
import functools
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TextIO

from fg_rfid.errors import ImportFormatError

_SNIFF_BYTES = 8192
_DELIMITERS = (",", ";", "\t")


def open_text(path: str | os.PathLike[str], kind: str) -> TextIO:
    """Opens a log for reading as text.

    Raises:
        ImportFormatError: missing, a directory, unreadable, empty or binary.
    """
    p = Path(path)
    try:
        with open(p, "rb") as f:
            head = f.read(_SNIFF_BYTES)
    except FileNotFoundError:
        raise ImportFormatError(f"{p}: no such {kind} file") from None
    except IsADirectoryError:
        raise ImportFormatError(f"{p} is a directory, not a {kind} file") from None
    except OSError as exc:
        raise ImportFormatError(f"{p}: cannot read the {kind} file ({exc.strerror})") from None
    if not head.strip():
        raise ImportFormatError(f"{p}: the {kind} file is empty")
    if head.startswith((b"\xff\xfe", b"\xfe\xff")):
        encoding = "utf-16"
    elif b"\x00" in head:
        raise ImportFormatError(f"{p} is a binary file, not a {kind} text log")
    else:
        encoding = "utf-8-sig"
    try:
        return open(p, encoding=encoding, errors="replace", newline="")
    except OSError as exc:
        raise ImportFormatError(f"{p}: cannot read the {kind} file ({exc.strerror})") from None


_NOT_ALNUM = re.compile(r"[^0-9a-z]")


@functools.lru_cache(maxsize=4096)
def header_key(name: str) -> str:
    """A header name reduced to lower-case letters and digits: ``Peak RSSI (dBm)`` -> ``peakrssidbm``."""
    return _NOT_ALNUM.sub("", name.lower())


def find_column(header: list[str], *aliases: str) -> int | None:
    """Index of the first header cell matching one of ``aliases`` (compared by :func:`header_key`)."""
    keys = [header_key(h) for h in header]
    for alias in aliases:
        wanted = header_key(alias)
        if wanted in keys:
            return keys.index(wanted)
    return None


def _is_skipped(line: str) -> bool:
    text = line.strip()
    return not text or text.startswith(("#", "//"))


class CsvTable:
    """A CSV log: its header and its data rows, each with its line number.

    Args:
        path: the file.
        kind: what the file is, for messages ("Octane CSV", "IMU").
        is_header: tells the header row from preamble lines.
        max_preamble: lines tolerated before the header (0: the first line is the header).
        expected: a hint for the error when no header is found.

    Raises:
        ImportFormatError: the file cannot be read or holds no header.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        kind: str,
        is_header: Callable[[list[str]], bool],
        expected: str,
        max_preamble: int = 0,
    ):
        self.path = str(path)
        self.skipped = 0
        self._file = open_text(path, kind)
        self._lines = enumerate(self._file, start=1)
        try:
            self.header, self.delimiter = self._find_header(kind, is_header, expected, max_preamble)
        except BaseException:
            self._file.close()
            raise

    def _find_header(
        self, kind: str, is_header: Callable[[list[str]], bool], expected: str, max_preamble: int
    ) -> tuple[list[str], str]:
        looked = 0
        for _, line in self._lines:
            if _is_skipped(line):
                self.skipped += 1
                continue
            delimiter = max(_DELIMITERS, key=line.count)
            try:
                cells = [c.strip() for c in next(csv.reader([line], delimiter=delimiter), [])]
            except csv.Error:
                cells = []
            if cells and is_header(cells):
                self.skipped += 1
                return cells, delimiter
            looked += 1
            if looked > max_preamble:
                break
            self.skipped += 1
        raise ImportFormatError(f"{self.path} is not a {kind} file: no header with {expected} was found")

    def rows(self) -> Iterator[tuple[int, list[str] | None]]:
        """Data rows as ``(line, cells)``; ``cells`` is ``None`` for a line that is not valid CSV.

        Every physical line is one row: reader logs never quote line breaks, and a stray quote
        must not swallow the lines after it.
        """
        try:
            for number, line in self._lines:
                if _is_skipped(line):
                    self.skipped += 1
                    continue
                yield number, self._parse(line)
        finally:
            self._file.close()

    def _parse(self, line: str) -> list[str] | None:
        try:
            rows = list(csv.reader([line], delimiter=self.delimiter, strict=True))
        except csv.Error:
            return None
        return [c.strip() for c in rows[0]] if len(rows) == 1 else None

    def cells_match_header(self, cells: list[str]) -> bool:
        """Whether a row has the header's cells (trailing empty cells are tolerated)."""
        if len(cells) < len(self.header):
            return False
        return all(not c for c in cells[len(self.header) :])
