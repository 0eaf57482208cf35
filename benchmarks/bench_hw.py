"""Hardware-mode timing at 20 kHz on loopback: the host's tick latency and the deadline misses.

    python3 benchmarks/bench_hw.py [--seconds 2] [--plant linear|mujoco] [--spin] [--pin]

Starts the rig emulator in wallclock mode in a child process (its own interpreter: no shared
GIL), then runs the host loop: UdpRig -> a scalar PD controller -> Supervisor -> UdpRig. The
loop pauses the garbage collector, reuses every buffer (no per-tick allocation beyond Python's
small ints and floats), and asks for SCHED_FIFO and mlockall when permitted. Printed:

* host latency: y[n] received -> u[n] sent (decode, controller, supervisor, encode, send);
* target latency: y[n] sent -> u[n] received, measured by the emulator;
* deadline misses (the target's count: commands later than the deadline after y[n]), per second;
* per-call costs of Supervisor.filter and of the frame encode/decode.

The controller is a stand-in (a few multiplications): the paper's PID + Kalman + SMC add their
own cost on top of the host latency shown here.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import gc
import json
import os
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path
from time import perf_counter

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dsa_mj.params import RigParams
from dsa_mj.rig import Measurement
from hw.auth import new_key, write_key_file
from hw.driver import UdpRig
from hw.protocol import FrameDecoder, FrameEncoder, FrameType
from hw.safety import SafetyLimits, SupervisedRig, Supervisor

RT_PRIORITY = 50  # SCHED_FIFO priority asked for (1..99); below the kernel's own IRQ threads


def try_realtime(pid: int = 0) -> str:
    """SCHED_FIFO for ``pid`` (0: this process) if permitted; returns what happened."""
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
        return f"SCHED_FIFO {RT_PRIORITY}"
    except (PermissionError, OSError) as e:
        return f"not permitted ({e.strerror or e})"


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


def start_emulator(plant: str, seconds: float, deadline_us: float | None, pin: bool, key_file: Path):
    cmd = [sys.executable, "-m", "dsa_mj.cli", "rig", "emulate", "--mode", "wallclock", "--plant", plant,
           "--port", "0", "--duration", str(seconds + 10.0), "--key", str(key_file), "--stats-json"]
    if deadline_us is not None:
        cmd += ["--deadline-us", str(deadline_us)]
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parent.parent, stdout=subprocess.PIPE,
                            text=True)
    line = proc.stdout.readline()
    if "listening on" not in line:
        proc.kill()
        raise SystemExit(f"the emulator did not start: {line!r}")
    host, port = line.split("listening on ", 1)[1].split(",", 1)[0].rsplit(":", 1)
    if pin:
        os.sched_setaffinity(proc.pid, {0})
    return proc, host, int(port), try_realtime(proc.pid)


def host_loop(host: str, port: int, rig: RigParams, seconds: float, spin: bool, key: bytes) -> dict:
    """The timed loop. Returns latencies (ns), counters and trips."""
    udp = UdpRig(host, port, key=key, params=rig, allow_arm=True, strict=False, spin=spin, timeout_s=0.5)
    srig = SupervisedRig(udp, raise_on_trip=False)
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
        for i in range(n_ticks):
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
           "skipped": udp.stats.late + udp.stats.lost, "lat_ns": lat, "trips": trips,
           "first_trip": str(sup.trips[0]) if sup.trips else None}
    srig.close()
    return out


def _q(a: np.ndarray, q: float) -> float:
    return float(np.quantile(a, q))


def _row(name: str, median: float, p99: float, p999: float, peak: float) -> str:
    return (f"{name:<34} median {median:6.1f} us   p99 {p99:6.1f} us   p99.9 {p999:7.1f} us   "
            f"max {peak:8.1f} us")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=2.0, help="length of the timed run (default 2 s)")
    p.add_argument("--plant", choices=("linear", "mujoco"), default="linear",
                   help="rig served by the emulator (default linear: ~3 us per tick)")
    p.add_argument("--spin", action="store_true", help="host busy-waits for frames instead of poll()")
    p.add_argument("--pin", action="store_true", help="pin emulator to CPU 0 and host to CPU 1")
    p.add_argument("--deadline-us", type=float, default=None, help="target's command deadline (default Ts/2)")
    a = p.parse_args(argv)
    rig = RigParams.default()

    costs = micro_costs(rig)
    print("per-call costs (this machine):")
    for k, v in costs.items():
        print(f"  {k[:-2]:<22} {v * 1e6:7.2f} us")

    key_dir = tempfile.TemporaryDirectory()  # this run's own rig key, for the emulator and the host
    key_file = Path(key_dir.name) / "rig.key"
    key = write_key_file(key_file)
    proc, host, port, rt_emulator = start_emulator(a.plant, a.seconds, a.deadline_us, a.pin, key_file)
    try:
        if a.pin:
            os.sched_setaffinity(0, {1})
        rt_host, mlock = try_realtime(), try_mlockall()
        res = host_loop(host, port, rig, a.seconds, a.spin, key)
    finally:
        proc.terminate()  # our own child, by its handle
        try:
            out, _ = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        key_dir.cleanup()
    em = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}

    lat = res["lat_ns"] * 1e-3
    ts_us = 1e6 / rig.fs_hz
    deadline_us = a.deadline_us if a.deadline_us is not None else 0.5 * ts_us
    rate = res["missed_total"] / res["elapsed_s"]
    print(f"\nwallclock run: {res['elapsed_s']:.2f} s, {res['ticks']} target ticks at {rig.fs_hz:g} Hz "
          f"(plant {a.plant}, host {'spin' if a.spin else 'poll'}, pin {a.pin})")
    print(f"  scheduling: host {rt_host}, {mlock}; emulator {rt_emulator}")
    print("  " + _row("host latency y[n] in -> u[n] out", np.median(lat), _q(lat, .99), _q(lat, .999),
                      lat.max()))
    if em.get("latency_n"):
        t = [em[f"latency_{k}_s"] * 1e6 for k in ("median", "p99", "p999", "max")]
        print("  " + _row("target: y[n] out -> u[n] read", *t) + "  (includes the emulator's backlog)")
    print(f"  deadline {deadline_us:.1f} us after y[n]: {res['missed_total']} missed commands "
          f"({rate:.0f} per second, {100 * res['missed_total'] / max(res['ticks'], 1):.2f} % of ticks)")
    print(f"  host skipped frames (fell a tick behind): {res['skipped']}; emulator overruns: "
          f"{em.get('overruns', '?')}")
    print(f"  supervisor trips (re-armed to keep measuring): {res['trips'] or 'none'}"
          + (f"; first: {res['first_trip']}" if res["first_trip"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
