"""What the command line tells a user while it works: progress bars, stage lines, or silence.

Three levels, set once by the command line (``--quiet``, default, ``--verbose``):

- ``QUIET``: nothing but errors and the result;
- ``NORMAL``: a progress bar (tqdm) on stderr when stderr is a terminal, nothing when it is
  piped, so scripts and logs get no progress noise;
- ``VERBOSE``: one line per stage on stderr, with its time, terminal or not.

Library code reports through :func:`stages` and :func:`counter`; they do nothing unless the
command line asked for them, so calls from Python stay silent.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, TextIO

QUIET, NORMAL, VERBOSE = 0, 1, 2
#: How often a bar redraws its elapsed time while a stage runs without updates, seconds.
REFRESH_S = 0.5

_level = QUIET


def set_verbosity(level: int) -> None:
    """Sets the level for this process (the command line calls it; library users need not)."""
    global _level
    _level = level


def verbosity() -> int:
    """The level set by :func:`set_verbosity` (``QUIET`` unless the command line set one)."""
    return _level


def _stream() -> TextIO:
    return sys.stderr


def bars_wanted() -> bool:
    """Progress bars: at ``NORMAL`` and only when stderr is a terminal."""
    stream = _stream()
    return _level == NORMAL and hasattr(stream, "isatty") and stream.isatty()


def note(line: str) -> None:
    """A line on stderr at ``NORMAL`` and ``VERBOSE`` (a notice a user should see, such as a
    model being trained), never at ``QUIET``."""
    if _level >= NORMAL:
        print(line, file=_stream(), flush=True)


class _Stages:
    """The reporter :func:`stages` yields: ``stage(name)`` starts the next stage."""

    def __init__(self, label: str, total: int):
        self.label, self.total = label, total
        self.started = self.stage_started = time.perf_counter()
        self.name: str | None = None
        self.done = 0
        self.bar: Any = None
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None
        if bars_wanted():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=label, file=_stream(), leave=False,
                            bar_format="{desc}: {n_fmt}/{total_fmt} {postfix} [{elapsed}]")
            # A stage can run for minutes without an update; the bar's clock keeps moving.
            self._ticker = threading.Thread(target=self._tick, daemon=True)
            self._ticker.start()

    def _tick(self) -> None:
        while not self._stop.wait(REFRESH_S):
            self.bar.refresh()

    def _finish_stage(self) -> None:
        if self.name is None:
            return
        self.done += 1
        if _level == VERBOSE:
            print(f"{self.label}: {self.name} {time.perf_counter() - self.stage_started:.2f} s",
                  file=_stream(), flush=True)
        if self.bar is not None:
            self.bar.update(1)

    def stage(self, name: str) -> None:
        """Ends the current stage and starts ``name``."""
        self._finish_stage()
        self.name, self.stage_started = name, time.perf_counter()
        if self.bar is not None:
            self.bar.set_postfix_str(name)

    def close(self) -> None:
        self._finish_stage()
        self.name = None
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        if self.bar is not None:
            self.bar.close()
        if _level == VERBOSE:
            print(f"{self.label}: done in {time.perf_counter() - self.started:.2f} s", file=_stream(), flush=True)


@contextmanager
def stages(label: str, total: int) -> Iterator[_Stages]:
    """Reports a job of ``total`` named stages (a bar of stages and elapsed time, or lines).

    Example::

        with stages("track walk.mcap", 3) as report:
            report.stage("reading")
            ...
            report.stage("tracking")
    """
    reporter = _Stages(label, total)
    try:
        yield reporter
    finally:
        reporter.close()


class _Counter:
    """The reporter :func:`counter` yields: ``update(n)`` counts ``n`` more items done."""

    def __init__(self, label: str, total: int | None, unit: str):
        self.label, self.total, self.unit = label, total, unit
        self.count = 0
        self.started = time.perf_counter()
        self.bar: Any = None
        if bars_wanted():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=label, unit=unit, file=_stream(), leave=False)

    def update(self, n: int = 1) -> None:
        self.count += n
        if self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if _level == VERBOSE:
            of = "" if self.total is None else f" of {self.total}"
            print(f"{self.label}: {self.count}{of} {self.unit} in {time.perf_counter() - self.started:.2f} s",
                  file=_stream(), flush=True)


@contextmanager
def counter(label: str, total: int | None, unit: str) -> Iterator[_Counter]:
    """Reports a job of ``total`` items (``None``: unknown) counted as they are done."""
    reporter = _Counter(label, total, unit)
    try:
        yield reporter
    finally:
        reporter.close()
