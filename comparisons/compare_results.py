"""Two comparison ``results.json`` files side by side: every figure that differs.

A refactor that must not change behaviour is checked by running the same comparison before and
after (``fg-rfid bench --quick --out DIR``) and comparing the two files here; timings, which
differ from run to run, are left out by name.

    python -m comparisons.compare_results BEFORE/results.json AFTER/results.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterable
from typing import Any

#: Fields that hold timings or the machine: they differ between any two runs.
TIMING_FIELDS = ("update_s", "runtime_s", "wall_time", "wall_s", "time_s", "_ms", "speed", "machine", "load")


def differences(before: Any, after: Any, rel_tol: float = 1e-9, skip: Iterable[str] = TIMING_FIELDS,
                path: str = "") -> list[tuple[str, Any, Any]]:
    """Every ``(path, before, after)`` where the two documents differ.

    Numbers count as equal within ``rel_tol`` (relative to the larger magnitude, or to 1 below
    it); a path that contains any of ``skip`` is not compared.
    """
    skip = tuple(skip)
    if any(s in path for s in skip):
        return []
    if isinstance(before, dict) and isinstance(after, dict):
        out: list[tuple[str, Any, Any]] = []
        for key in sorted(set(before) | set(after), key=str):
            here = f"{path}/{key}"
            if key not in before or key not in after:
                if not any(s in here for s in skip):
                    out.append((here, before.get(key, "<missing>"), after.get(key, "<missing>")))
                continue
            out += differences(before[key], after[key], rel_tol, skip, here)
        return out
    if isinstance(before, list) and isinstance(after, list):
        if len(before) != len(after):
            return [(path, f"{len(before)} items", f"{len(after)} items")]
        return [d for i, (b, a) in enumerate(zip(before, after)) for d in differences(b, a, rel_tol, skip, f"{path}[{i}]")]
    numbers = (int, float)
    if isinstance(before, numbers) and isinstance(after, numbers) and not isinstance(before, bool):
        if before == after or (math.isnan(before) and math.isnan(after)):
            return []
        if abs(before - after) <= rel_tol * max(1.0, abs(before), abs(after)):
            return []
        return [(path, before, after)]
    return [] if before == after else [(path, before, after)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m comparisons.compare_results", description=__doc__.splitlines()[0])
    parser.add_argument("before")
    parser.add_argument("after")
    parser.add_argument("--rel-tol", type=float, default=1e-9, help="relative tolerance for numbers (default 1e-9)")
    args = parser.parse_args(argv)
    with open(args.before) as f_before, open(args.after) as f_after:
        found = differences(json.load(f_before), json.load(f_after), args.rel_tol)
    for where, old, new in found:
        print(f"{where}: {old!r} -> {new!r}")
    print(f"{len(found)} differences (timings left out)", file=sys.stderr)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
