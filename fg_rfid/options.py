"""One way to build an options dataclass from keyword overrides, for every estimator and
simulator: unknown names are a typed error that lists the known ones."""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any, TypeVar

from fg_rfid.errors import FgRfidError

OptionsT = TypeVar("OptionsT")


def with_overrides(cls: type[OptionsT], options: OptionsT | None, overrides: dict[str, Any], what: str,
                   error: type[FgRfidError]) -> OptionsT:
    """``options`` (or ``cls()``'s defaults) with the named dataclass fields replaced.

    Args:
        cls: the options dataclass.
        options: the options to start from; ``None`` starts from the defaults.
        overrides: field names and their new values.
        what: what the options are for, named in the error message ("fixed", "factor-graph").
        error: the exception type raised for an unknown name.

    Raises:
        error: an override names no field of ``cls``.
    """
    base = options if options is not None else cls()
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise error(f"unknown {what} option(s) {', '.join(unknown)}; options are {', '.join(sorted(names))}")
    return replace(base, **overrides)
