"""What a 20 kHz loop asks of the operating system: the C library's socket and clock calls for
numba kernels, and real-time scheduling (SCHED_FIFO, mlockall, a CPU of its own) when permitted.

Kernel calls (numba intrinsics calling the C symbols, hw/ccall.py; no interpreter in between; a
pointer argument is a numpy array, e.g. ``n = c_recv(fd, buf, len(buf), MSG_DONTWAIT)``):

* :data:`c_recv` / :data:`c_send`: ``recv(2)`` / ``send(2)`` on a connected socket; -1 on error
  (``EAGAIN`` with :data:`MSG_DONTWAIT`: nothing queued, poll again);
* :data:`c_recvfrom` / :data:`c_sendto`: the same on an unconnected socket, with the peer's address;
  :data:`c_poll`: ``poll(2)``, a blocking wait with a timeout;
* :func:`monotonic_ns`: CLOCK_MONOTONIC in ns, from a jitted kernel (an int64[2] scratch array).

They are called by symbol name (hw/ccall.py), so a kernel that calls them is cached like any other.

:func:`request_realtime` asks for SCHED_FIFO, mlockall and (optionally) a CPU; what it got is a
:class:`Scheduling` (``as_dict()`` for result.json, ``note()``: one line when something was refused).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import fcntl
import os
from collections.abc import Iterator
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit, types

from hw.ccall import PTR, c_function

_libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)

#: recv(2) / send(2) on a connected socket: fd, buf, len, flags
c_recv = c_function("recv", types.intp, types.int32, PTR, types.uintp, types.int32)
c_send = c_function("send", types.intp, types.int32, PTR, types.uintp, types.int32)
#: recvfrom(2) / sendto(2) on an unconnected socket (a target serving whoever sends): the peer's address
#: in a sockaddr buffer (uint8[SOCKADDR_BYTES]) and its length (a uint32[1] array for recvfrom)
c_recvfrom = c_function("recvfrom", types.intp, types.int32, PTR, types.uintp, types.int32, PTR, PTR)
c_sendto = c_function("sendto", types.intp, types.int32, PTR, types.uintp, types.int32, PTR, types.uint32)
#: poll(2) on an int32[2] array (fd, events | revents << 16): a kernel's blocking wait, in ms
c_poll = c_function("poll", types.int32, PTR, types.uint64, types.int32)
POLLIN = 0x1
SOCKADDR_BYTES = 128  #: sizeof(struct sockaddr_storage)
_c_clock_gettime = c_function("clock_gettime", types.int32, types.int32, PTR)

#: ioctl(2) with one pointer argument (fd, request, buf)
c_ioctl = c_function("ioctl", types.int32, types.int32, types.uint64, PTR)
#: ioctl request (Linux, 64-bit): the kernel's receive time of the datagram last read, a CLOCK_REALTIME
#: timespec; the first call on a socket turns the stamping on (and fails: no datagram stamped yet)
SIOCGSTAMPNS = 0x8907
CLOCK_REALTIME = 0  #: clock_gettime clock id (Linux)

MSG_DONTWAIT = 0x40  #: recv/send flag (Linux): do not block
CLOCK_MONOTONIC = 1  #: clock_gettime clock id (Linux); the same clock as time.monotonic_ns / perf_counter_ns
RT_PRIORITY = 50  #: SCHED_FIFO priority asked for (1..99): below the kernel's own IRQ threads
_MCL_CURRENT, _MCL_FUTURE = 1, 2


@njit(nogil=True, cache=True)
def monotonic_ns(ts):
    """CLOCK_MONOTONIC now, ns. ``ts``: an int64[2] scratch array (timespec)."""
    _c_clock_gettime(CLOCK_MONOTONIC, ts)
    return ts[0] * 1_000_000_000 + ts[1]


@njit(nogil=True, cache=True)
def arrival_ns(fd, ts, now):
    """When the datagram last read on ``fd`` arrived (CLOCK_MONOTONIC, ns), from the receive time the
    kernel stamped it with (SIOCGSTAMPNS, CLOCK_REALTIME, moved onto the monotonic clock), at most
    ``now``; ``now`` if the socket does not stamp (:func:`enable_rx_stamps`). ``ts``: int64[2] scratch."""
    if c_ioctl(fd, SIOCGSTAMPNS, ts) != 0:
        return now
    stamp = ts[0] * 1_000_000_000 + ts[1]
    _c_clock_gettime(CLOCK_REALTIME, ts)
    real = ts[0] * 1_000_000_000 + ts[1]
    return min(stamp - real + monotonic_ns(ts), now)


def enable_rx_stamps(sock) -> bool:
    """Have the kernel stamp each datagram ``sock`` receives with its arrival time (read back with
    :func:`arrival_ns`); False where it cannot."""
    try:
        fcntl.ioctl(sock.fileno(), SIOCGSTAMPNS, bytes(16))
    except OSError as e:
        return e.errno == errno.ENOENT  # on, nothing received yet
    return True


def timespec() -> np.ndarray:
    """A scratch array for :func:`monotonic_ns`."""
    return np.zeros(2, dtype=np.int64)


@dataclass(frozen=True)
class Scheduling:
    """What the OS granted a real-time loop: each field "ok ...", "not permitted (...)", "withheld (...)"
    (not asked for, because it would hurt: see :func:`rt_throttling`) or "not asked"."""

    sched_fifo: str
    mlockall: str
    cpu: str

    def as_dict(self) -> dict[str, str]:
        return asdict(self)

    def refused(self) -> list[str]:
        """The requests that were refused."""
        return [name for name, v in asdict(self).items() if v.startswith(("not permitted", "withheld"))]

    def note(self) -> str:
        """One line for the terminal when a request was refused ("" when all were granted)."""
        bad = self.refused()
        if not bad:
            return ""
        details = "; ".join(f"{name}: {getattr(self, name)}" for name in bad)
        return (f"note: real-time scheduling partly refused ({details}); the loop runs, with more "
                f"latency jitter (`dsa-mj rig check-host` tells what this host offers)")


#: where the kernel's RT throttling is set: a SCHED_FIFO task may run this many us of every period
RT_RUNTIME_PATH = "/proc/sys/kernel/sched_rt_runtime_us"
RT_PERIOD_PATH = "/proc/sys/kernel/sched_rt_period_us"


def rt_throttling() -> tuple[int, int] | None:
    """(runtime, period) in us of the kernel's RT throttling, None when it is off (runtime -1) or unknown.

    With it on (the default: 950000 of 1000000), a SCHED_FIFO loop that never sleeps -- every
    busy-polling 20 kHz loop -- is stopped for period - runtime (50 ms) once a period: a certain trip.
    """
    try:
        with open(RT_RUNTIME_PATH) as f:
            runtime = int(f.read())
        with open(RT_PERIOD_PATH) as f:
            period = int(f.read())
    except (OSError, ValueError):
        return None
    return None if runtime < 0 else (runtime, period)


def _fifo(pid: int, busy_poll: bool) -> str:
    throttling = rt_throttling() if busy_poll else None
    if throttling is not None:
        runtime, period = throttling
        return (f"withheld (RT throttling: kernel.sched_rt_runtime_us = {runtime} of {period} would stop a "
                f"busy-polling SCHED_FIFO loop for {(period - runtime) / 1e3:g} ms every "
                f"{period / 1e3:g} ms; "
                f"set it to -1 to allow SCHED_FIFO)")
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
        return f"ok (priority {RT_PRIORITY})"
    except OSError as e:
        return f"not permitted ({e.strerror or e})"


def _mlockall() -> str:
    if _libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
        return "ok"
    return f"not permitted ({os.strerror(ctypes.get_errno())})"


def _cpu(pid: int, cpu: int | None) -> str:
    if cpu is None:
        return "not asked"
    try:
        os.sched_setaffinity(pid, {cpu})
        return f"ok (cpu {cpu})"
    except OSError as e:
        return f"not permitted ({e.strerror or e})"


def pin_cpu(cpu: int) -> str:
    """The calling thread on CPU ``cpu`` only (no real-time scheduling): "ok (cpu N)" or why not."""
    return _cpu(0, cpu)


@contextlib.contextmanager
def cpu_kept_free(cpu: int | None) -> Iterator[None]:
    """Within the block, every thread of this process off CPU ``cpu`` (where it has another CPU it
    may run on), and threads started in the block too (they inherit the starter's CPUs): the CPU a
    busy-polling loop is then pinned to (:func:`pin_cpu`) is its own, as an isolated core is on a
    rig host, and the interpreter's other threads (the main thread's polling, a recorder's) run
    beside the other busy loop, not in its way. The threads' CPUs come back at the end (those
    started in the block, with the narrowed set, get the starter's; a thread that set its own CPUs
    meanwhile keeps them). ``cpu`` None: nothing changes."""
    saved: dict[int, tuple[set[int], set[int]]] = {}  # tid: (its CPUs before, what it was given)
    original = os.sched_getaffinity(0)
    if cpu is not None:
        for tid in _thread_ids():
            try:
                allowed = os.sched_getaffinity(tid)
                if cpu in allowed and len(allowed) > 1:
                    os.sched_setaffinity(tid, allowed - {cpu})
                    saved[tid] = (allowed, allowed - {cpu})
            except OSError:  # the thread ended, or not permitted: it stays where it is
                continue
    try:
        yield
    finally:
        if cpu is not None:
            _give_back(saved, original, original - {cpu})


def _give_back(saved: dict[int, tuple[set[int], set[int]]], original: set[int], narrowed: set[int]) -> None:
    """The threads cpu_kept_free moved get their CPUs back unless they chose others meanwhile; those
    started in its block with the narrowed set get the starter's original set."""
    for tid in _thread_ids():
        try:
            now = os.sched_getaffinity(tid)
            if tid in saved:
                before, given = saved[tid]
                if now == given:
                    os.sched_setaffinity(tid, before)
            elif now == narrowed and len(original) > len(narrowed):
                os.sched_setaffinity(tid, original)
        except OSError:
            continue


def _thread_ids() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: the calling thread alone
        return [0]


def request_realtime(pid: int = 0, *, cpu: int | None = None, lock_memory: bool = True,
                     busy_poll: bool = True) -> Scheduling:
    """Ask for SCHED_FIFO (priority :data:`RT_PRIORITY`; withheld while RT throttling is on, which would
    pause a busy-polling loop), mlockall (this process only, pid 0) and the CPU ``cpu`` for process
    ``pid`` (0: this one); never raises for a refusal. ``busy_poll`` False: ask for SCHED_FIFO whatever
    the throttling (a loop that sleeps, or a probe of the permission)."""
    return Scheduling(sched_fifo=_fifo(pid, busy_poll),
                      mlockall=_mlockall() if (lock_memory and pid == 0) else "not asked",
                      cpu=_cpu(pid, cpu))


def lock_memory() -> str:
    """mlockall for this process now: "ok" or "not permitted (...)". It faults every page in (0.1 to
    0.4 s in an interpreter with numba and the design loaded), so a loop asks for it before its
    rig is reset (hw/rigloop.py), not between y[0] and u[0]."""
    return _mlockall()


def release_realtime(pid: int = 0) -> None:
    """Back to SCHED_OTHER (after the loop: the rest of the command must not starve the machine)."""
    try:
        os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass
