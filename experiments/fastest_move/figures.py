"""Figures of ``fastest_move``: Fig. 14's layout for best / Tr1 / Tr2, and the Pareto fronts."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from dsa_mj.loop import LoopResult
from dsa_mj.record import ERROR_FINE_ZOOM_M, ERROR_ZOOM_M
from experiments.common import RunContext
from experiments.fast_positioning import BANDS_M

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
    """Fig. 14 rows for each run (columns): r (mm), r - x_f (um, then nm at three magnifications),
    x_f - x_c (mm), u_c (V); time from the start of the move (ms)."""
    names = [n for n in trajs if n in runs]
    zooms_nm = (4 * ERROR_ZOOM_M * 1e9, ERROR_ZOOM_M * 1e9, ERROR_FINE_ZOOM_M * 1e9)
    fig, axes = plt.subplots(7, len(names), figsize=(4.2 * len(names), 15), sharex="col", squeeze=False)
    stroke_mm = ctx.params.fine.stroke_m * 1e3
    for col, name in enumerate(names):
        res, traj = runs[name], trajs[name]
        t_ms = (res.t - traj.t0_s) * 1e3
        rows = [(res["r"] * 1e3, "r (mm)"), (res["e"] * 1e6, "r - x_f (um)")]
        rows += [(res["e"] * 1e9, f"r - x_f (nm), +-{z:g}") for z in zooms_nm]
        rows += [(res["rel"] * 1e3, "x_f - x_c (mm)"), (res["u_c"], "u_c (V)")]
        for row, (y, label) in enumerate(rows):
            ax = axes[row, col]
            ax.plot(t_ms, y, COLOURS.get(name, "k") + "-", lw=0.5)
            ax.axvline(traj.duration_s * 1e3, color="k", ls="--", lw=0.5)
            ax.set_ylabel(label, fontsize=8)
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
            ax.set_title(f"({'abcdefg'[row]}) {traj.name}", fontsize=8)
        for row, z in enumerate(zooms_nm, start=2):
            axes[row, col].set_ylim(-z, z)
            for band in BANDS_M.values():
                for sign in (1, -1):
                    axes[row, col].axhline(sign * band * 1e9, color="k", ls=":", lw=0.6)
        axes[5, col].set_ylim(-stroke_mm, stroke_mm)
        axes[6, col].set_xlabel("time from the start of the move (ms); dashed: arrival")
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
