"""``dsa-mj rig check-host``: can this host keep a 20 kHz loop? What the OS offers, a loopback round
trip test (hw/pingpong.py, the floor), and a one-line verdict.

Each host fact is a :class:`Finding`: what was read (``value``), what it means for a 20 kHz loop
(``meaning``) and whether it helps one (``ok``: True, False, or None when it cannot be told). The
facts come from /sys, /proc and ``uname -v`` (:class:`HostRoots` holds the roots, so tests read a fake
tree); an entry that is missing or unreadable reads as "unknown", never an exception.

The verdict (:func:`verdict`) compares the round trip with thresholds declared once, below, with
their reasons. The exit code is 0 whenever the test ran (the verdict is the output), 2 for bad input
(one line), 1 when the round-trip test itself could not run.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import json
import math
import os
import re
import resource
import sys
import textwrap
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from dsa_mj.cli.options import Option

DEFAULT_SECONDS = 10.0  #: the round-trip test's length, s (200 000 ticks at 20 kHz: p99.9 from 200 late ones)
MAX_SECONDS = 600.0  #: the longest test, s (its arrays: 24 bytes per tick, 290 MB at 20 kHz)

# ---- the verdict's thresholds (each once, with its reason) -------------------------------------------
#: at the command deadline (hw.protocol.DEADLINE_FRACTION Ts = 25 us at 20 kHz, the emulator's
#: default), at least this fraction of round trips on time for "ready": one late command in 10^4
#: ticks (two a second at 20 kHz) is a miss the controller rides through (the target holds the last
#: command), well below what the supervisor trips on; and no round trip longer than
#: :func:`ready_max_stall_s`
READY_ON_TIME = 0.9999
#: a wallclock study (``dsa-mj rig emulate --mode wallclock --deadline-us D``) measures what misses
#: do; it needs most commands in time at a deadline just inside the tick: this fraction of the tick
#: (45 us at 20 kHz, leaving the emulator 5 us of its 50 us tick for its own step)...
STUDY_DEADLINE_FRACTION = 0.9
#: ... with at least this fraction on time (one late command in 1000 ticks)
STUDY_ON_TIME = 0.999


def ready_max_stall_s(fs_hz: float) -> float:
    """The longest round trip "ready" allows, s: the supervisor tolerates hw.safety.MAX_MISSED_RUN
    consecutive missed commands (250 us at 20 kHz) and trips at the next, so one longer stall would
    stop a run."""
    from hw.safety import MAX_MISSED_RUN

    return MAX_MISSED_RUN / fs_hz


def deadlines_s(fs_hz: float) -> tuple[float, float]:
    """(the command deadline, the wallclock studies' deadline) at ``fs_hz``, s: 25 us and 45 us at 20 kHz."""
    from hw.protocol import DEADLINE_FRACTION

    return DEADLINE_FRACTION / fs_hz, STUDY_DEADLINE_FRACTION / fs_hz


# ---- the host's facts ------------------------------------------------------------------------------
@dataclass(frozen=True)
class HostRoots:
    """Where the host's facts are read (tests point these at a fake tree)."""

    sys: Path = Path("/sys")
    proc: Path = Path("/proc")


@dataclass(frozen=True)
class Finding:
    """One fact about the host: its name, what was read, what it means for a 20 kHz loop, and
    whether it helps one (None: cannot tell)."""

    name: str
    value: str
    meaning: str
    ok: bool | None

    def lines(self, width: int = 100) -> str:
        """``[ok] name  value`` and the meaning below it, wrapped to ``width``."""
        mark = {True: "ok", False: "poor", None: "?"}[self.ok]
        head = f"  [{mark:<4}] {self.name:<22} {self.value}"
        return head + "\n" + textwrap.fill(self.meaning, width, initial_indent=" " * 11,
                                           subsequent_indent=" " * 11)


UNKNOWN = "unknown"


def read_text(path: Path) -> str | None:
    """The stripped text of a /sys or /proc entry, or None when it is missing or unreadable."""
    try:
        return path.read_text(errors="replace").strip()
    except (OSError, ValueError):
        return None


def _human_ns(ns: int) -> str:
    if ns >= 1_000_000:
        return f"{ns / 1e6:g} ms"
    if ns >= 1_000:
        return f"{ns / 1e3:g} us"
    return f"{ns} ns"


def realtime_kernel(roots: HostRoots, uname_version: str | None) -> Finding:
    """PREEMPT_RT: /sys/kernel/realtime ("1") or "PREEMPT_RT" in ``uname -v``."""
    flag = read_text(roots.sys / "kernel" / "realtime")
    version = uname_version or ""
    model = next((m for m in ("PREEMPT_RT", "PREEMPT_DYNAMIC", "PREEMPT") if m in version.split()), None)
    if flag == "1" or model == "PREEMPT_RT":
        return Finding("real-time kernel", f"yes (PREEMPT_RT; {version or 'uname unknown'})",
                       "the kernel itself can be preempted: a loop at SCHED_FIFO waits for no kernel "
                       "section (worst-case latencies of tens of us)", True)
    if flag is None and not version:
        return Finding("real-time kernel", UNKNOWN, "no /sys/kernel/realtime and no uname -v: cannot tell",
                       None)
    what = (f"no ({model or 'not preemptible'}; {version})" if version
            else "no (/sys/kernel/realtime is not 1)")
    return Finding("real-time kernel", what,
                   "without PREEMPT_RT a kernel section (an interrupt, a lock) can hold off the loop for "
                   "hundreds of us to ms: many 50 us ticks", False)


def _cmdline_param(cmdline: str, name: str) -> str | None:
    m = re.search(rf"(?:^|\s){re.escape(name)}=(\S+)", cmdline)
    return m.group(1) if m else None


def isolated_cores(roots: HostRoots) -> Finding:
    """/sys/devices/system/cpu/isolated and isolcpus= / nohz_full= on /proc/cmdline."""
    isolated = read_text(roots.sys / "devices" / "system" / "cpu" / "isolated")
    cmdline = read_text(roots.proc / "cmdline")
    params = {} if cmdline is None else {n: _cmdline_param(cmdline, n) for n in ("isolcpus", "nohz_full")}
    given = ", ".join(f"{n}={v}" for n, v in params.items() if v)
    if isolated is None and cmdline is None:
        return Finding("isolated cores", UNKNOWN, "no /sys/devices/system/cpu/isolated, no /proc/cmdline: "
                       "cannot tell", None)
    if isolated or given:
        value = f"cpus {isolated}" if isolated else "none in sysfs"
        value += f" ({given})" if given else ""
        return Finding("isolated cores", value,
                       "a core the scheduler gives no other task (and with nohz_full no timer tick): pin "
                       "the loop there", True)
    return Finding("isolated cores", "none",
                   "every core runs other tasks and the timer tick: the loop shares its core (isolcpus= "
                   "and nohz_full= on the kernel command line give it one of its own)", False)


def cpus(count: int | None, usable: int | None) -> Finding:
    """The number of CPUs, and how many this process may use."""
    if count is None:
        return Finding("CPUs", UNKNOWN, "cannot tell how many CPUs there are", None)
    value = f"{count}" + (f" ({usable} usable here)" if usable is not None and usable != count else "")
    n = usable if usable is not None else count
    if n >= 2:
        return Finding("CPUs", value, "enough for the loop on a core of its own and the rest of the "
                       "command (recording, viewer) on the others; the round trip below pins its two "
                       "ends to two CPUs", True)
    return Finding("CPUs", value, "one CPU: the loop shares it with everything else (and the round trip "
                   "below runs unpinned, without SCHED_FIFO); a 20 kHz host needs at least two", False)


@dataclass(frozen=True)
class SchedulingProbe:
    """What this process may ask for: SCHED_FIFO, mlockall (each "ok ..." or "not permitted (...)"),
    and the limits that decide it."""

    sched_fifo: str
    mlockall: str
    rtprio_limit: str
    memlock_limit: str


def _limit(which: int) -> str:
    try:
        soft, _hard = resource.getrlimit(which)
    except (OSError, ValueError):
        return UNKNOWN
    return "unlimited" if soft == resource.RLIM_INFINITY else str(soft)


def probe_scheduling() -> SchedulingProbe:
    """Try SCHED_FIFO and mlockall for this thread / process, and release both at once."""
    from hw.realtime import release_realtime, request_realtime

    try:
        got = request_realtime(busy_poll=False)  # the permission itself, whatever the throttling
    finally:
        release_realtime()
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        libc.munlockall()
    return SchedulingProbe(got.sched_fifo, got.mlockall, _limit(resource.RLIMIT_RTPRIO),
                           _limit(resource.RLIMIT_MEMLOCK))


def scheduling(probe: SchedulingProbe | None) -> Finding:
    if probe is None:
        return Finding("scheduling permission", UNKNOWN, "not tried", None)
    value = (f"SCHED_FIFO {probe.sched_fifo}; mlockall {probe.mlockall} "
             f"(RLIMIT_RTPRIO {probe.rtprio_limit}, RLIMIT_MEMLOCK {probe.memlock_limit})")
    fifo_ok, lock_ok = probe.sched_fifo.startswith("ok"), probe.mlockall.startswith("ok")
    if fifo_ok and lock_ok:
        return Finding("scheduling permission", value, "the loop can run at real-time priority, ahead of "
                       "every normal task, with its memory locked (no page faults mid-tick)", True)
    return Finding("scheduling permission", value,
                   "refused: the loop runs as a normal task, preempted at the scheduler's will; give the "
                   "user 'rtprio 99' and 'memlock unlimited' in /etc/security/limits.conf (or the program "
                   "CAP_SYS_NICE and CAP_IPC_LOCK)", False)


def rt_budget_us(roots: HostRoots) -> tuple[int, int] | None:
    """(sched_rt_runtime_us, sched_rt_period_us) from /proc/sys/kernel (runtime -1: no throttling),
    or None when they cannot be read."""
    runtime = read_text(roots.proc / "sys" / "kernel" / "sched_rt_runtime_us")
    period = read_text(roots.proc / "sys" / "kernel" / "sched_rt_period_us")
    try:
        return int(runtime or ""), int(period or "")
    except ValueError:
        return None


def rt_pause_s(roots: HostRoots) -> float | None:
    """How long RT throttling stops a real-time loop that never sleeps, once per period, s (0: off;
    None: cannot tell)."""
    budget = rt_budget_us(roots)
    if budget is None:
        return None
    run_us, per_us = budget
    return 0.0 if run_us < 0 or run_us >= per_us else (per_us - run_us) * 1e-6


def rt_throttling(roots: HostRoots) -> Finding:
    """/proc/sys/kernel/sched_rt_runtime_us of sched_rt_period_us (-1: off)."""
    budget = rt_budget_us(roots)
    if budget is None:
        return Finding("RT throttling", UNKNOWN, "no /proc/sys/kernel/sched_rt_runtime_us: cannot tell", None)
    run_us, per_us = budget
    if run_us < 0 or run_us >= per_us:
        return Finding("RT throttling", "off", "a real-time loop may keep its core for as long as it runs",
                       True)
    gap_ms = (per_us - run_us) / 1e3
    return Finding("RT throttling", f"on: {run_us / 1e3:g} ms of every {per_us / 1e3:g} ms",
                   f"a busy-polling SCHED_FIFO loop (this project's) may be stopped for {gap_ms:g} ms in "
                   f"every {per_us / 1e3:g} ms: {round(gap_ms * 20):d} ticks at 20 kHz (off: "
                   "sysctl kernel.sched_rt_runtime_us=-1, on a lab host with an isolated core)", False)


def governor(roots: HostRoots) -> Finding:
    """/sys/devices/system/cpu/cpu*/cpufreq/scaling_governor (absent on most VMs)."""
    base = roots.sys / "devices" / "system" / "cpu"
    try:
        files = sorted(base.glob("cpu[0-9]*/cpufreq/scaling_governor"))
    except OSError:
        files = []
    found = Counter(v for v in (read_text(f) for f in files) if v)
    if not found:
        return Finding("CPU frequency governor", UNKNOWN,
                       "no cpufreq (a VM, or the firmware sets the clock): cannot tell", None)
    value = ", ".join(f"{g} ({n} CPU{'s' if n > 1 else ''})" for g, n in sorted(found.items()))
    if set(found) == {"performance"}:
        return Finding("CPU frequency governor", value, "the clock stays at its top: every tick costs the "
                       "same", True)
    return Finding("CPU frequency governor", value,
                   "the clock follows the load: a tick after an idle spell runs slow, and changing the "
                   "frequency stalls the core (cpupower frequency-set -g performance)", False)


def timer_slack(roots: HostRoots) -> Finding:
    """/proc/self/timerslack_ns."""
    text = read_text(roots.proc / "self" / "timerslack_ns")
    try:
        ns = int(text or "")
    except ValueError:
        return Finding("timer slack", UNKNOWN, "no /proc/self/timerslack_ns: cannot tell", None)
    if ns <= 1_000:
        return Finding("timer slack", _human_ns(ns), "a sleeping wait wakes on time", True)
    return Finding("timer slack", _human_ns(ns),
                   f"a sleeping wait (sleep, poll with a timeout) may wake up to {_human_ns(ns)} late "
                   f"({ns / 50_000:.0%} of a 50 us tick at 20 kHz); this project's loops busy-wait, and "
                   "SCHED_FIFO threads get no slack", None)


@dataclass(frozen=True)
class HostReport:
    """Every finding, in the order printed."""

    findings: tuple[Finding, ...]

    def as_dict(self) -> dict:
        return {f.name: {"value": f.value, "meaning": f.meaning, "ok": f.ok} for f in self.findings}


def read_host(roots: HostRoots = HostRoots(), *, uname_version: str | None = None,
              cpu_count: int | None = None, usable_cpus: int | None = None,
              scheduling_probe: Callable[[], SchedulingProbe] | None = probe_scheduling) -> HostReport:
    """What this host offers a 20 kHz loop. ``uname_version``, ``cpu_count``, ``usable_cpus``: None reads
    them from this host; ``scheduling_probe``: None leaves scheduling "unknown" (not tried)."""
    if uname_version is None:
        try:
            uname_version = os.uname().version
        except (AttributeError, OSError):
            uname_version = ""
    if cpu_count is None:
        cpu_count = os.cpu_count()
    if usable_cpus is None:
        try:
            usable_cpus = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            usable_cpus = None
    probe = scheduling_probe() if scheduling_probe is not None else None
    return HostReport((realtime_kernel(roots, uname_version), isolated_cores(roots),
                       cpus(cpu_count, usable_cpus), scheduling(probe), rt_throttling(roots), governor(roots),
                       timer_slack(roots)))


# ---- the verdict ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Verdict:
    """``level``: "ready" (20 kHz wallclock runs), "studies" (lock-step, and wallclock studies at the
    relaxed deadline), "lockstep" (lock-step only); ``text``: the one line."""

    level: str
    text: str


def _us(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "n/a"
    return f"{seconds * 1e3:.3g} ms" if seconds >= 1e-3 else f"{seconds * 1e6:.3g} us"


def _percent(fraction: float) -> str:
    """A fraction as a percentage with two significant digits ("1.4", "0.011", "84", "100")."""
    value = 100.0 * fraction
    return f"{value:.0f}" if value >= 10 else f"{value:.2g}"


def verdict(fs_hz: float, on_time_deadline: float, on_time_study: float, p999_s: float,
            max_s: float) -> Verdict:
    """The verdict from the round trip's figures: the on-time fractions at the command deadline and at
    the studies' deadline (:func:`deadlines_s`), its p99.9 and its longest, s."""
    deadline, study = deadlines_s(fs_hz)
    stall = ready_max_stall_s(fs_hz)
    khz = f"{fs_hz / 1e3:g} kHz"
    if on_time_deadline >= READY_ON_TIME and max_s <= stall:
        return Verdict("ready", f"verdict: ready for {khz}: {100 * on_time_deadline:.3f} % of round trips "
                                f"within {_us(deadline)} (p99.9 {_us(p999_s)}, longest {_us(max_s)})")
    if on_time_deadline >= READY_ON_TIME:
        why = (f"a {_us(max_s)} stall (longer than {_us(stall)}, the supervisor's limit of missed ticks) "
               f"would stop a run")
    else:
        why = (f"{_percent(1.0 - on_time_deadline)} % of round trips exceed {_us(deadline)} "
               f"(p99.9 {_us(p999_s)})")
    if on_time_study >= STUDY_ON_TIME:
        return Verdict("studies", f"verdict: not a real-time host: {why}; fine for lock-step and for "
                                  f"wallclock studies with --deadline-us {study * 1e6:.3g}")
    return Verdict("lockstep", f"verdict: not a real-time host: {why}; fine for lock-step only "
                               f"({_percent(1.0 - on_time_study)} % exceed even {_us(study)})")


# ---- the command -------------------------------------------------------------------------------------
def test_seconds(text: str) -> float:
    """``--seconds``: a number of seconds in (0, MAX_SECONDS]."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value <= MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"must be a number of seconds in (0, {MAX_SECONDS:g}], got {text!r}")
    return value


test_seconds.__test__ = False  # not a pytest test, whatever its name


@dataclass(frozen=True)
class CheckHostOptions:
    seconds: float = DEFAULT_SECONDS  #: the round-trip test's length, s
    json: bool = False  #: print the report as JSON on stdout
    realtime: bool = True  #: the round trip's two loops ask for SCHED_FIFO (as the project's loops do)


CHECK_HOST_OPTIONS = (
    Option("--seconds", "seconds", "length of the loopback round-trip test, s (default {default:g})",
           type=test_seconds, metavar="S"),
    Option("--json", "json", "machine-readable JSON", action="store_true"),  # as design's --json
    Option("--no-realtime", "realtime", "run the round trip's two loops as normal tasks (pinned, no "
           "SCHED_FIFO): what a loop sees without real-time priority, or without RT throttling's pauses",
           action="store_false"),
)
DESCRIPTION = ("Can this host keep a 20 kHz loop? Prints what the OS offers (real-time kernel, isolated "
               "cores, CPUs, scheduling permission, RT throttling, CPU governor, timer slack), each with "
               "what it means, then runs a loopback round-trip test (two compiled busy-polling loops, "
               "frames of the protocol's sizes) and ends in a one-line verdict. Exit code 0 when it ran.")


@dataclass
class CheckHostResult:
    host: HostReport
    fs_hz: float
    round_trip: object | None = None  #: hw.pingpong.RoundTrip
    error: str | None = None  #: why the round-trip test could not run
    verdict: Verdict | None = None
    thresholds: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"host": self.host.as_dict(), "fs_hz": self.fs_hz,
                "round_trip": None if self.round_trip is None else self.round_trip.as_dict(),
                "round_trip_error": self.error, "thresholds": self.thresholds,
                "verdict": None if self.verdict is None else asdict(self.verdict)}


def thresholds(fs_hz: float) -> dict[str, float]:
    deadline, study = deadlines_s(fs_hz)
    return {"deadline_s": deadline, "ready_on_time": READY_ON_TIME,
            "ready_max_round_trip_s": ready_max_stall_s(fs_hz), "study_deadline_s": study,
            "study_on_time": STUDY_ON_TIME}


def check_host(options: CheckHostOptions, *, roots: HostRoots = HostRoots(),
               scheduling_probe: Callable[[], SchedulingProbe] | None = probe_scheduling,
               out=None, err=None) -> int:
    """``dsa-mj rig check-host``: print the report (or its JSON) on ``out`` (default stdout), the
    progress on ``err`` (default stderr); return the exit code. ``roots``, ``scheduling_probe``: as
    for :func:`read_host`."""
    from dsa_mj.params import RigParams
    from dsa_mj.runtime.progress import Progress
    from hw.pingpong import measure_round_trip

    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    fs_hz = RigParams.default().fs_hz
    host = read_host(roots, scheduling_probe=scheduling_probe)
    result = CheckHostResult(host=host, fs_hz=fs_hz, thresholds=thresholds(fs_hz))
    if not options.json:
        print(f"dsa-mj rig check-host: what this host offers a {fs_hz / 1e3:g} kHz loop ([ok] helps it, "
              "[poor] holds it back, [?] cannot tell)", file=out)
        for f in host.findings:
            print(f.lines(), file=out)
        out.flush()
    deadline, study = deadlines_s(fs_hz)
    with Progress(total=options.seconds, unit="s", name="check-host", label="round-trip test",
                  decimals=1, file=err, plain_every=1.0) as progress:
        progress.line(f"round-trip test: {options.seconds:g} s on loopback (starting the two loops takes "
                      "a few seconds: each compiles its kernel)")
        try:
            rt = measure_round_trip(options.seconds, (deadline, study), realtime=options.realtime,
                                    progress=lambda f: progress.update_to(f * options.seconds))
        except (RuntimeError, OSError) as e:
            rt, result.error = None, str(e).splitlines()[0] if str(e) else type(e).__name__
    result.round_trip = rt
    if rt is not None:
        result.verdict = verdict(fs_hz, rt.on_time_fraction(deadline), rt.on_time_fraction(study),
                                 rt.p999_s, rt.max_s)
    if options.json:
        print(json.dumps(result.as_dict(), indent=2), file=out)
    else:
        print(_round_trip_lines(result), file=out)
        if rt is not None and (note := throttling_note(rt, rt_pause_s(roots))):
            print(note, file=out)
        print(result.verdict.text if result.verdict else
              f"verdict: cannot tell: the round-trip test could not run ({result.error})", file=out)
    return 0 if rt is not None else 1


def throttling_note(rt, pause_s: float | None) -> str:
    """A line when the round trip's longest stall looks like RT throttling's pause (both loops got
    SCHED_FIFO and the longest round trip is within a factor 2 of the pause), else ""."""
    fifo = all(s.get("sched_fifo", "").startswith("ok") for s in (rt.target_scheduling, rt.host_scheduling))
    if not fifo or not pause_s or not pause_s / 2 <= rt.max_s <= 2 * pause_s:
        return ""
    return (f"note: the longest stall, {_us(rt.max_s)}, matches RT throttling's {_us(pause_s)} pause "
            "(above): the two busy-polling SCHED_FIFO loops ran out of real-time budget")


def _round_trip_lines(result: CheckHostResult) -> str:
    rt = result.round_trip
    if rt is None:
        return f"loopback round trip: could not run ({result.error})"
    sched = rt.target_scheduling.get("sched_fifo", "?"), rt.host_scheduling.get("sched_fifo", "?")
    where = (f"target on CPU {rt.cpus[0]}, host on CPU {rt.cpus[1]}" if rt.cpus
             else "target and host unpinned (one CPU)")
    head = (f"loopback round trip: {rt.seconds:g} s, {rt.ticks} ticks at {rt.fs_hz / 1e3:g} kHz, {where}; "
            f"SCHED_FIFO: target {sched[0]}, host {sched[1]}")
    body = (f"{rt.summary()}; the target's own send jitter p99.9 {_us(rt.start_late_p999_s)} (the floor: two "
            "compiled loops that do nothing but answer; a host loop adds its decode, controller and encode)")
    return (textwrap.fill(head, 100, subsequent_indent="  ") + "\n"
            + textwrap.fill(body, 100, initial_indent="  ", subsequent_indent="  "))
