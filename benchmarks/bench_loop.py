"""Speed of the full DSA closed loop against the physics it steps.

Run: ``python -m benchmarks.bench_loop [--reps 5] [--seconds 2.5] [--memory] [--substeps]``.

For the full loop (SMC + Kalman + PID + feedforward, friction, floor vibration, frame mode, sensor
models) on Tr2 for ``--seconds`` of rig time it prints, as median and spread (min-max) over
``--reps`` repetitions measured in this one run (the machine is shared and noisy, so compare
ratios, not absolute numbers across runs):

* bare physics: us per tick of ``mj_step`` alone (the rig's substeps), called from compiled code
  (the floor force rewritten each tick, as the loop does), and from Python through the bindings;
* the controller step called from Python; the full loop in the Python engine (what a custom
  controller or the lab rig runs) and in the compiled engine (dsa_mj/loop/compiled.py, the default for
  the simulated rig), without and with recording;
* real-time factor (simulated s per wall s) and the overhead ratio full loop / bare physics
  (compiled engine with recording over compiled ``mj_step``);
* the compiled loop's controller call: the paper's step called through the loop's first-class
  function argument (dsa_mj/loop/compiled.py, what runs) against the same loop compiled with
  ``fused.step`` inlined (specialised on it, not cached: compiled here), and a user's compiled
  controller (examples/compiled_controller.py) in the compiled loop against the paper's two
  (target: within 1.2x);
* with ``--memory``: peak resident memory of a 60 s run with recording (in a child process);
* with ``--substeps``: the trade-off for 1, 2, 4 substeps per tick: fidelity of u_f -> x_f
  (benchmarks/bench_fidelity.py) beside the speed of the physics and of the full loop.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
from numba import njit, types

from dsa_mj.control import fused
from dsa_mj.control.dsa import BenchmarkController, DSAController
from dsa_mj.control.kernel import STEP_TYPE
from dsa_mj.design import make_design
from dsa_mj.loop import LoopLimits, compiled, run_loop
from dsa_mj.params import RigParams
from dsa_mj.record import Recorder
from dsa_mj.sim import mjc
from dsa_mj.sim.plant import Plant, PlantBlockRow, PlantDof, PlantIntParam
from dsa_mj.trajectory.moves import tr2


@njit  # not cached: it inlines plant.py's slot layouts, which numba's cache would not track
def _step_only(ip, blk, qfrc_applied, ticks):
    for n in range(ticks):
        qfrc_applied[PlantDof.FRAME_X] = blk[PlantBlockRow.FLOOR_FORCE, n % blk.shape[1]]
        for _ in range(ip[PlantIntParam.SUBSTEPS]):
            mjc.mj_step(ip[PlantIntParam.MODEL], ip[PlantIntParam.DATA])


def bare_physics_us(rig: RigParams, ticks: int) -> float:
    """mj_step (the rig's substeps) per tick from compiled code, with the floor force each tick."""
    plant = Plant(rig, seed=0)
    ip, _, _, blk = plant.kernel_arrays()[:4]
    _step_only(ip, blk, plant.data.qfrc_applied, 1)  # compiled (or loaded) before timing
    t0 = time.perf_counter()
    _step_only(ip, blk, plant.data.qfrc_applied, ticks)
    return (time.perf_counter() - t0) / ticks * 1e6


def bare_physics_python_us(rig: RigParams, ticks: int) -> float:
    """mujoco.mj_step(m, d, substeps) per tick through the Python bindings, same floor forcing."""
    plant = Plant(rig, seed=0)
    m, d, nstep = plant.model, plant.data, rig.substeps
    force = plant.kernel_arrays()[3][PlantBlockRow.FLOOR_FORCE].tolist()
    qfrc, frame = d.qfrc_applied, int(PlantDof.FRAME_X)
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for n in range(ticks):
        qfrc[frame] = force[n % len(force)]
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


def loop_us(rig: RigParams, seconds: float, record_dir: Path | None, engine: str = "compiled",
            fixed: list[float] | None = None, make_controller=DSAController) -> float:
    """Full closed loop on Tr2 per tick, us (``engine`` of run_loop; recording to ``record_dir``).

    Only ``run_loop`` is timed; with recording, the recorder's one-off cost of opening and closing
    the file (ms) is appended to ``fixed``. make_controller(design): the controller (default the
    paper's DSAController).
    """
    plant = Plant(rig, seed=0)
    ctrl = make_controller(make_design())
    traj = tr2(t0_s=0.2)
    limits = LoopLimits.from_rig(rig)
    ticks = round(seconds * rig.fs_hz)
    run_loop(plant, ctrl, traj, 0.01, limits, engine=engine)  # kernels compiled (or loaded) first
    if record_dir is None:
        t0 = time.perf_counter()
        run_loop(plant, ctrl, traj, seconds, limits, engine=engine)
        return (time.perf_counter() - t0) / ticks * 1e6
    t_open = time.perf_counter()
    rec = Recorder(record_dir, "save", experiment="fast_positioning", blueprint="fig14_16", runs=("tr2",))
    run = rec.run("tr2")
    t0 = time.perf_counter()
    run_loop(plant, ctrl, traj, seconds, limits, recorder=run, engine=engine)
    t1 = time.perf_counter()
    rec.close()
    if fixed is not None:
        fixed.append((t0 - t_open + time.perf_counter() - t1) * 1e3)
    return (t1 - t0) / ticks * 1e6


def _steps(step, coef, state, x_f, r, r_d, r_dd):
    """Every tick's controller step alone, in a compiled loop; returns the sum of the commands."""
    acc = 0.0
    for n in range(x_f.shape[0]):
        status, u_f, u_c = step(coef, state, x_f[n], r[n], r_d[n], r_dd[n])
        acc += u_f + u_c + status
    return acc


#: the loop above taking the step as the compiled engine does (a first-class function, compiled once)
steps_first_class = njit(types.float64(STEP_TYPE, *([types.float64[::1]] * 6)), cache=True)(_steps)
#: and specialised on the step it is given (numba compiles the dispatcher's call in)
steps_inlined = njit(_steps)


def controller_ns(controllers, ticks: int, reps: int) -> dict[str, list[float]]:
    """ns per tick of each (name, step, controller, first_class) in ``controllers``: the step alone in a
    compiled loop over Tr2-like inputs (benchmarks/bench_controller.py), repetitions interleaved."""
    from benchmarks.bench_controller import inputs

    data = [np.asarray(a) for a in inputs(ticks, RigParams.default().fs_hz, 0)]
    out: dict[str, list[float]] = {name: [] for name, *_ in controllers}
    for _ in range(reps + 1):  # the first round compiles (or loads) every variant
        for name, step, ctrl, first_class in controllers:
            loop = steps_first_class if first_class else steps_inlined
            k = ctrl.controller_kernel()
            ctrl.reset(0.0)
            t0 = time.perf_counter()
            loop(step, k.coef, k.state, *data)
            out[name].append((time.perf_counter() - t0) / ticks * 1e9)
    return {name: v[1:] for name, v in out.items()}


def inlined_segment():
    """The compiled loop's segment specialised on the step it is given (numba inlines a dispatcher
    argument's call): the engine as it was before the controller became an argument. Not cached."""
    return njit(nogil=True)(compiled.run_segment.py_func)


def loop_inlined_us(rig: RigParams, seconds: float, segment) -> float:
    """:func:`loop_us` of DSAController, compiled, with ``segment`` in place of run_segment."""
    real = compiled.run_segment
    compiled.run_segment = segment
    try:
        return loop_us(rig, seconds, None)
    finally:
        compiled.run_segment = real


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


def substep_tradeoff(seconds: float) -> None:
    """Fidelity and speed for 1, 2, 4 substeps per tick (one repetition each)."""
    from benchmarks.bench_fidelity import fidelity

    rig0 = RigParams.default()
    ts_us = 1e6 / rig0.fs_hz
    print("\nsubsteps trade-off (fidelity test: <= 0.15 dB, <= 3.5 deg to 2 kHz; one repetition)")
    print("substeps  max|dB|  max|deg|  physics us/tick  loop+rec us/tick  RTF   ratio")
    with tempfile.TemporaryDirectory() as tmp:
        for sub in (1, 2, 4):
            rig = replace(rig0, substeps=sub)
            dm, dp, _ = fidelity(sub)
            bare = bare_physics_us(rig, round(seconds * rig.fs_hz))
            loop = loop_us(rig, seconds, Path(tmp) / f"s{sub}")
            print(f"{sub:8d}  {dm:7.3f}  {dp:8.2f}  {bare:15.2f}  {loop:16.2f}  {ts_us / loop:4.2f}  "
                  f"{loop / bare:5.2f}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--seconds", type=float, default=2.5, help="rig time per repetition, s")
    p.add_argument("--memory", action="store_true", help="also measure a 60 s run's peak memory")
    p.add_argument("--substeps", action="store_true", help="also show the substep trade-off")
    a = p.parse_args(argv)
    if a.reps < 1 or not a.seconds > 0:
        p.error("--reps must be >= 1 and --seconds > 0")
    rig = RigParams.default()
    ticks = round(a.seconds * rig.fs_hz)
    from examples.compiled_controller import make as make_example

    names = ("bare", "bare_py", "ctrl", "loop_py", "loop", "loop_rec", "rec_fixed_ms", "inlined", "bench",
             "example")
    rows: dict[str, list[float]] = {k: [] for k in names}
    t0 = time.perf_counter()
    segment = inlined_segment()
    loop_inlined_us(rig, 0.01, segment)  # compiled here, before timing
    compile_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.reps):
            rows["inlined"].append(loop_inlined_us(rig, a.seconds, segment))
            rows["bench"].append(loop_us(rig, a.seconds, None, make_controller=BenchmarkController))
            rows["example"].append(loop_us(rig, a.seconds, None, make_controller=make_example))
            rows["bare"].append(bare_physics_us(rig, ticks))
            rows["bare_py"].append(bare_physics_python_us(rig, ticks))
            rows["ctrl"].append(controller_us(ticks))
            rows["loop_py"].append(loop_us(rig, a.seconds, None, engine="python"))
            rows["loop"].append(loop_us(rig, a.seconds, None))
            rows["loop_rec"].append(loop_us(rig, a.seconds, Path(tmp) / f"r{i}", fixed=rows["rec_fixed_ms"]))
    ts_us = 1e6 / rig.fs_hz
    print(f"full DSA loop on Tr2, {a.seconds:g} s of rig time, {rig.substeps} substeps, {a.reps} repetitions")
    print("                                        median   (min - max)")
    print(f"bare physics, compiled mj_step us/tick {_fmt(rows['bare'])}")
    print(f"bare physics, Python mj_step us/tick   {_fmt(rows['bare_py'])}")
    print(f"controller step from Python us/tick    {_fmt(rows['ctrl'])}")
    print(f"full loop, Python engine us/tick       {_fmt(rows['loop_py'])}")
    print(f"full loop, compiled us/tick            {_fmt(rows['loop'])}")
    print(f"full loop, compiled + recording        {_fmt(rows['loop_rec'])}")
    rtf = [ts_us / x for x in rows["loop_rec"]]
    ratio = [loop / bare for loop, bare in zip(rows["loop_rec"], rows["bare"], strict=True)]
    rec_cost = [r / n - 1 for r, n in zip(rows["loop_rec"], rows["loop"], strict=True)]
    print(f"real-time factor (compiled + rec.)     {_fmt(rtf)}   target >= 5")
    rtf_all = [ts_us / (x + f * 1e3 / ticks)
               for x, f in zip(rows["loop_rec"], rows["rec_fixed_ms"], strict=True)]
    print(f"  the same with opening/closing the file {_fmt(rtf_all)}")
    print(f"overhead ratio loop+rec / physics      {_fmt(ratio)}   target <= 1.5")
    print(f"recording cost (fraction)              {_fmt(rec_cost)}   target <= 0.10")
    print(f"recording open + close, once, ms       {_fmt(rows['rec_fixed_ms'])}   (not in the above)")
    print(f"physics alone caps the RTF at          {ts_us / statistics.median(rows['bare']):8.2f}")
    import examples.compiled_controller as example

    design = make_design()
    ns = controller_ns([("DSAController, fused.step inlined", fused.step, DSAController(design), False),
                        ("DSAController, first-class step", fused.step, DSAController(design), True),
                        ("BenchmarkController, first-class", fused.step, BenchmarkController(design), True),
                        ("examples/compiled_controller", example.step, example.make(design), True)],
                       max(10 * ticks, 200_000), a.reps)
    print("\nthe controller step alone in a compiled loop, ns/tick")
    for name, v in ns.items():
        print(f"{name:<38s} {_fmt(v)}")
    names = list(ns)
    for name, num, den, target in (("first-class / inlined", names[1], names[0], ""),
                                   ("example / DSAController", names[3], names[1], "   target <= 1.2"),
                                   ("example / BenchmarkController", names[3], names[2], "   target <= 1.2")):
        print(f"{name:<38s} {_fmt([x / y for x, y in zip(ns[num], ns[den], strict=True)])}{target}")
    print("\nthe controller in the full compiled loop (no recording), us/tick")
    print(f"DSAController, fused.step inlined      {_fmt(rows['inlined'])}   (before; compiled in "
          f"{compile_s:.1f} s)")
    print(f"DSAController, first-class step        {_fmt(rows['loop'])}   (what runs)")
    print(f"BenchmarkController, first-class step  {_fmt(rows['bench'])}")
    print(f"examples/compiled_controller           {_fmt(rows['example'])}")
    for name, num, den, target in (("first-class / inlined", "loop", "inlined", ""),
                                   ("example / DSAController", "example", "loop", "   target <= 1.2"),
                                   ("example / BenchmarkController", "example", "bench", "   target <= 1.2")):
        ratio = [x / y for x, y in zip(rows[num], rows[den], strict=True)]
        print(f"{name:<38s} {_fmt(ratio)}{target}")
    if a.memory:
        print(f"peak memory, 60 s with recording       {peak_memory_mib(60.0):8.1f} MiB   target < 1024")
    if a.substeps:
        substep_tradeoff(a.seconds)


if __name__ == "__main__":
    main()
