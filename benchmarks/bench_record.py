"""Cost of recording a 20 kHz run with :class:`dsa_mj.record.Recorder`.

Prints: append alone (us/tick), append + flushes amortised (us/tick), the stall of one flush,
the time to log one simulated second of every channel, the "off" recorder's cost, and the
overhead against a run costing RUN_COST_US per tick (target: at most 10 %).

    python -m benchmarks.bench_record [--seconds 2] [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from dsa_mj.record import CHANNELS, Recorder

RUN_COST_US = 40.0  # wall time of one simulated tick of a full run (a measured figure), us
TARGET_FRACTION = 0.10  # recording may add at most this fraction


def _rows(n: int, seed: int = 0) -> list[tuple[float, ...]]:
    """n rows of len(CHANNELS) floats, built before timing (the loop builds its row anyway)."""
    data = np.random.default_rng(seed).standard_normal((n, len(CHANNELS)))
    return [tuple(r) for r in data.tolist()]


def _noop(tick: int, row: tuple[float, ...]) -> None:
    pass


def _loop(append, rows: list[tuple[float, ...]]) -> tuple[float, float]:
    """Total and worst single-call wall time of calling append once per row, s."""
    worst = 0.0
    clock = time.perf_counter
    t_start = clock()
    for tick, row in enumerate(rows):
        t0 = clock()
        append(tick, row)
        dt = clock() - t0
        if dt > worst:
            worst = dt
    return clock() - t_start, worst


def _loop_plain(append, rows: list[tuple[float, ...]]) -> float:
    clock = time.perf_counter
    t0 = clock()
    for tick, row in enumerate(rows):
        append(tick, row)
    return clock() - t0


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per repeat (default 2)")
    ap.add_argument("--repeat", type=int, default=3, help="repeats; the best is reported (default 3)")
    a = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        probe = Recorder(Path(tmp) / "probe", experiment="bench", mode="off")
        fs, block = probe.clock.fs, probe.flush_every
        n = round(a.seconds * fs)
        rows = _rows(n)
        best = {"noop": np.inf, "off": np.inf, "save": np.inf, "append": np.inf, "worst": np.inf,
                "flush": np.inf}
        for rep in range(a.repeat):
            best["noop"] = min(best["noop"], _loop_plain(_noop, rows))
            off = Recorder(None, "off", experiment="bench")
            best["off"] = min(best["off"], _loop_plain(off.append, rows))
            off.close()
            # append + periodic flushes, as in a run
            with Recorder(Path(tmp) / f"save{rep}", experiment="bench") as rec:
                best["save"] = min(best["save"], _loop_plain(rec.append, rows))
            with Recorder(Path(tmp) / f"worst{rep}", experiment="bench") as rec:
                best["worst"] = min(best["worst"], _loop(rec.append, rows)[1])
            # append alone (no flush inside the timed loop), then one flush of a full second
            with Recorder(Path(tmp) / f"alone{rep}", experiment="bench", flush_every=n + 1) as rec:
                best["append"] = min(best["append"], _loop_plain(rec.append, rows[:block]) / block * n)
                t0 = time.perf_counter()
                rec.flush()
                best["flush"] = min(best["flush"], time.perf_counter() - t0)

    us = 1e6 / n
    overhead = (best["save"] - best["noop"]) * us
    print(f"recording {len(CHANNELS)} channels at {fs:g} Hz, flush every {block} ticks, "
          f"{a.seconds:g} s simulated, best of {a.repeat}")
    print(f"  loop + no-op call            {best['noop'] * us:8.3f} us/tick (reference)")
    over = "us/tick over the no-op"
    print(f"  mode 'off' append            {(best['off'] - best['noop']) * us:8.3f} {over}")
    print(f"  append alone                 {(best['append'] - best['noop']) * us:8.3f} {over}")
    print(f"  append + flushes (amortised) {overhead:8.3f} {over}")
    print(f"  one flush of {block} ticks       {best['flush'] * 1e3:8.2f} ms "
          f"(= time to log one simulated second of every channel)")
    print(f"  worst single append (a flush) {best['worst'] * 1e3:7.2f} ms")
    frac = overhead / RUN_COST_US
    verdict = "meets" if frac <= TARGET_FRACTION else "MISSES"
    print(f"  overhead on a {RUN_COST_US:g} us/tick run   {100 * frac:6.2f} % "
          f"({verdict} the {100 * TARGET_FRACTION:g} % target)")


if __name__ == "__main__":
    main()
