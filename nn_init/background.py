"""Training a geometry's hyperbola network into the user's cache in a detached process.

``start_training(geometry)`` returns at once; a new process (``python -m nn_init.background``,
its own session, so closing the terminal or a Ctrl-C in it does not stop it) trains with
``nn_init.train.train_model`` and saves to ``nn_init.cache.cache_path(geometry)`` (or another
file); the next ``track`` finds the network there. The save is atomic (``HyperbolaModel.save``),
so a killed or crashed training leaves no file, never a partial one.

Beside the model, while training runs: ``<name>.training``, a lock holding the worker's process
id, so that a second start for the same file reports the running one instead of starting
another (a lock whose process is gone is taken over), ``<name>.job.json``, what to train, and
``<name>.log``, the worker's progress lines and, should it fail, its error.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from typing import Any

from fg_rfid.geometry import Geometry
from nn_init.cache import cache_path


@dataclass(frozen=True)
class BackgroundTraining:
    """A training started (or found running) for one geometry.

    Attributes:
        pid: the worker's process id.
        out: the model file it writes.
        log: its progress and errors.
        already_running: the worker was started earlier, not by this call.
    """

    pid: int
    out: Path
    log: Path
    already_running: bool


def _files(out: Path) -> tuple[Path, Path, Path]:
    """The lock, log and job files of a training into ``out``."""
    return out.with_suffix(".training"), out.with_suffix(".log"), out.with_suffix(".job.json")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def running_training(out: Path) -> int | None:
    """The process id of a live background training into ``out``, or ``None``."""
    lock, _, _ = _files(out)
    try:
        pid = int(lock.read_text().strip() or 0)
    except (OSError, ValueError):
        return None
    return pid if pid > 0 and _alive(pid) else None


def start_training(
    geometry: Geometry, out: str | os.PathLike[str] | None = None, options: dict[str, Any] | None = None,
    *, cold: bool = False,
) -> BackgroundTraining:
    """Starts training ``geometry``'s network, detached; returns at once.

    Args:
        geometry: the installation.
        out: the model file; default the user's cache (``nn_init.cache.cache_path``).
        options: keyword arguments of ``nn_init.train.train_model`` (JSON types); the worker
            adds the warm start (``nn_init.cache.warm_start_for``) unless ``cold`` is true.

    Raises:
        TrainingUnavailableError: torch is not installed (checked here, not in the worker,
            so that the caller hears of it).
    """
    from nn_init.cache import trainer

    trainer()
    out = cache_path(geometry) if out is None else Path(out)
    lock, log, job = _files(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        lock_fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        pid = running_training(out)
        if pid is not None:
            return BackgroundTraining(pid, out, log, already_running=True)
        lock.unlink(missing_ok=True)  # stale: its process is gone
        lock_fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    try:
        job.write_text(json.dumps({"geometry": geometry.to_dict(), "options": options or {}, "cold": cold}))
        with open(log, "wb") as log_handle:
            worker = subprocess.Popen(
                [sys.executable, "-m", "nn_init.background", str(out)],
                stdin=subprocess.DEVNULL,
                stdout=log_handle,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                close_fds=True,
            )
        os.write(lock_fd, str(worker.pid).encode())
    except BaseException:
        lock.unlink(missing_ok=True)
        raise
    finally:
        os.close(lock_fd)
    return BackgroundTraining(worker.pid, out, log, already_running=False)


def _work(out: Path) -> int:
    """The worker: trains as its job file says, saves atomically, removes its lock and job."""
    from nn_init.cache import warm_start_for
    from nn_init.train import train_model

    lock, _, job_file = _files(out)
    # `kill PID` ends the training like Ctrl-C does: through the cleanup below, no file written
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    try:
        job = json.loads(job_file.read_text())
        geometry = Geometry.from_dict(job["geometry"])
        warm_start = None if job["cold"] else warm_start_for(geometry)
        report = train_model(geometry, out, progress=True, warm_start=warm_start, **job["options"])
        print(f"wrote {out}: mean error {report.mean_error_m * 100:.2f} cm on a "
              f"{report.eval_step_m * 1000:.0f} mm grid, {report.wall_time_s:.0f} s", flush=True)
        return 0
    finally:
        lock.unlink(missing_ok=True)
        job_file.unlink(missing_ok=True)


if __name__ == "__main__":
    sys.exit(_work(Path(sys.argv[1])))
