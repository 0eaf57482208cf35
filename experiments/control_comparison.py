"""Fig. 13: slow positioning (Tr3, 100 mm minimum jerk in 5 s), the proposed control against the benchmark.

Both controllers share the fine part (tamed PID, feedforward, decoupling); the coarse actuator is
driven by the SMC (Fig. 12(a), :class:`DSAController`) or by the master-slave lead-lag with
feedforward (Fig. 12(b), :class:`BenchmarkController`). The paper (Sec. 5.2) finds r - x_f below
+-100 nm for both, and x_f - x_c almost 80 % smaller with the SMC, the lead-lag's close to the
+-1 mm stroke. r - x_f is what the control interferometer measures; x_f - x_c is the difference of
the two interferometers (the simulation's true positions, both measured from the frame).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from dsa_mj import paper
from dsa_mj.control.dsa import BenchmarkController, DSAController
from dsa_mj.loop import LoopResult
from dsa_mj.measure import timedomain
from dsa_mj.record import FIG13_ERROR_RANGE_M, STROKE_RANGE_M
from dsa_mj.trajectory.moves import Trajectory, tr3
from dsa_mj.units import quantity
from experiments.common import Check, Result, RunContext
from experiments.plotting import plot_signal, set_time_axis
from experiments.registry import Claim, Experiment, Row

EXPERIMENT = Experiment(
    paper="Fig. 13",
    description="Tr3 (100 mm, 5 s minimum jerk): SMC (proposed) vs lead-lag (benchmark) on the coarse "
                "actuator",
    runs=("smc", "leadlag"),
    dynamic=True,
    blueprint="fig13",
    rows=(Row("tr3_error_in_motion", "Tr3 error in motion", "< +-100 nm, both"),
          Row("tr3_relative", "Tr3 x_f - x_c", "SMC ~80 % smaller; lead-lag near +-1 mm")),
    claims=(Claim("Tr3 error in motion < +-100 nm (both controllers)", rows=("tr3_error_in_motion",)),
            Claim("x_f - x_c ~80 % smaller with the SMC (>= 70 %), lead-lag near +-1 mm, both runs complete",
                  rows=("tr3_relative",))),
)

REL_REDUCTION_MIN = 0.70  # docs/design.md §6
LEADLAG_REL_MIN_M = 0.5e-3  # docs/design.md §6: the lead-lag's x_f - x_c "close to the stroke limit"

T0_S = 0.5  # the move starts after 0.5 s at rest
TAIL_S = 0.5  # and the record goes on 0.5 s after arrival
SMOKE_T0_S = 0.02
SMOKE_DURATION_S = 0.2
CONTROLLERS = {"smc": DSAController, "leadlag": BenchmarkController}  # one per declared run
LABELS = {"smc": "SMC (proposed)", "leadlag": "lead-lag (benchmark)"}


def summarise(res: LoopResult) -> dict:
    """{max_abs_error_m, max_abs_rel_m} over the whole record (m), and how the run ended."""
    return {"max_abs_error_m": timedomain.max_abs(res["e"]), "max_abs_rel_m": timedomain.max_abs(res["rel"]),
            "stop": res.reason.value, "duration_s": res.ticks / res.fs}


def run(ctx: RunContext) -> Result:
    t0 = SMOKE_T0_S if ctx.smoke else T0_S
    traj = tr3(t0_s=t0)
    duration = SMOKE_DURATION_S if ctx.smoke else traj.t_end_s + TAIL_S
    runs: dict[str, LoopResult] = {}
    with ctx.recorder(trajectory=traj.name, t0_s=t0, duration_s=duration) as rec:
        for name in EXPERIMENT.runs:
            ctx.progress(f"{LABELS[name]}: {traj.name}, {duration:.2f} s")
            runs[name] = ctx.simulate(CONTROLLERS[name], traj, duration, recorder=rec.run(name))
    sim: dict = {name: summarise(res) for name, res in runs.items()}
    sim["rel_reduction"] = 1.0 - sim["smc"]["max_abs_rel_m"] / sim["leadlag"]["max_abs_rel_m"]
    sim["t0_s"], sim["duration_s"] = t0, duration

    bound = paper.TR3_ERROR_BOUND_M
    below = f"< {quantity(bound, 'error')}"
    checks = [Check("tr3_error_in_motion", f"Tr3 error in motion, {LABELS[n]}", below,
                    sim[n]["max_abs_error_m"], "m", below,
                    sim[n]["max_abs_error_m"] < bound)
              for n in runs]
    checks.append(Check("tr3_relative", "Tr3 x_f - x_c reduction by the SMC", paper.TR3_REL_REDUCTION,
                        sim["rel_reduction"], "-", f">= {quantity(REL_REDUCTION_MIN, 'percent')}",
                        sim["rel_reduction"] >= REL_REDUCTION_MIN, kind="percent"))
    checks.append(Check("tr3_relative", "Tr3 x_f - x_c, lead-lag (near the +-1 mm stroke)",
                        f"~{quantity(paper.FINE_STROKE_M, 'relative')}", sim["leadlag"]["max_abs_rel_m"], "m",
                        f">= {quantity(LEADLAG_REL_MIN_M, 'relative')}",
                        sim["leadlag"]["max_abs_rel_m"] >= LEADLAG_REL_MIN_M,
                        note="the benchmark lead-lag here (15 Hz crossover, 50 deg margin, lag boost 10 "
                             "against friction) tracks better than the paper's, which sat near the stroke"))
    for n, res in runs.items():
        checks.append(Check("tr3_relative", f"Tr3 run completes, {LABELS[n]}", "completed", res.reason.value,
                            "-", "no stop", res.completed, note=res.message))
    notes = []
    if ctx.smoke:
        notes.append(f"smoke mode: {duration:.2f} s of a 5 s move; the checks are for the full run only")
    if ctx.draws_figures:
        _figure(ctx, runs, traj)
    return Result(sim=sim, checks=checks, notes=notes)


def _figure(ctx: RunContext, runs: dict[str, LoopResult], traj: Trajectory) -> None:
    """Fig. 13: (a) r, (b)(c) r - x_f at the paper's +-100 nm (wider if a run exceeds it), (d) x_f -
    x_c against the +-1 mm stroke."""
    fig, axes = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    smc = runs["smc"]
    plot_signal(axes[0], smc.t, smc["r"], "position", "r", "k-")
    axes[0].set_title(f"Fig. 13: {traj.name}, 100 mm minimum jerk in {traj.duration_s:g} s")
    for ax, (name, res) in zip(axes[1:3], runs.items(), strict=True):
        plot_signal(ax, res.t, res["e"], "error", "r - x_f", "b-" if name == "smc" else "r-", lw=0.5,
                    range_m=FIG13_ERROR_RANGE_M, clip=False, bands_m=(paper.TR3_ERROR_BOUND_M,))
        ax.set_title(f"({'bc'[list(runs).index(name)]}) {LABELS[name]}", fontsize=9)
    for name, res in runs.items():
        plot_signal(axes[3], res.t, res["rel"], "relative", "x_f - x_c", "b-" if name == "smc" else "r--",
                    label=LABELS[name], range_m=STROKE_RANGE_M, clip=False)
    axes[3].set_title("(d) relative distance, two interferometers (the axis spans the +-1 mm stroke)",
                      fontsize=9)
    axes[3].legend(fontsize=8)
    set_time_axis(axes[3])
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig13_control_comparison.png", dpi=110)
    plt.close(fig)

