"""Where the trackers run: in the caller's process, on a local process pool, or on Ray.

Every engine carries the routed slices to :class:`~fg_rfid.fixed.all_tags.trackers.TrackerGroup` s,
in order: a group per worker, holding the tags a stable hash of the EPC gives it
(``routing.worker_of``), or, for a recording on Ray, a group per tag and stay. Each tag's input
is the router's either way, so the tracks depend neither on the engine nor on the workers.

- ``inline``: one group in the caller's process (the library's default for a live stream).
- ``local``: ``workers`` processes of this machine (fresh interpreters), each
  holding the trackers of its tags, fed batch by batch through a pipe; the next batch is
  decoded while the workers track the last one.
- ``ray``: on a local Ray started for the run (``ray.init(num_cpus=workers)``) or on the
  cluster at ``ray_address``. A live stream: ``workers`` actors (one CPU each), each holding
  the trackers of its tags; calls to one actor run in the order they were made, so each tag's
  slices stay in order. A recording: one task per tag and stay, submitted when the tag
  retires, with the slices its tracker would have been pushed (:class:`RayEngine`). Ray is an
  optional extra (``pip install 'fg-rfid[ray]'``); on a cluster, every node needs fg_rfid
  installed.

Workers run their linear algebra single-threaded (several trackers per core already fill the
cores; BLAS threads would only contend for them), and compile the numba kernels into a
writable cache (:func:`numba_cache_dir`) so that a worker compiles each kernel once per
machine, not once per start.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from fg_rfid._numba_cache import numba_cache_dir
from fg_rfid.errors import EngineError, FgRfidError
from fg_rfid.fixed.all_tags.routing import RoutedSlice
from fg_rfid.fixed.all_tags.trackers import TagPoint, TagTrack

ENGINES = ("local", "ray")
#: ``inline`` runs in the caller's process: for live streams and tests, not on the command line.
LIBRARY_ENGINES = ("inline", *ENGINES)
#: Thread counts of the numeric libraries in a worker.
SINGLE_THREADED = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                          "NUMEXPR_NUM_THREADS", "NUMBA_NUM_THREADS")}
#: Seconds to wait for a Ray cluster's address to answer before calling it unreachable.
RAY_CONNECT_TIMEOUT_S = 3.0
#: Batches an actor may have queued before the driver waits for it (bounds the memory the
#: queued slices take while reading runs ahead of tracking).
RAY_QUEUED_BATCHES = 2


def worker_environment() -> dict[str, str]:
    """The environment variables of a worker: single-threaded numerics, the numba cache."""
    return {**SINGLE_THREADED, "NUMBA_CACHE_DIR": str(numba_cache_dir())}


def _prepare_worker() -> None:
    """In a fresh worker, before the trackers are imported (numba reads its cache folder at
    import): the environment, and BLAS held to one thread where it is already loaded."""
    for name, value in SINGLE_THREADED.items():
        os.environ[name] = value
    os.environ.setdefault("NUMBA_CACHE_DIR", str(numba_cache_dir()))
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def _group(args: tuple[Any, ...]) -> Any:
    _prepare_worker()
    from fg_rfid.fixed.all_tags.trackers import TrackerGroup

    return TrackerGroup(*args)


class InlineEngine:
    """One group of trackers in the caller's process."""

    name = "inline"

    def __init__(self, group_args: tuple[Any, ...]):
        from fg_rfid.fixed.all_tags.trackers import TrackerGroup

        self.workers = 1
        self._group = TrackerGroup(*group_args)

    def feed(self, slices: list[RoutedSlice], live: bool) -> list[TagPoint]:
        return self._group.feed(slices, live)

    def finish(self) -> list[TagTrack]:
        return self._group.finish()

    def close(self) -> None:
        self._group = None


def serve(conn: Any) -> None:
    """A pool worker's loop: builds its group from the first message, then feeds it what the
    driver sends and answers every request (``fg_rfid.fixed.all_tags.worker`` runs it)."""
    try:
        group = _group(conn.recv())
    except Exception as exc:  # noqa: BLE001 - relayed to the driver, which raises it
        conn.send(("error", exc))
        return
    conn.send(("ok", None))
    while True:
        try:
            kind, payload = conn.recv()
        except (EOFError, OSError):
            return
        if kind == "stop":
            return
        try:
            result = group.feed(*payload) if kind == "feed" else group.finish()
            conn.send(("ok", result))
        except Exception as exc:  # noqa: BLE001 - relayed to the driver, which raises it
            try:
                conn.send(("error", exc))
            except Exception:  # noqa: BLE001 - an exception that does not pickle
                conn.send(("error", RuntimeError(f"{type(exc).__name__}: {exc}")))


class _Pipe:
    """A worker's two pipes, as the driver sees them."""

    def __init__(self, to_worker: Any, from_worker: Any):
        self.to_worker, self.from_worker = to_worker, from_worker

    def send(self, message: Any) -> None:
        self.to_worker.send(message)

    def recv(self) -> Any:
        return self.from_worker.recv()

    def close(self) -> None:
        self.to_worker.close()
        self.from_worker.close()


class LocalEngine:
    """``workers`` spawned processes, each holding the trackers of its tags.

    Raises:
        EngineError: a worker could not start or died.
    """

    name = "local"

    def __init__(self, group_args: tuple[Any, ...], workers: int):
        # Workers are fresh interpreters (not forks of a process that may hold threads or a
        # Ray connection), started as a module: unlike multiprocessing's spawn they do not run
        # the caller's script again, which would need an ``if __name__ == "__main__"`` guard.
        self.workers = workers
        self._conns: list[_Pipe] = []
        self._processes: list[subprocess.Popen[bytes]] = []
        self._waiting = [0] * workers  # requests sent, not yet answered
        env = {**os.environ, **worker_environment()}
        # the workers import this fg_rfid, wherever the caller found it (a checkout on sys.path too)
        here = str(Path(__file__).resolve().parents[3])
        env["PYTHONPATH"] = os.pathsep.join([here, *filter(None, [os.environ.get("PYTHONPATH")])])
        try:
            for _ in range(workers):
                down_r, down_w = os.pipe()
                up_r, up_w = os.pipe()
                process = subprocess.Popen(
                    [sys.executable, "-m", "fg_rfid.fixed.all_tags.worker", str(down_r), str(up_w)],
                    pass_fds=(down_r, up_w), env=env, stdin=subprocess.DEVNULL,
                )
                os.close(down_r)
                os.close(up_w)
                self._conns.append(_Pipe(Connection(down_w, readable=False), Connection(up_r, writable=False)))
                self._processes.append(process)
            for w in range(workers):
                self._send(w, group_args)
            for w in range(workers):
                self._collect(w)
        except BaseException:
            self.close()
            raise

    def _answer(self, w: int) -> Any:
        try:
            status, value = self._conns[w].recv()
        except (EOFError, OSError):
            code = self._processes[w].poll()
            raise EngineError(f"tracker worker {w} died (exit code {code})") from None
        if status == "error":
            raise value
        return value

    def _collect(self, w: int) -> list[Any]:
        out = []
        while self._waiting[w]:
            self._waiting[w] -= 1
            out.append(self._answer(w))
        return out

    def feed(self, slices: list[RoutedSlice], live: bool) -> list[TagPoint]:
        """Sends each worker its share; live, waits for the positions; else returns at once,
        having collected the answers to the batch before (one batch in flight per worker)."""
        points: list[TagPoint] = []
        for w in range(self.workers):
            share = [p for p in (s.part(w, self.workers) for s in slices) if p is not None]
            if not share:
                continue
            if not live:
                self._collect(w)
            self._send(w, ("feed", (share, live)))
        if live:
            for w in range(self.workers):
                for answer in self._collect(w):
                    points.extend(answer)
        return points

    def _send(self, w: int, message: Any) -> None:
        try:
            self._conns[w].send(message)
        except (BrokenPipeError, OSError):
            raise EngineError(f"tracker worker {w} died (exit code {self._processes[w].poll()})") from None
        self._waiting[w] += 1

    def finish(self) -> list[TagTrack]:
        tracks: list[TagTrack] = []
        for w in range(self.workers):
            self._collect(w)
            self._send(w, ("finish", None))
        for w in range(self.workers):
            for answer in self._collect(w):
                tracks.extend(answer)
        return tracks

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(("stop", None))
            except (BrokenPipeError, OSError):
                pass
            conn.close()
        for process in self._processes:
            try:
                process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        self._conns, self._processes = [], []


class _GroupActor:
    """A Ray actor holding one :class:`TrackerGroup`."""

    def __init__(self, group_args: tuple[Any, ...]):
        self.group = _group(group_args)

    def feed(self, slices: list[RoutedSlice], live: bool) -> list[TagPoint]:
        return self.group.feed(slices, live)

    def finish(self) -> list[TagTrack]:
        return self.group.finish()


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise EngineError("--engine ray needs Ray, an optional extra: pip install 'fg-rfid[ray]'") from None
    return ray


def check_reachable(address: str, timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """Checks that a Ray cluster's ``HOST:PORT`` (or ``ray://HOST:PORT``) accepts connections,
    so that an unreachable address fails at once (``ray.init`` would retry for a minute).

    Raises:
        EngineError: the address is malformed or nothing answers there.
    """
    if address == "auto":
        return
    where = address.split("://", 1)[-1]
    host, _, port = where.rpartition(":")
    if not host or not port.isdigit():
        raise EngineError(f"--ray-address {address!r} is not HOST:PORT (or ray://HOST:PORT, or auto)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise EngineError(f"cannot reach the Ray cluster at {address} ({reason}): start one with `ray start --head`, "
                          "or leave out --ray-address for a local Ray") from None


def _track_span(group_args: tuple[Any, ...], *blocks: list[RoutedSlice]) -> list[TagTrack]:
    """A Ray task: one tag's stay, from its birth to its retirement, replayed slice by slice
    through a group of its own (the slices its tracker would have been pushed in an actor)."""
    group = _group(group_args)
    for block in blocks:
        group.feed(block, False)
    return group.finish()


class _Span:
    """A live tag's slices so far, in Ray's object store block by block."""

    def __init__(self) -> None:
        self.blocks: list[Any] = []  # object refs, one per fed batch
        self.pending: list[RoutedSlice] = []  # this batch's slices, not yet put


class RayEngine:
    """The trackers on Ray.

    A live stream (``live``) goes to ``workers`` actors (one CPU each), each holding the
    trackers of its tags, fed in order. A recording goes to tasks, one per tag and stay: the
    driver puts each live tag's slices into the object store batch by batch (its own memory
    holds references, the store spills to disk) and submits the tag's task when it retires,
    ``workers`` at a time, so Ray spreads the stays over the cluster as cores free up, with no
    tag held to one worker.

    Uses the Ray this process is connected to, if any; else starts a local one (``workers``
    CPUs) or connects to ``address``, and shuts it down at :meth:`close`.

    Raises:
        EngineError: Ray is not installed, or the cluster cannot be reached.
    """

    name = "ray"

    def __init__(self, group_args: tuple[Any, ...], workers: int, address: str | None = None, live: bool = True):
        ray = self._ray = _import_ray()
        self.workers, self.live = workers, live
        self._started = False
        self._runtime_env = {"env_vars": worker_environment()}
        if address is not None:
            check_reachable(address)
        if not ray.is_initialized():
            try:
                ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False,
                         log_to_driver=False, configure_logging=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise EngineError(f"Ray did not start{'' if address is None else ' at ' + address}: {exc}") from None
            self._started = True
        self._args = ray.put(group_args)
        self._actors: list[Any] = []
        self._queued: list[list[Any]] = [[] for _ in range(workers)]
        self._spans: dict[str, _Span] = {}
        self._tasks: list[Any] = []  # running or queued
        self._done: list[Any] = []  # ended, not yet collected
        if live:
            actor = ray.remote(num_cpus=1)(_GroupActor)
            self._actors = [actor.options(runtime_env=self._runtime_env).remote(self._args) for _ in range(workers)]
        else:
            self._task = ray.remote(num_cpus=1)(_track_span).options(runtime_env=self._runtime_env)

    def _get(self, refs: list[Any]) -> list[Any]:
        try:
            return self._ray.get(refs)
        except self._ray.exceptions.RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, FgRfidError):
                raise cause from None
            raise
        except self._ray.exceptions.RayActorError as exc:
            raise EngineError(f"a tracker actor died: {exc}") from None

    def feed(self, slices: list[RoutedSlice], live: bool) -> list[TagPoint]:
        if not self.live:
            self._feed_spans(slices)
            return []
        points: list[TagPoint] = []
        sent = []
        for w, actor in enumerate(self._actors):
            share = [p for p in (s.part(w, self.workers) for s in slices) if p is not None]
            if not share:
                continue
            queued = self._queued[w]
            if len(queued) >= RAY_QUEUED_BATCHES:
                self._get([queued.pop(0)])
            ref = actor.feed.remote(share, live)
            queued.append(ref)
            sent.append(w)
        if live:
            for w in sent:
                answers, self._queued[w] = self._get(self._queued[w]), []
                for answer in answers:
                    points.extend(answer)
        return points

    def _feed_spans(self, slices: list[RoutedSlice]) -> None:
        """Each live tag's share of the batch into its span; retired tags' spans to tasks."""
        for piece in slices:
            for epc in piece.retired:
                self._submit(epc)
            for epc in piece.born:
                self._spans[epc] = _Span()
            for epc, span in self._spans.items():
                own = piece.reads.get(epc)
                if own is None and piece.calibration is None and epc not in piece.born:
                    continue
                span.pending.append(RoutedSlice(piece.start_ns, piece.calibration, {} if own is None else {epc: own},
                                                {epc: piece.born[epc]} if epc in piece.born else {}))
        for span in self._spans.values():
            self._put(span)

    def _put(self, span: _Span) -> None:
        if span.pending:
            span.blocks.append(self._ray.put(span.pending))
            span.pending = []

    def _submit(self, epc: str) -> None:
        """The retired tag's task; at most ``workers`` run at once (waits for one to end)."""
        span = self._spans.pop(epc)
        self._put(span)
        while len(self._tasks) >= self.workers:
            done, self._tasks = self._ray.wait(self._tasks, num_returns=1)
            self._done.extend(done)
        self._tasks.append(self._task.remote(self._args, *span.blocks))

    def finish(self) -> list[TagTrack]:
        tracks: list[TagTrack] = []
        if not self.live:
            for epc in list(self._spans):
                self._submit(epc)
            tasks, self._tasks, self._done = self._done + self._tasks, [], []
            for answer in self._get(tasks):
                tracks.extend(answer)
            return tracks
        for w in range(self.workers):
            self._get(self._queued[w])
            self._queued[w] = []
        for answer in self._get([actor.finish.remote() for actor in self._actors]):
            tracks.extend(answer)
        return tracks

    def close(self) -> None:
        for actor in self._actors:
            self._ray.kill(actor)
        self._actors = []
        if self._started:
            self._ray.shutdown()
            self._started = False


def make_engine(name: str, group_args: tuple[Any, ...], workers: int | None = None,
                ray_address: str | None = None, live: bool = True) -> InlineEngine | LocalEngine | RayEngine:
    """The engine ``name`` (``inline``, ``local`` or ``ray``) with ``workers`` workers
    (default: this machine's cores); ``live``: a stream whose positions are wanted as they
    come (Ray: actors; else tasks, see :class:`RayEngine`).

    Raises:
        EngineError: unknown engine, a bad worker count, ``ray_address`` without Ray, or the
            engine does not start.
    """
    if name not in LIBRARY_ENGINES:
        raise EngineError(f"unknown engine {name!r}: use {' or '.join(ENGINES)}")
    if ray_address is not None and name != "ray":
        raise EngineError("--ray-address names a Ray cluster: it goes with --engine ray")
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise EngineError(f"--workers must be at least 1, not {n}")
    if name == "inline":
        return InlineEngine(group_args)
    if name == "local":
        return LocalEngine(group_args, n)
    return RayEngine(group_args, n, ray_address, live)
