"""Time one 20 kHz controller tick from Python: DSAController.step, BenchmarkController.step and the
user's compiled controller of examples/compiled_controller.py (its Python interface).

    python benchmarks/bench_controller.py [--steps N] [--seed S]

The input is realistic: a 100 mm minimum-jerk move (Tr2 of Sec. 4.6, T = 550 ms) followed by rest,
with x_f = r plus 1 nm of measurement noise, precomputed as Python floats. Each step is timed with
time.perf_counter_ns; the timer's own cost (an empty timed call, measured the same way) is printed
alongside, and subtracted in the "net" columns. The budget is 5 us median (50 us tick, CPython).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from dsa_mj.control.dsa import BenchmarkController, DSAController
from dsa_mj.design import make_design

BUDGET_US = 5.0
TRAVEL_M = 0.1  # Sec. 4.6: 100 mm
TR2_T_S = 0.55  # Sec. 4.6: Tr2 travel time


def inputs(n: int, fs: float, seed: int) -> tuple[list[float], list[float], list[float], list[float]]:
    """(x_f, r, r_d, r_dd) for n ticks at fs: minimum-jerk (27) move, then rest; Python floats."""
    t = np.arange(n) / fs
    t_move = t % (2 * TR2_T_S)  # move, rest, move, ... (repeats over long runs)
    u = np.clip(t_move / TR2_T_S, 0.0, 1.0)
    r = TRAVEL_M * (6 * u**5 - 15 * u**4 + 10 * u**3)
    moving = (u > 0) & (u < 1)
    r_d = np.where(moving, TRAVEL_M * (30 * u**4 - 60 * u**3 + 30 * u**2) / TR2_T_S, 0.0)
    r_dd = np.where(moving, TRAVEL_M * (120 * u**3 - 180 * u**2 + 60 * u) / TR2_T_S**2, 0.0)
    x_f = r + np.random.default_rng(seed).normal(scale=1e-9, size=n)
    return x_f.tolist(), r.tolist(), r_d.tolist(), r_dd.tolist()


def time_steps(step, data, clock=time.perf_counter_ns) -> np.ndarray:
    """Nanoseconds per call of step(x_f, r, r_d, r_dd) over the sequence."""
    x_f, r, r_d, r_dd = data
    out = [0] * len(x_f)
    for i in range(len(x_f)):
        a, b, c, d = x_f[i], r[i], r_d[i], r_dd[i]
        t0 = clock()
        step(a, b, c, d)
        out[i] = clock() - t0
    return np.asarray(out, dtype=float)


def _empty(a: float, b: float, c: float, d: float) -> tuple[float, float]:
    return a, b


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200_000, help="ticks per controller (default 200000)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    design = make_design()
    data = inputs(a.steps, design.fs, a.seed)
    overhead = time_steps(_empty, data)
    o_med = statistics.median(overhead) / 1e3
    print(f"python {sys.version.split()[0]}, {a.steps} steps each; timer + call overhead "
          f"(empty function) median {o_med:.3f} us")
    print(f"{'controller':<22s} {'median us':>10s} {'p90 us':>8s} {'net median':>11s} "
          f"{'net p90':>8s}  budget")
    worst = 0.0
    from examples.compiled_controller import make as make_example

    for name, make in (("DSAController", DSAController), ("BenchmarkController", BenchmarkController),
                       ("compiled_controller", make_example)):
        ctrl = make(design)
        ctrl.reset(0.0)
        ns = time_steps(ctrl.step, data)
        med, p90 = np.median(ns) / 1e3, np.percentile(ns, 90) / 1e3
        worst = max(worst, med)
        ok = "ok" if med <= BUDGET_US else "OVER"
        print(f"{name:<22s} {med:>10.3f} {p90:>8.3f} {med - o_med:>11.3f} {p90 - o_med:>8.3f}  "
              f"{ok} (<= {BUDGET_US:g} us)")
    return 0 if worst <= BUDGET_US else 1


if __name__ == "__main__":
    sys.exit(main())
