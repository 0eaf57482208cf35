"""Hardware-mode timing at 20 kHz on loopback: the host's tick latency, the round trip and the
deadline misses of the Python host path and of the compiled rig loop, beside the floor.

    python3 benchmarks/bench_hw.py [--seconds 3] [--plant linear|mujoco] [--spin] [--pin [--isolate]]
                                   [--miss-limit N] [--armed] [--no-floor] [--no-python]

For each path and each deadline (25 us = Ts/2, the emulator's default, and 45 us) it starts the
rig emulator in wallclock mode in a child process (its own interpreter: no shared GIL) with that
command deadline, then runs the host:

* **python**: UdpRig -> a scalar PD controller -> Supervisor -> UdpRig, per tick in CPython
  (the garbage collector paused, every buffer reused);
* **compiled**: hw/rigloop.py through run_loop (engine "compiled") with the paper's
  DSAController (fused.step), SupervisedRig(UdpRig): the whole run in one numba kernel in a
  worker thread that busy-polls the socket; unarmed unless ``--armed`` (armed, the first tick
  the host skips trips the supervisor and ends the run: on a loaded machine, early).

Both ask for SCHED_FIFO and mlockall when permitted. The **floor** (hw/pingpong.py, the measure of
``dsa-mj rig check-host``): two compiled loops ping-ponging frames of the same sizes with nothing
in between, what no host loop on this machine can beat. Printed per path:

* host latency: y[n] received -> u[n] sent (decode, controller, supervisor, encode, send);
* round trip: y[n] sent -> u[n] received, measured by the emulator (the floor: by its target);
* on-time fraction at 25 us and 45 us: the share of ticks whose command met the deadline
  (the emulator's misses; the floor's answers within it), and the misses per second;
* the compiled path's ratios to the floor (targets: median and p99 round trip within 1.5x of the
  floor's, on-time within 0.5 points of the floor's);
* per-call costs of Supervisor.filter, the frame encode/decode (Python and compiled) and the
  compiled loop's compile time.

The miss limits of the target's watchdog and of the host's supervisor (``--miss-limit``, default
2^32 - 1 for this study; the defaults of a run stay strict) let a slow host keep going. Timings
depend on the machine and its load: on a shared machine they are noise; measure on a quiet one.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import ctypes.util
import gc
import json
import math
import os
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path
from time import perf_counter

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.emulator_process import start_emulator
from benchmarks.isolation import isolated
from dsa_mj.params import RigParams
from dsa_mj.rig import Measurement
from hw import frames_kernel as fk
from hw import rigloop
from hw.auth import new_key, write_key_file
from hw.driver import UdpRig
from hw.protocol import MISS_LIMIT_MAX, UNLIMITED, FrameDecoder, FrameEncoder, FrameType
from hw.realtime import request_realtime
from hw.safety import SafetyLimits, SupervisedRig, Supervisor

DEADLINES_US = (25.0, 45.0)  #: the command deadlines after y[n] the on-time fractions are for



def try_mlockall() -> str:
    """Lock the process's pages in RAM (no page faults in the loop) if permitted."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    MCL_CURRENT, MCL_FUTURE = 1, 2
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        return "mlockall ok"
    return f"mlockall not permitted ({os.strerror(ctypes.get_errno())})"


def micro_costs(rig: RigParams) -> dict[str, float]:
    """Per-call cost of the per-tick pieces, s."""
    sup = Supervisor(SafetyLimits.from_rig(rig))
    sup.arm()
    m = Measurement(tick=0, x_f=1e-6, x_c=0.0)
    flt = sup.filter
    n = 200_000
    t_filter = min(timeit.repeat(lambda: flt(0, m, 0.1, 0.2), number=n, repeat=3)) / n
    enc, dec = FrameEncoder(), FrameDecoder(accept=(FrameType.SENSOR,))
    raw = bytes(enc.sensor(1, 5, 10, 20, 0.1, 0.2, 3, 0, 0, 0))
    key = new_key()  # the command's tag (HMAC-SHA256) is part of its cost
    t_cmd = min(timeit.repeat(lambda: enc.command(1, 5, 0.1, 0.2, 0, key=key), number=n, repeat=3)) / n
    t_dec = min(timeit.repeat(lambda: dec.decode(raw), number=n, repeat=3)) / n
    return {"supervisor_filter_s": t_filter, "encode_command_s": t_cmd, "decode_sensor_s": t_dec}


@njit(nogil=True)
def _encode_n(k, tx, hk, ctx, dig):
    for i in range(k):
        fk.encode_command(tx, hk, ctx, dig, 7, i, 0.1, 0.2, 0)


@njit(nogil=True)
def _decode_n(k, rx, n, lim_i, v_max, rx_i, rx_f):
    s = 0
    for _ in range(k):
        s += fk.decode_host(rx, n, lim_i, v_max, rx_i, rx_f)
    return s


@njit(nogil=True)
def _crc_n(k, rx, n):
    s = 0
    for _ in range(k):
        s += fk.crc32(rx, n)
    return s


def compiled_micro_costs() -> dict[str, float]:
    """Per-frame cost of the compiled codec (inside a numba loop), s."""
    tx = np.zeros(fk.COMMAND_SIZE, dtype=np.uint8)
    hk, (ctx, dig) = fk.hmac_key(new_key()), fk.scratch()
    raw = bytes(FrameEncoder().sensor(1, 5, 10, 20, 0.1, 0.2, 3, 0, 0, 0))
    rx = np.frombuffer(raw, dtype=np.uint8).copy()
    lim_i, v_max = fk.decode_limits(UNLIMITED)
    rx_i, rx_f = np.zeros(len(fk.RxFrame), dtype=np.int64), np.zeros(len(fk.RxFloat))
    n = 200_000
    runs = {"encode_command_compiled_s": lambda k: _encode_n(k, tx, hk, ctx, dig),
            "decode_sensor_compiled_s": lambda k: _decode_n(k, rx, len(raw), lim_i, v_max, rx_i, rx_f),
            "crc32_zlib_compiled_s": lambda k: _crc_n(k, rx, len(raw) - 4)}
    out = {}
    for name, f in runs.items():
        f(1)  # compile
        out[name] = min(timeit.repeat(lambda f=f: f(n), number=1, repeat=3)) / n
    return out


def start_target(plant: str, seconds: float, deadline_us: float | None, pin: bool, key_file: Path,
                   miss_limit: int):
    args = ["--mode", "wallclock", "--plant", plant, "--port", "0", "--duration", str(20 * seconds + 60.0),
            "--key", str(key_file), "--stats-json", "--miss-limit", str(miss_limit)]
    if deadline_us is not None:
        args += ["--deadline-us", str(deadline_us)]
    proc, host, port, _ = start_emulator(args)
    if pin:
        os.sched_setaffinity(proc.pid, {0})
    return proc, host, port, request_realtime(proc.pid).sched_fifo  # withheld while RT throttling is on


def host_loop(host: str, port: int, rig: RigParams, seconds: float, spin: bool, key: bytes,
              miss_limit: int) -> dict:
    """The timed Python loop. Returns latencies (ns), counters and trips."""
    udp = UdpRig(host, port, key=key, params=rig, allow_arm=True, strict=False, spin=spin, timeout_s=0.5)
    srig = SupervisedRig(udp, Supervisor(SafetyLimits.from_rig(rig, max_missed_run=miss_limit)),
                         raise_on_trip=False)
    sup = srig.supervisor
    n_ticks = int(seconds * rig.fs_hz)
    lat = np.zeros(n_ticks, dtype=np.int64)
    trips: dict[str, int] = {}
    kp, kd_fs, kc = 2e3, 2.0 * rig.fs_hz, 40.0  # V/m, V/(m/s) * fs, V/m: a stand-in PD controller
    gc.collect()
    gc.disable()
    try:
        m = srig.reset()
        srig.arm()
        x_prev = m.x_f
        t0 = perf_counter()
        done = 0
        for i in range(n_ticks):
            if udp.tick >= n_ticks:  # the target's clock: a host slower than a tick skips frames
                break
            done = i + 1
            x_f = m.x_f
            u_f = -kp * x_f - kd_fs * (x_f - x_prev)
            u_c = kc * (x_f - m.x_c)
            x_prev = x_f
            t_rx = udp.t_rx_ns
            m = srig.step(u_f, u_c)
            lat[i] = udp.t_tx_ns - t_rx
            if sup.trip is not None:
                key = sup.trip.reason.value
                trips[key] = trips.get(key, 0) + 1
                srig.arm()  # keep measuring; a real run would stop here
        elapsed = perf_counter() - t0
    finally:
        gc.enable()
    out = {"elapsed_s": elapsed, "ticks": udp.tick, "missed_total": udp.missed_total,
           "skipped": udp.stats.late + udp.stats.lost, "lat_ns": lat[:done], "trips": trips,
           "first_trip": str(sup.trips[0]) if sup.trips else None}
    srig.close()
    return out


def compiled_loop(host: str, port: int, rig: RigParams, seconds: float, key: bytes, miss_limit: int,
                  design, cpu: int | None, arm: bool) -> dict:
    """The compiled rig loop (hw/rigloop.py) through run_loop: the paper's controller holding the
    carriage at rest (Tr1 starts after the run). Returns latencies (ns), counters and the stop.
    Armed, a tick the host skipped (it fell behind) trips the supervisor and ends the run;
    unarmed the run goes on (the target applies nothing; the supervisor's checks, tens of ns,
    are skipped)."""
    from dsa_mj.control.dsa import DSAController
    from dsa_mj.loop import LoopLimits, run_loop
    from dsa_mj.trajectory.moves import tr1

    udp = UdpRig(host, port, key=key, params=rig, allow_arm=True, strict=False, timeout_s=0.5)
    srig = SupervisedRig(udp, Supervisor(SafetyLimits.from_rig(rig, max_missed_run=miss_limit)), cpu=cpu)
    n_ticks = round(seconds * rig.fs_hz)
    srig.tick_times = np.zeros((2, n_ticks), dtype=np.int64)
    try:
        res = run_loop(srig, DSAController(design), tr1(t0_s=seconds + 1.0), seconds,
                       LoopLimits.from_rig(rig), arm=arm, engine="compiled")
    finally:
        srig.close()
    ticks = res.ticks
    t = srig.tick_times[:, :ticks]
    lat = t[1] - t[0]
    return {"elapsed_s": ticks / rig.fs_hz, "ticks": udp.tick, "missed_total": udp.missed_total,
            "skipped": udp.stats.late + udp.stats.lost, "lat_ns": lat[lat > 0],
            "stop": f"{res.reason.value}{': ' + res.message if res.message else ''}",
            "scheduling": srig.scheduling.as_dict() if srig.scheduling else {}}


def _q(a: np.ndarray, q: float) -> float:
    return float(np.quantile(a, q)) if len(a) else math.nan


def _row(name: str, median: float, p99: float, p999: float, peak: float) -> str:
    return (f"{name:<34} median {median:6.1f} us   p99 {p99:6.1f} us   p99.9 {p999:7.1f} us   "
            f"max {peak:8.1f} us")


def _one(path: str, a, rig: RigParams, key: bytes, key_file: Path, deadline_us: float, design) -> dict:
    """One timed run of ``path`` against a fresh emulator with that deadline: the host's numbers
    and the emulator's (round trip, misses)."""
    proc, host, port, rt_emulator = start_target(a.plant, a.seconds, deadline_us, a.pin, key_file,
                                                   a.miss_limit)
    allowed = os.sched_getaffinity(0)
    try:
        if a.pin and path == "python":  # the compiled loop pins its own thread (its others kept off CPU 1)
            os.sched_setaffinity(0, {1})
        if path == "python":
            res = host_loop(host, port, rig, a.seconds, a.spin, key, a.miss_limit)
        else:
            res = compiled_loop(host, port, rig, a.seconds, key, a.miss_limit, design, 1 if a.pin else None,
                                a.armed)
    finally:
        os.sched_setaffinity(0, allowed)  # the floor (later) picks its own two CPUs
        proc.terminate()  # our own child, by its handle
        try:
            out, _ = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    res["emulator"] = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    res["rt_emulator"] = rt_emulator
    return res


def _on_time(res: dict) -> float:
    """The share of the target's ticks whose command met its deadline (1 - misses / ticks)."""
    return 1.0 - res["missed_total"] / max(res["ticks"], 1)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=3.0, help="length of each timed run (default 3 s)")
    p.add_argument("--plant", choices=("linear", "mujoco"), default="linear",
                   help="rig served by the emulator (default linear: ~3 us per tick)")
    p.add_argument("--spin", action="store_true",
                   help="the Python host busy-waits for frames instead of poll()")
    p.add_argument("--pin", action="store_true",
                   help="pin the emulator to CPU 0 and the host to CPU 1 (the compiled loop: its thread)")
    p.add_argument("--miss-limit", type=int, default=MISS_LIMIT_MAX,
                   help="consecutive misses the target's watchdog and the host's supervisor tolerate "
                        "(default 2^32 - 1: a timing study; runs keep the strict defaults)")
    p.add_argument("--armed", action="store_true",
                   help="run the compiled path armed: a tick the host skips (it fell behind) trips the "
                        "supervisor and ends the run (default unarmed: the same per-tick work, the "
                        "supervisor's checks of tens of ns aside, over the whole run)")
    p.add_argument("--no-floor", action="store_true", help="skip the floor (hw/pingpong.py)")
    p.add_argument("--no-python", action="store_true", help="skip the Python path")
    p.add_argument("--isolate", action="store_true",
                   help="with --pin: every other movable task of the machine off CPU 1 for the runs (root)")
    a = p.parse_args(argv)
    if not 1 <= a.miss_limit <= MISS_LIMIT_MAX:
        p.error(f"--miss-limit must be in 1..{MISS_LIMIT_MAX}")
    if a.isolate and not a.pin:
        p.error("--isolate goes with --pin")
    with contextlib.ExitStack() as stack:
        if a.isolate:
            stack.enter_context(isolated(1))
        return _measure(a)


def _measure(a) -> int:
    rig = RigParams.default()

    rigloop.compile_kernel()
    print(f"compiled rig loop: ready in {rigloop.compile_s:.1f} s (numba caches it: the first run compiles)")
    costs = micro_costs(rig) | compiled_micro_costs()
    print("per-call costs (this machine):")
    for k, v in costs.items():
        print(f"  {k[:-2]:<28} {v * 1e6:7.3f} us")
    from dsa_mj.design import make_design

    design = make_design(params=rig)

    key_dir = tempfile.TemporaryDirectory()  # this run's own rig key, for the emulator and the host
    key_file = Path(key_dir.name) / "rig.key"
    key = write_key_file(key_file)
    paths = ("compiled",) if a.no_python else ("python", "compiled")
    results: dict[str, dict[float, dict]] = {}
    try:
        for path in paths:
            results[path] = {d: _one(path, a, rig, key, key_file, d, design) for d in DEADLINES_US}
    finally:
        key_dir.cleanup()
    floor = None
    if not a.no_floor:
        from hw.pingpong import measure_round_trip

        floor = measure_round_trip(a.seconds, tuple(d * 1e-6 for d in DEADLINES_US), fs_hz=rig.fs_hz)

    print(f"\nwallclock runs of {a.seconds:g} s at {rig.fs_hz:g} Hz (plant {a.plant}, python host "
          f"{'spin' if a.spin else 'poll'}, pin {a.pin}, miss limit {a.miss_limit}), one emulator per "
          f"deadline:")
    summary: dict[str, dict] = {}
    for path, per in results.items():
        first = per[DEADLINES_US[0]]
        lat = first["lat_ns"] * 1e-3
        em = first["emulator"]
        rt = [em.get(f"latency_{k}_s", math.nan) * 1e6 for k in ("median", "p99", "p999", "max")]
        on = {d: _on_time(r) for d, r in per.items()}
        summary[path] = {"rt_median_us": rt[0], "rt_p99_us": rt[1], "on_time": on}
        print(f"\n  {path}: {first['ticks']} target ticks; scheduling: host "
              f"{first.get('scheduling') or 'see below'}, emulator {first['rt_emulator']}")
        print("    " + _row("host latency y[n] in -> u[n] out", np.median(lat) if len(lat) else math.nan,
                            _q(lat, .99), _q(lat, .999), lat.max() if len(lat) else math.nan))
        print("    " + _row("round trip y[n] out -> u[n] in", *rt)
              + "  (the emulator's; includes its backlog)")
        for d, r in per.items():
            print(f"    deadline {d:4.1f} us: on time {100 * on[d]:7.3f} %, {r['missed_total']} missed "
                  f"({r['missed_total'] / max(r['elapsed_s'], 1e-9):.0f} per second); host skipped "
                  f"{r['skipped']}; emulator overruns {r['emulator'].get('overruns', '?')}"
                  + (f"; stop: {r['stop']}" if "stop" in r else "")
                  + (f"; trips (re-armed): {r['trips']}" if r.get("trips") else ""))
    if floor is not None:
        f_on = dict(floor.on_time)
        print(f"\n  floor (hw/pingpong.py): {floor.answered}/{floor.ticks} answered, cpus {floor.cpus}")
        print("    " + _row("round trip", floor.median_s * 1e6, floor.p99_s * 1e6, floor.p999_s * 1e6,
                            floor.max_s * 1e6))
        for d in DEADLINES_US:
            print(f"    deadline {d:4.1f} us: on time {100 * f_on[d * 1e-6]:7.3f} %")
        c = summary["compiled"]
        print("\n  compiled vs floor (targets: <= 1.5x median and p99, on time within 0.5 points):")
        print(f"    round trip median {c['rt_median_us'] / (floor.median_s * 1e6):.2f}x, "
              f"p99 {c['rt_p99_us'] / (floor.p99_s * 1e6):.2f}x; on time "
              + ", ".join(f"{d:g} us {100 * (c['on_time'][d] - f_on[d * 1e-6]):+.2f} points"
                          for d in DEADLINES_US))
    return 0


if __name__ == "__main__":
    sys.exit(main())
