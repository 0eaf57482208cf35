"""Many independent runs on dask.distributed: a local cluster of process workers, or a scheduler.

Used by ``dsa-mj sweep`` (dsa_mj/sweep.py) and ``dsa-mj reproduce --seeds`` (experiments/reproduce.py).
This module knows nothing about experiments: it opens a client, runs a function over items with a
callback as each one ends, and turns SIGINT / SIGTERM into an exception the caller can act on.

* :func:`open_client` -- a ``LocalCluster`` of ``workers`` processes with one thread each (the runs
  are CPU-bound and hold numba/MuJoCo state per process), or a client of a running scheduler
  (``tcp://HOST:PORT``, started with ``dask scheduler`` / ``dask worker``). Each worker process
  imports the given modules when it starts (:class:`ImportModules`) and then serves many tasks, so
  MuJoCo, numba's compiled kernels (loaded from numba's cache at the first run) and the controller
  design cache are loaded once per worker, not once per task.
* :func:`run_tasks` -- submit, then call back in completion order; on an interruption it cancels
  what has not finished and re-raises.
* :func:`interruptible` -- SIGINT and SIGTERM raise :class:`Interrupted` (exit code 128 + signal).
"""

from __future__ import annotations

import importlib
import logging
import os
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any

import dask
from distributed import Client, LocalCluster, as_completed
from distributed.diagnostics.plugin import WorkerPlugin

#: seconds to wait for a scheduler and for its first worker
CONNECT_TIMEOUT_S = 30.0


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived; ``exit_code`` is 128 + the signal number (130, 143)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.exit_code = 128 + signum


class EngineError(RuntimeError):
    """The cluster could not be reached or has no workers (a one-line message for the user)."""


@contextmanager
def interruptible() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted` once; a second signal gets
    the default action (so a hung shutdown can still be stopped). A no-op outside the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum, frame):
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        raise Interrupted(signum)

    for s in previous:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def default_workers() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class ImportModules(WorkerPlugin):
    """Imports modules in each worker process as it starts."""

    def __init__(self, modules: tuple[str, ...]):
        self.modules = tuple(modules)

    def setup(self, worker) -> None:
        for m in self.modules:
            importlib.import_module(m)


@contextmanager
def open_client(workers: int | None = None, scheduler: str | None = None,
                preload: tuple[str, ...] = ()) -> Iterator[Client]:
    """A dask client: of a new local cluster of ``workers`` single-threaded processes (default: one
    per core), or of the scheduler at ``scheduler``; ``preload`` modules are imported in every
    worker. The local cluster is shut down when the block ends, however it ends."""
    cluster = None
    client = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
                client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as e:  # unreachable, no workers, bad address
                raise EngineError(f"scheduler {scheduler}: {type(e).__name__}: {e}".rstrip(": ")) from e
        else:
            n = workers or default_workers()
            if n < 1:
                raise EngineError(f"--workers must be >= 1, got {n}")
            cluster = _local_cluster(n)
            client = Client(cluster)
        if preload:
            client.register_plugin(ImportModules(preload), name="dsa-mj-preload")
        yield client
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _local_cluster(n: int) -> LocalCluster:
    """n single-threaded worker processes that ignore SIGINT: a Ctrl-C on the terminal reaches the
    whole process group, and the sweep (not each worker) decides what to do about it. The worker
    processes inherit SIG_IGN from this one while they are spawned."""
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        # no statistical profiler thread sampling the task every 10 ms in each worker (the nannies
        # hand this process's dask config to their workers); worker logs only if critical (a task's
        # error is in its row; heartbeats racing the shutdown are not news)
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                scheduler_kwargs={"dashboard_address": ":0"},  # HTTP server: a free port
                                silence_logs=logging.CRITICAL)
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)


def n_workers(client: Client) -> int:
    """How many workers the client's scheduler has now."""
    return len(client.scheduler_info(n_workers=-1)["workers"])


def run_tasks(client: Client, fn: Callable[..., Any], items: Iterable[Any], key: Callable[[Any], str],
              on_done: Callable[[Any, Any, str | None], None], *args: Any) -> None:
    """Run ``fn(item, *args)`` for every item on the cluster; ``on_done(item, result, error)`` as each
    ends, in completion order (``error``: a one-line message if the task itself could not run, e.g.
    its worker died; then ``result`` is None). ``key(item)``: the task's unique dask key.
    On an exception (an :class:`Interrupted` included) the unfinished tasks are cancelled."""
    items = list(items)
    futures = {client.submit(fn, item, *args, key=key(item), pure=False): item for item in items}
    try:
        for future in as_completed(futures):
            item = futures.pop(future)
            if future.status == "finished":
                on_done(item, future.result(), None)
            else:
                e = future.exception()
                on_done(item, None, f"{type(e).__name__}: {e}".splitlines()[0])
    finally:
        if futures:
            client.cancel(list(futures), force=True)
