"""Where numba keeps fg_rfid's compiled kernels: one writable folder for every process.

numba caches a ``cache=True`` function beside its source (``__pycache__``) when it can write
there, else in a user folder; a fresh process whose cache is cold, or that cannot write one,
compiles every kernel again (seconds on the first SCAN or the first tracked second), and where
nothing is writable numba refuses to decorate the function at all. fg_rfid names the folder
itself: ``NUMBA_CACHE_DIR`` when it is set, else ``~/.cache/fg_rfid/numba``, else a folder in
the temporary directory, the first that can be written; the command line and the workers of
``track --all-tags`` (``fg_rfid.fixed.all_tags.engines``) then share one cache, so a kernel
compiled by one process is loaded by the next, whether or not the installation is writable.

Importing this module sets the folder (:func:`use_numba_cache`); the kernel modules import
it before numba, so it is set before their first kernel is decorated, and the process pool
imports it for its workers' environment without loading numba. numba's configuration is the
process's: user code compiled in the same process caches there too.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

from fg_rfid.errors import EngineError


def numba_cache_dir() -> Path:
    """``$NUMBA_CACHE_DIR`` if set, else ``~/.cache/fg_rfid/numba``, else a folder in the
    temporary directory: the first that can be written.

    Raises:
        EngineError: none of them can be written.
    """
    env = os.environ.get("NUMBA_CACHE_DIR")
    candidates = [Path(env)] if env else []
    candidates += [Path.home() / ".cache" / "fg_rfid" / "numba", Path(tempfile.gettempdir()) / f"fg_rfid-numba-{os.getuid()}"]
    for path in candidates:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(path, os.W_OK):
            return path
    raise EngineError(f"no writable folder for the compiled kernels: tried {', '.join(map(str, candidates))}; set NUMBA_CACHE_DIR")


def use_numba_cache() -> None:
    """Points numba at :func:`numba_cache_dir` for the kernels decorated from now on; where no
    folder can be written, numba keeps its own choice. The environment variable is set too:
    numba reads it again whenever another ``NUMBA_`` variable changes, and child processes
    inherit it."""
    try:
        folder = str(numba_cache_dir())
    except EngineError:
        return
    os.environ["NUMBA_CACHE_DIR"] = folder
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba already read the environment when it was imported
        config.CACHE_DIR = folder


use_numba_cache()
