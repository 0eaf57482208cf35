"""Speed of the full DSA closed loop against the physics it steps (issue: speed).

Run: ``python -m benchmarks.bench_loop [--reps 5] [--seconds 2.5] [--memory]``.

For the full loop (SMC + Kalman + PID + feedforward, friction, floor vibration, frame mode, sensor
models) on Tr2 for ``--seconds`` of rig time it prints, as median and spread (min-max) over
``--reps`` repetitions measured in this one run (the machine is shared and noisy, so compare
ratios, not absolute numbers across runs):

* bare physics: us per tick of ``mj_step`` alone, same model and substeps, driven by the same
  floor forcing and friction (the work MuJoCo does in the loop);
* controller step alone; the full loop without and with recording;
* real-time factor (simulated s per wall s) and the overhead ratio full loop / bare physics;
* with ``--memory``: peak resident memory of a 60 s run with recording (in a child process).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from dsa_mj.control.dsa import DSAController
from dsa_mj.design import make_design
from dsa_mj.loop import LoopLimits, run_loop
from dsa_mj.params import RigParams
from dsa_mj.plant import Plant
from dsa_mj.record import Recorder
from dsa_mj.trajectory import tr2


def bare_physics_us(rig: RigParams, ticks: int) -> float:
    """mj_step (the rig's substeps) per tick, with the floor force and friction rewritten each tick."""
    plant = Plant(rig, seed=0)
    m, d = plant.model, plant.data
    floor = plant._floor
    fm = plant.friction_map
    i_frame, i_slip = plant._i_frame, plant._i_slip
    k, c = plant._k_frame, plant._c_frame
    nstep = rig.substeps
    qfrc, fl = d.qfrc_applied, m.dof_frictionloss
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for _ in range(ticks):
        x_g, v_g = floor.next()
        qfrc[i_frame] = k * x_g + c * v_g
        fl[i_slip] = fm.breakaway_N(0.0)
        step(m, d, nstep)
    return (time.perf_counter() - t0) / ticks * 1e6


def controller_us(ticks: int) -> float:
    ctrl = DSAController(make_design())
    ctrl.reset(0.0)
    x = (np.random.default_rng(0).standard_normal(ticks) * 1e-9).tolist()
    step = ctrl.step
    t0 = time.perf_counter()
    for xi in x:
        step(xi, 0.0, 0.0, 0.0)
    return (time.perf_counter() - t0) / ticks * 1e6


def loop_us(rig: RigParams, seconds: float, record_dir: Path | None) -> float:
    plant = Plant(rig, seed=0)
    ctrl = DSAController(make_design())
    traj = tr2(t0_s=0.2)
    limits = LoopLimits.from_rig(rig)
    ticks = round(seconds * rig.fs_hz)
    if record_dir is None:
        t0 = time.perf_counter()
        run_loop(plant, ctrl, traj, seconds, limits)
        return (time.perf_counter() - t0) / ticks * 1e6
    t0 = time.perf_counter()
    with Recorder(record_dir, "save", experiment="fast_positioning", runs=("tr2",)) as rec:
        run_loop(plant, ctrl, traj, seconds, limits, recorder=rec.run("tr2"))
    return (time.perf_counter() - t0) / ticks * 1e6


def peak_memory_mib(seconds: float) -> float:
    """Peak RSS of a child process that runs ``seconds`` of the loop with recording, MiB."""
    code = ("import resource, tempfile, pathlib\n"
            "from benchmarks.bench_loop import loop_us\n"
            "from dsa_mj.params import RigParams\n"
            f"loop_us(RigParams.default(), {seconds}, pathlib.Path(tempfile.mkdtemp()))\n"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0  # ru_maxrss is in KiB on Linux


def _fmt(values: list[float]) -> str:
    return f"{statistics.median(values):8.2f}  ({min(values):.2f} - {max(values):.2f})"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--seconds", type=float, default=2.5, help="rig time per repetition, s")
    p.add_argument("--memory", action="store_true", help="also measure a 60 s run's peak memory")
    a = p.parse_args(argv)
    rig = RigParams.default()
    ticks = round(a.seconds * rig.fs_hz)
    rows: dict[str, list[float]] = {k: [] for k in ("bare", "ctrl", "loop", "loop_rec")}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.reps):
            rows["bare"].append(bare_physics_us(rig, ticks))
            rows["ctrl"].append(controller_us(ticks))
            rows["loop"].append(loop_us(rig, a.seconds, None))
            rows["loop_rec"].append(loop_us(rig, a.seconds, Path(tmp) / f"r{i}"))
    ts_us = 1e6 / rig.fs_hz
    print(f"full DSA loop on Tr2, {a.seconds:g} s of rig time, {rig.substeps} substeps, {a.reps} repetitions")
    print("                                   median   (min - max)")
    print(f"bare physics (mj_step) us/tick   {_fmt(rows['bare'])}")
    print(f"controller step us/tick          {_fmt(rows['ctrl'])}")
    print(f"full loop, no recording us/tick  {_fmt(rows['loop'])}")
    print(f"full loop, recording us/tick     {_fmt(rows['loop_rec'])}")
    rtf = [ts_us / x for x in rows["loop_rec"]]
    ratio = [loop / bare for loop, bare in zip(rows["loop_rec"], rows["bare"], strict=True)]
    rec_cost = [r / n - 1 for r, n in zip(rows["loop_rec"], rows["loop"], strict=True)]
    print(f"real-time factor (with rec.)     {_fmt(rtf)}   target >= 5")
    print(f"overhead ratio loop/physics      {_fmt(ratio)}   target <= 1.5")
    print(f"recording cost (fraction)        {_fmt(rec_cost)}   target <= 0.10")
    print(f"physics alone caps the RTF at    {ts_us / statistics.median(rows['bare']):8.2f}")
    if a.memory:
        print(f"peak memory, 60 s with recording {peak_memory_mib(60.0):8.1f} MiB   target < 1024")


if __name__ == "__main__":
    main()
