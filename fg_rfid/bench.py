"""``fg-rfid bench``: the comparisons of a checkout of the fg_rfid repository, run from here.

The comparisons (``comparisons/`` at the top of the repository) stand beside the library and
are not part of what is installed, so the library never imports them: it finds the checkout
that holds them and runs ``python -m comparisons.bench`` (or ``comparisons.stress``) there, in a
process of its own.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from fg_rfid.errors import CheckoutError

#: What marks a checkout of the repository: the comparisons' entry point, relative to its root.
BENCH_ENTRY = Path("comparisons") / "bench.py"


def find_checkout(start: Path | None = None, package_dir: Path | None = None) -> Path:
    """The root of the repository checkout whose comparisons ``fg-rfid bench`` runs.

    Searched upward from ``start`` (the current directory), then next to the installed package's
    source (an editable install of a checkout).

    Args:
        start: where the upward search begins; the current directory when ``None``.
        package_dir: the folder of the ``fg_rfid`` package; this module's when ``None``.

    Raises:
        CheckoutError: neither place is in a checkout that holds the comparisons.
    """
    here = (start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / BENCH_ENTRY).is_file():
            return folder
    beside = (package_dir or Path(__file__).parent).resolve().parent
    if (beside / BENCH_ENTRY).is_file():
        return beside
    raise CheckoutError("bench runs the comparisons of a checkout of the fg_rfid repository: run it from the checkout")


def run_bench(quick: bool = False, out: str | None = None, workers: int = 2, start: Path | None = None,
              extra_args: Sequence[str] = (), module: str = "comparisons.bench") -> int:
    """Runs the comparisons of the checkout :func:`find_checkout` finds, in a child process.

    Args:
        quick: the small run (CI) instead of the full one.
        out: the output folder; the comparisons' default (``comparisons/results/bench[-quick]``)
            when ``None``.
        workers: processes the comparisons use.
        start: where the search for the checkout begins (the current directory when ``None``).
        extra_args: further arguments of the comparison (``--quiet``, ``--verbose``).
        module: the comparison to run: ``comparisons.bench``, or ``comparisons.stress`` for the
            stress matrix (``fg-rfid bench --stress``).

    Returns:
        The comparisons' exit status.

    Raises:
        CheckoutError: no checkout found.
    """
    root = find_checkout(start)
    argv: list[str] = ["--quick"] if quick else []
    if out:
        # the child runs in the checkout: a relative folder means the caller's current directory
        argv += ["--out", str(Path(out).resolve())]
    argv += ["--workers", str(workers), *extra_args]
    return _run(root, module, argv)


def _run(root: Path, module: str, argv: Sequence[str]) -> int:
    return subprocess.run([sys.executable, "-m", module, *argv], cwd=root, check=False).returncode
