"""The emulated target's own timing at 20 kHz on loopback: the compiled wallclock engine against a
compiled echo host.

    python3 benchmarks/bench_target.py [--seconds 2] [--deadline-us D] [--cpu N] [--engine compiled|python]
                                       [--host-realtime [--host-cpu M]]

Starts ``dsa-mj rig emulate --mode wallclock --plant linear`` in a child process (its own interpreter),
then answers the newest SENSOR frame at once from a numba kernel here (check, COMMAND encoded and tagged,
sent: no controller, so the host adds as little as it can). Printed, from the target's --stats-json:

* the target's latency y[n] sent -> u[n] received (median, p99, p99.9, max) and the on-time fraction;
* its misses, overruns (a tick started late because the previous one's work overran), re-anchors;
* the scheduling it was granted (SCHED_FIFO, mlockall, CPU);

and the per-call costs of the pieces inside a kernel: the plant step, the SENSOR encode, the COMMAND
check + tag. Figures measured on a loaded machine are noise: run it on a quiet one.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import tempfile
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.emulator_process import start_emulator
from dsa_mj.sim.linear_rig import LinearRig, linear_step
from hw import frames_kernel as fk
from hw import frames_target as ft
from hw.auth import session_key, write_key_file
from hw.protocol import CommandFlag, FrameDecoder, FrameEncoder, FrameLimits, FrameType
from hw.realtime import MSG_DONTWAIT, c_recv, c_send, monotonic_ns, release_realtime, request_realtime

_SENSOR, _COMMAND = ft.type_mask((FrameType.SENSOR,)), ft.type_mask((FrameType.COMMAND,))
_ARM = int(CommandFlag.ARM)


@njit(nogil=True, cache=True)
def echo(fd, n_ticks, timeout_ns, session, hk, lim, rx, tx, ctx, dig, ts):
    """Answer the newest SENSOR frame of ``session`` at once, ``n_ticks`` times; returns the answers sent."""
    sent = 0
    t_last = monotonic_ns(ts)
    while sent < n_ticks:
        tick = -1
        while True:  # the newest frame queued (a host that fell behind skips the older ones)
            n = c_recv(fd, rx, rx.size, MSG_DONTWAIT)
            if n < 0:
                break
            ok = ft.check_frame(rx, n, _SENSOR, lim) == fk.T_SENSOR
            if ok and fk.rd_u32(rx, fk.OFF_SESSION) == session:
                tick = max(tick, fk.rd_i64(rx, fk.S_TICK))
        now = monotonic_ns(ts)
        if tick < 0:
            if now - t_last > timeout_ns:
                break
            continue
        t_last = now
        fk.encode_command(tx, hk, ctx, dig, session, tick, 0.0, 0.0, 0)
        c_send(fd, tx, fk.COMMAND_SIZE, 0)
        sent += 1
    return sent


@njit(nogil=True, cache=True)
def piece_costs(reps, m, p, x, rng, hk, lim, tx, cmd, ctx, dig, ts):
    """ns per call of: the plant step, the SENSOR encode, the COMMAND check + tag."""
    t0 = monotonic_ns(ts)
    for _ in range(reps):
        linear_step(m, p, x, rng, 0.0, 0.0)
    t1 = monotonic_ns(ts)
    for i in range(reps):
        ft.encode_sensor(tx, 1, i, 10, 20, 0.1, 0.2, 3, 0, 0, 0)
    t2 = monotonic_ns(ts)
    ok = 0
    for _ in range(reps):
        ok += ft.check_frame(cmd, fk.COMMAND_SIZE, _COMMAND, lim) > 0
        ok += fk.tag_ok(hk, ctx, dig, cmd, fk.COMMAND_SIZE)
    t3 = monotonic_ns(ts)
    assert ok == 2 * reps
    return (t1 - t0) / reps, (t2 - t1) / reps, (t3 - t2) / reps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--deadline-us", type=float, default=None)
    ap.add_argument("--cpu", type=int, default=None, help="the emulator's CPU")
    ap.add_argument("--engine", choices=("compiled", "python"), default="compiled")
    ap.add_argument("--host-realtime", action="store_true",
                    help="the echo host asks for SCHED_FIFO and mlockall too (on --host-cpu)")
    ap.add_argument("--host-cpu", type=int, default=None)
    a = ap.parse_args()

    rig = LinearRig()
    key_dir = tempfile.TemporaryDirectory()
    key_file = Path(key_dir.name) / "rig.key"
    key = write_key_file(key_file)
    ctx, dig = fk.scratch()
    lim = ft.limits_array(FrameLimits.from_rig(rig.params))
    session, hk_rig = 7, fk.hmac_key(key)
    cmd = np.zeros(fk.COMMAND_SIZE, dtype=np.uint8)
    fk.encode_command(cmd, hk_rig, ctx, dig, session, 5, 0.1, 0.2, 0)
    costs = piece_costs(200_000, *rig.kernel_arrays(), hk_rig, lim, np.zeros(fk.SENSOR_SIZE, np.uint8), cmd,
                        ctx, dig, np.zeros(2, np.int64))

    echo_buffers = (np.zeros(2048, np.uint8), np.zeros(fk.COMMAND_SIZE, np.uint8), ctx, dig,
                    np.zeros(2, np.int64))
    echo(-1, 0, 0, session, hk_rig, lim, *echo_buffers)  # compiles it before the emulator starts

    args = ["--mode", "wallclock", "--plant", "linear", "--engine", a.engine, "--port", "0", "--duration",
            str(a.seconds + 3.0), "--key", str(key_file), "--stats-json"]
    if a.deadline_us is not None:
        args += ["--deadline-us", str(a.deadline_us)]
    if a.cpu is not None:
        args += ["--cpu", str(a.cpu)]
    proc, host, port, line = start_emulator(args)
    print(line.strip())
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, 0))
    sock.connect((host, port))
    sock.settimeout(5.0)
    sock.send(FrameEncoder().reset(session, 0.0, key=key))
    info = FrameDecoder(accept=(FrameType.INFO,)).decode(sock.recv(200))
    sock.recv(200)  # y[0]
    hk = fk.hmac_key(session_key(key, session, info.nonce))
    n_ticks = int(a.seconds * rig.fs)
    if a.host_realtime:
        granted = request_realtime(cpu=a.host_cpu)
        print(f"host scheduling: {granted.as_dict()}")
    sock.send(FrameEncoder().command(session, 0, 0.0, 0.0, _ARM, key=session_key(key, session, info.nonce)))
    sent = echo(sock.fileno(), n_ticks, 500_000_000, session, hk, lim, *echo_buffers)
    if a.host_realtime:
        release_realtime()
    sock.send(FrameEncoder().command(session, 0, 0.0, 0.0, int(CommandFlag.DISARM),
                                     key=session_key(key, session, info.nonce)))
    out, _ = proc.communicate(timeout=a.seconds + 60.0)
    stats = json.loads(out.strip().splitlines()[-1])
    deadline = info.deadline_s
    print(f"host answers sent: {sent} of {n_ticks} ticks; on time at the target: "
          f"{100 * stats['commands'] / max(sent, 1):.2f} % of them")
    print(f"target ({stats['engine']} engine): ticks {stats['ticks']}, commands on time {stats['commands']}, "
          f"missed {stats['missed']} (the ticks after the host stopped included), "
          f"overruns {stats['overruns']}, re-anchored {stats['reanchored']}, "
          f"deadline {deadline * 1e6:.1f} us")
    if stats.get("latency_n"):
        figures = (f"{k} {stats[f'latency_{k}_s'] * 1e6:.1f} us" for k in ("median", "p99", "p999", "max"))
        print("target latency y[n] sent -> u[n] received: " + ", ".join(figures))
    print(f"target scheduling: {stats.get('scheduling')}")
    print(f"per call in a kernel: plant step {costs[0]:.0f} ns, SENSOR encode {costs[1]:.0f} ns, "
          f"COMMAND check + tag {costs[2]:.0f} ns")
    sock.close()
    key_dir.cleanup()


if __name__ == "__main__":
    main()
