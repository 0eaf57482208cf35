"""Figures of ``fastest_move``: Fig. 14's layout for best / Tr1 / Tr2, and the Pareto fronts."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from dsa_mj.loop import LoopResult
from dsa_mj.record import FIG14_ERROR_RANGE_M, FIG14_STATIC_RANGE_M, STROKE_RANGE_M
from experiments.common import RunContext
from experiments.fast_positioning import BANDS_M
from experiments.plotting import plot_signal

COLOURS = {"best": "g", "tr1": "b", "tr2": "r"}
REJECTED_MARKERS = {
    "force": "v",
    "speed": ">",
    "stroke": "^",
    "static": "s",
    "run stopped": "x",
    "not settled": "d",
}


def fig14(ctx: RunContext, runs: dict[str, LoopResult], trajs: dict) -> None:
    """Fig. 14 rows for each run (columns), in the units people read (experiments/plotting.py): r,
    r - x_f (whole, then magnified three times with Table 2's bands), x_f - x_c on the stroke, u_c;
    time from the start of the move (ms)."""
    names = [n for n in trajs if n in runs]
    ranges_m = (4 * FIG14_ERROR_RANGE_M, FIG14_ERROR_RANGE_M, FIG14_STATIC_RANGE_M)
    fig, axes = plt.subplots(7, len(names), figsize=(4.2 * len(names), 15), sharex="col", squeeze=False)
    for col, name in enumerate(names):
        res, traj = runs[name], trajs[name]
        t_ms = (res.t - traj.t0_s) * 1e3
        style = COLOURS.get(name, "k") + "-"
        plot_signal(axes[0, col], t_ms, res["r"], "position", "r", style, lw=0.5)
        plot_signal(axes[1, col], t_ms, res["e"], "error", "r - x_f", style, lw=0.5)
        for row, range_m in enumerate(ranges_m, start=2):
            plot_signal(axes[row, col], t_ms, res["e"], "error", "r - x_f", style, lw=0.5,
                        range_m=range_m, bands_m=tuple(BANDS_M.values()))
        plot_signal(axes[5, col], t_ms, res["rel"], "relative", "x_f - x_c", style, lw=0.5,
                    range_m=STROKE_RANGE_M, clip=False)
        plot_signal(axes[6, col], t_ms, res["u_c"], "voltage", "u_c", style, lw=0.5)
        for row in range(7):
            ax = axes[row, col]
            ax.axvline(traj.duration_s * 1e3, color="k", ls="--", lw=0.5)
            ax.set_title(f"({'abcdefg'[row]}) {traj.name}", fontsize=8)
        axes[6, col].set_xlabel("time from the start of the move [ms]; dashed: arrival")
    fig.suptitle("Fig. 14 layout: the fastest move found vs Tr1 vs Tr2 (first evaluation seed)")
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig14_fastest_vs_tr1_tr2.png", dpi=90)
    plt.close(fig)


def pareto(ctx: RunContext, found, fronts: dict, best) -> None:
    """Worst-tuning-seed +-10 nm positioning time against peak coarse force and against jerk: every
    candidate (rejected ones by the limit that bound), the Pareto fronts, the best."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=True)
    costs = (
        ("max_force_N", "peak coarse force, worst tuning seed (N)", False),
        (None, "jerk limit (m/s$^3$)", True),
    )
    for ax, (key, label, logx), front in zip(axes, costs, (fronts[0], fronts[1]), strict=True):

        def x(c, key=key):
            return c.worst(key) if key else c.limits.j_max_m_per_s3

        feas = [c for c in found.candidates if c.feasible]
        ax.plot(
            [x(c) for c in feas],
            [c.worst("positioning_10nm_s") * 1e3 for c in feas],
            "o",
            color="0.4",
            ms=3,
            label="feasible",
        )
        pruned = [c for c in found.candidates if c.pruned]
        ax.plot(
            [x(c) for c in pruned],
            [c.worst("positioning_10nm_s") * 1e3 for c in pruned],
            ".",
            color="0.75",
            ms=3,
            label="pruned behind the best (lower bounds)",
        )
        for why, marker in REJECTED_MARKERS.items():
            rej = [c for c in found.candidates if c.rejected.startswith(why)]
            if rej:
                ax.plot(
                    [x(c) for c in rej],
                    [c.move_s * 1e3 for c in rej],
                    marker,
                    mfc="none",
                    color="m",
                    ms=4,
                    label=f"rejected: {why} (move time)",
                )
        ax.plot(
            [x(c) for c in front],
            [c.worst("positioning_10nm_s") * 1e3 for c in front],
            "b.-",
            label="Pareto front",
        )
        if best is not None:
            ax.plot([x(best)], [best.worst("positioning_10nm_s") * 1e3], "r*", ms=12, label="best")
        if key == "max_force_N":
            ax.axvline(ctx.params.coarse.F_max_N, color="k", ls=":", lw=0.8)
        if logx:
            ax.set_xscale("log")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("+-10 nm positioning, worst tuning seed (ms)")
    axes[0].legend(fontsize=7)
    fig.suptitle("fastest_move: positioning time vs peak coarse force and jerk (tuning seeds)")
    fig.tight_layout()
    fig.savefig(ctx.figures / "pareto.png", dpi=100)
    plt.close(fig)
