"""Many independent runs on dask.distributed: a local cluster of process workers, or a scheduler.

Used by ``dsa-mj sweep`` (dsa_mj/sweep/run.py) and ``dsa-mj reproduce`` (dsa_mj/cli/reproduce.py).
This module knows nothing about experiments: it opens a client and runs a function over items with a
callback as each one ends. SIGINT and SIGTERM are the project's one mechanism (dsa_mj/runtime/interrupts.py:
inside ``dsa-mj`` they raise :class:`dsa_mj.runtime.interrupts.Interrupted` in the main thread); no signal
reaches a dask task, so a stop is passed to the workers as a request their runs poll.

* :func:`open_client` -- a ``LocalCluster`` of ``workers`` processes with one thread each (the runs
  are CPU-bound and hold numba/MuJoCo state per process), listening on the loopback only
  (:data:`LOCAL_CLUSTER_ON_LOOPBACK`), or a client of a running scheduler
  (``tcp://HOST:PORT``, started with ``dask scheduler`` / ``dask worker``: a one-line warning that
  its traffic is unauthenticated; or ``tls://HOST:PORT`` with the certificates of the dask config,
  :func:`scheduler_security`). Each worker process
  there at the start imports the given modules (:func:`import_modules`; one that joins later, at
  its first task) and then serves many tasks, so
  MuJoCo, numba's compiled kernels (loaded from numba's cache at the first run) and the controller
  design cache are loaded once per worker, not once per task. The local cluster's threads and worker
  processes block SIGINT and SIGTERM (:data:`WORKER_BLOCKED`): a Ctrl-C on the terminal reaches the
  whole process group, and only this process's main thread decides what it means; once it ends
  the command, the workers are stopped at once (:func:`stop_workers`).
* :func:`run_tasks` -- hand the items out as workers free up, call back as each ends; after SIGINT /
  SIGTERM no further task is handed out, the workers are asked to stop their runs
  (:func:`dsa_mj.runtime.interrupts.request_stop`) and the tasks handed out are waited for; a second
  signal cancels them.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import logging
import os
import signal
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from multiprocessing import resource_tracker
from typing import Any

import dask
from distributed import Client, LocalCluster, Security, as_completed, wait
from distributed.utils import silence_logging_cmgr

from dsa_mj.runtime.interrupts import (
    interrupt_requested,
    interruption,
    request_stop,
    requested_signal,
    shielded,
)
from dsa_mj.runtime.servers import LOOPBACK

#: seconds to wait for a scheduler and for its first worker
CONNECT_TIMEOUT_S = 30.0
#: seconds a local worker process gets to end by itself once the command is interrupted
STOP_GRACE_S = 0.4
#: the signals the local cluster's threads, and so its worker processes, block (a blocked signal
#: stays blocked in the threads a thread starts and across fork and exec): a Ctrl-C on the terminal,
#: or a SIGTERM to the whole process group (``timeout``, a batch scheduler), reaches only this
#: process's main thread, which stops the workers' runs by request (:func:`run_tasks`); killed
#: instead, a worker's tasks would be handed to the worker its nanny starts in its place and run
#: there to the end. The cluster is always closed (its nannies kill a worker that does not end by
#: itself, SIGKILL); a worker whose parent dies ends too (dask: it watches a pipe from it)
WORKER_BLOCKED = frozenset({signal.SIGINT, signal.SIGTERM})
#: the local cluster listens on this machine only (every server does: dsa_mj/runtime/servers.py):
#: anyone who reaches a dask scheduler or worker runs code in it (no credentials on tcp://).
#: Scheduler, nannies and workers bind their comm ports to the loopback; no dashboard, for the
#: scheduler nor the workers (nothing of the project reads one); the scheduler's HTTP server, which
#: dask starts in any case (health and metrics routes), on a free loopback port
LOCAL_CLUSTER_ON_LOOPBACK: dict[str, Any] = {
    "host": LOOPBACK, "protocol": "tcp://", "dashboard_address": None, "worker_dashboard_address": None,
    "scheduler_kwargs": {"dashboard_address": f"{LOOPBACK}:0"}}


#: the schemes of a scheduler address whose traffic dask encrypts and authenticates (TLS certificates)
SECURE_SCHEMES = ("tls", "wss")
#: said (one line, stderr) when the scheduler is reached over plain tcp://
UNAUTHENTICATED = ("the scheduler's traffic is unauthenticated and unencrypted (tcp://): anyone who can "
                   "reach the scheduler or its workers runs code in them; use tls:// (README.md)")


class EngineError(RuntimeError):
    """The cluster could not be reached or has no workers (a one-line message for the user)."""


def scheduler_security(address: str) -> Security | None:
    """The credentials to reach the scheduler at ``address``: for tls:// (or wss://) the certificates
    of the dask config (``distributed.comm.tls.ca-file``, ``.client.cert``, ``.client.key``: e.g.
    DASK_DISTRIBUTED__COMM__TLS__CA_FILE, ..._CLIENT__CERT, ..._CLIENT__KEY); None for plain tcp://
    (or no scheme). EngineError (one line) for tls:// without a CA file and a client certificate."""
    scheme = address.split("://", 1)[0].lower() if "://" in address else "tcp"
    if scheme not in SECURE_SCHEMES:
        return None
    security = Security()  # the dask config's distributed.comm.tls.*, environment variables included
    if not (security.tls_ca_file and security.tls_client_cert):
        raise EngineError(f"scheduler {address}: {scheme}:// needs certificates: set "
                          "DASK_DISTRIBUTED__COMM__TLS__CA_FILE and "
                          "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT (and __CLIENT__KEY unless the "
                          "certificate file holds the key), or distributed.comm.tls in the dask config")
    return security


def default_workers() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def import_modules(modules: tuple[str, ...]) -> None:
    """Import the modules (in a worker process: ``client.run``)."""
    for m in modules:
        importlib.import_module(m)


def stop_workers(cluster: LocalCluster, grace_s: float = STOP_GRACE_S) -> None:
    """End the local cluster's worker processes now: each gets ``grace_s`` to end by itself, then it
    is killed. For a command that is interrupted: a worker busy importing (seconds, at the start)
    would otherwise be given 4 s by its nanny before that."""
    nannies = list(cluster.workers.values())

    async def close_all() -> None:  # (a nanny waits 0.8 of its timeout, then kills)
        await asyncio.gather(*(nanny.close(timeout=grace_s / 0.8) for nanny in nannies))

    cluster.sync(close_all)


@contextmanager
def open_client(workers: int | None = None, scheduler: str | None = None,
                preload: tuple[str, ...] = ()) -> Iterator[Client]:
    """A dask client: of a new local cluster of ``workers`` single-threaded processes (default: one
    per core), or of the scheduler at ``scheduler``; ``preload`` modules are imported in every
    worker. The local cluster is shut down when the block ends, however it ends, in a
    :func:`dsa_mj.runtime.interrupts.shielded` block (a signal then waits for it); after SIGINT / SIGTERM
    its workers are stopped at once (:func:`stop_workers`). Its scheduler's and nannies' logs (in
    this process) are shown only if critical, also while it shuts down: a task's error is in its
    row, and connections that its stopped workers drop are not news."""
    cluster = None
    client = None
    stopping = False
    with contextlib.ExitStack() as quiet:
        try:
            if scheduler:
                security = scheduler_security(scheduler)
                if security is None:
                    print(f"dsa-mj: warning: {UNAUTHENTICATED}", file=sys.stderr, flush=True)
                try:
                    client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, security=security)
                    client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
                except (OSError, TimeoutError, ValueError) as e:  # unreachable, no workers, bad address
                    raise EngineError(f"scheduler {scheduler}: {type(e).__name__}: {e}".rstrip(": ")) from e
            else:
                n = workers or default_workers()
                if n < 1:
                    raise EngineError(f"--workers must be >= 1, got {n}")
                quiet.enter_context(silence_logging_cmgr(logging.CRITICAL))
                cluster = _local_cluster(n)
                client = Client(cluster)
            if preload:  # (a plugin's broadcast logs a traceback if a worker is stopped meanwhile)
                client.run(import_modules, tuple(preload))
            yield client
        except KeyboardInterrupt:  # SIGINT / SIGTERM: the workers have nothing left to finish
            stopping = True
            raise
        finally:
            with shielded():
                if cluster is not None and (stopping or interrupt_requested()):
                    stop_workers(cluster)
                if client is not None:
                    client.close()
                if cluster is not None:
                    cluster.close()


def _local_cluster(n: int) -> LocalCluster:
    """n single-threaded worker processes that block SIGINT and SIGTERM (:data:`WORKER_BLOCKED`).

    The cluster is built in a thread of its own that blocks them: the threads dask starts from it
    (the IO loop, those that spawn the worker processes) block them too, and so do the worker
    processes. The main thread meanwhile waits for it with every signal open, so SIGINT / SIGTERM
    during the start (seconds) raise at once: the cluster is then shut down as soon as it is up (a
    further signal leaves that to the end of this process; the workers end with it).

    (Before, SIGINT was ignored in the whole process while the cluster started, for the worker
    processes to inherit SIG_IGN: a Ctrl-C in the first seconds of a sweep was lost.)"""
    built: dict[str, Any] = {}
    ready = threading.Event()  # (an interrupted Thread.join would mark the thread finished: 3.11)

    def build() -> None:
        # multiprocessing's resource tracker, started by the first spawn, unblocks SIGINT and SIGTERM
        # in the spawning thread once it is up (bpo-33613): started first, it leaves the mask alone
        resource_tracker.ensure_running()
        signal.pthread_sigmask(signal.SIG_BLOCK, WORKER_BLOCKED)  # this thread only, and what it starts
        try:
            # no statistical profiler thread sampling the task every 10 ms in each worker (the nannies
            # hand this process's dask config to their workers); worker logs only if critical (a
            # task's error is in its row; heartbeats racing the shutdown are not news)
            with dask.config.set({"distributed.worker.profile.enabled": False}):
                built["cluster"] = LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, silence_logs=logging.CRITICAL,
                    **LOCAL_CLUSTER_ON_LOOPBACK)
        except BaseException as e:  # raised in the caller's thread
            built["error"] = e
        finally:
            ready.set()

    threading.Thread(target=build, name="dsa-mj local cluster start", daemon=True).start()
    try:
        ready.wait()  # SIGINT / SIGTERM raise here (dsa_mj/runtime/interrupts.py)
    except KeyboardInterrupt:
        ready.wait()
        if "cluster" in built:
            stop_workers(built["cluster"])
            built["cluster"].close()
        raise
    if "error" in built:
        raise built["error"]
    return built["cluster"]


def n_workers(client: Client) -> int:
    """How many workers the client's scheduler has now."""
    return len(client.scheduler_info(n_workers=-1)["workers"])


def run_tasks(client: Client, fn: Callable[..., Any], items: Iterable[Any], key: Callable[[Any], str],
              on_done: Callable[[Any, Any, str | None], None], *args: Any,
              slots: int | None = None, ahead: int = 0,
              on_stop: Callable[[int, int, int], None] | None = None) -> int | None:
    """Run ``fn(item, *args)`` for every item on the cluster; return None, or the signal that stopped
    them. ``on_done(item, result, error)`` as each ends, in completion order (``error``: a one-line
    message if the task itself could not run, e.g. its worker died; then ``result`` is None), in a
    :func:`dsa_mj.runtime.interrupts.shielded` block (what it stores is not cut short). ``key(item)``: the
    task's unique dask key.

    Items are handed out one per free worker (``slots`` at a time; default: the worker threads the
    scheduler has, asked again as tasks end), and ``ahead`` more per slot to wait on the workers
    (each saves the round trip to this process between two tasks: ~20 ms on a loaded machine). So
    after SIGINT / SIGTERM (an :class:`dsa_mj.runtime.interrupts.Interrupted`, or any KeyboardInterrupt, in
    this thread) no further task is handed out: ``on_stop(signum, handed out, not handed out)`` is
    called, every worker is asked to stop its run (``client.run(request_stop, signum)``: no signal
    reaches a dask task; its run polls the request, and a task waiting on it finds the request
    before it starts), the tasks handed out are waited for (``on_done`` for each: what a stopped run
    returns is ``fn``'s business) and the request is withdrawn (a scheduler's workers serve later
    clients). A second signal meanwhile cancels them and raises."""
    queue = deque(items)
    pending: dict[Any, Any] = {}  # future -> item

    def finish(future) -> None:
        item = pending[future]  # popped once on_done returns: an interrupt before that leaves it pending
        if future.status == "finished":
            result, error = future.result(), None
        else:
            e = future.exception()
            result, error = None, f"{type(e).__name__}: {e}".splitlines()[0]
        with shielded():
            on_done(item, result, error)
            del pending[future]

    signum: int | None = None
    try:
        while (queue or pending) and requested_signal() is None:
            if queue:  # as many as there are free worker threads (a scheduler's may come and go)
                free = (slots or max(1, sum(client.nthreads().values()))) * (1 + ahead) - len(pending)
                for _ in range(min(free, len(queue))):
                    with shielded():  # an item is in the queue or pending, never lost between them
                        pending[client.submit(fn, queue[0], *args, key=key(queue[0]), pure=False)] = queue[0]
                        queue.popleft()
            if not pending:
                break
            finished, _ = wait(list(pending), return_when="FIRST_COMPLETED")
            for future in finished:
                finish(future)
    except KeyboardInterrupt as e:
        signum = interruption(e)
    signum = signum or requested_signal()
    if signum is None:
        return None
    if on_stop is not None:
        on_stop(signum, len(pending), len(queue))
    try:
        if pending:
            client.run(request_stop, signum, on_error="ignore")  # in each worker: its run stops
            for future in as_completed(list(pending)):
                finish(future)
    except KeyboardInterrupt:  # a second signal: stop now
        client.cancel(list(pending), force=True)
        raise
    finally:
        client.run(request_stop, None, on_error="ignore")
    return signum
