"""Fig. 6: the roller bearings' breakaway friction, 200 push tests at different positions.

The paper's procedure (Sec. 3.4): motor off, the carriage pushed through a force gauge, the force
at the moment it starts sliding recorded, 200 times at different positions. Here the push is a
force ramp on the simulated carriage (dsa_mj.identify.breakaway_force) at the 200 knots of the
seeded friction map, on the full rig (floor vibration on). The map's knot values are built to
have the paper's statistics (dsa_mj/friction.py); what this experiment measures is that the
simulated bearing breaks away at them: stick, elastic pre-sliding, then slip.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from dsa_mj import paper
from dsa_mj.identify import breakaway_force
from experiments.common import Check, Result, RunContext, main_for, within_rel
from experiments.registry import SUITE, Experiment, Row

EXPERIMENT = SUITE.add(Experiment(
    name="friction",
    paper="Fig. 6",
    description="Breakaway friction of the coarse roller bearings from 200 push tests",
    blueprint="fig6",
    rows=(Row("friction_histogram", "friction histogram", "7.7-40.2 N, 19.0, 6.1 N"),),
))


def run(ctx: RunContext) -> Result:
    ctx.require_simulation()
    plant = ctx.make_plant()
    positions = plant.friction_map.x_knots
    if ctx.smoke:
        positions = positions[:: max(1, len(positions) // 20)]
    mapped = np.array([plant.friction_map.breakaway_N(x) for x in positions])
    measured = np.empty(len(positions))
    for i, x in enumerate(positions):
        if i % 50 == 0:
            ctx.progress(f"push test {i + 1}/{len(positions)} at x_c = {x * 1e3:.1f} mm")
        measured[i] = breakaway_force(plant, float(x))
    if not np.all(np.isfinite(measured)):
        raise RuntimeError("a push test did not break the carriage away by 100 N")
    stats = {
        "n": len(measured),
        "min_N": float(measured.min()),
        "max_N": float(measured.max()),
        "mean_N": float(measured.mean()),
        "std_N": float(measured.std(ddof=1)),
    }
    rel_err = measured / mapped - 1
    target = paper.FRICTION_STATS
    checks = [Check("friction_histogram", "tests", target["n"], stats["n"], "-", "equal",
                    stats["n"] == target["n"])]
    built_in = ("the map's knot values are the quantiles of a Beta law with the paper's bounds, mean and "
                "std: this row checks that the push test reads them back, not the statistics themselves")
    for key in ("min_N", "max_N", "mean_N", "std_N"):
        checks.append(Check("friction_histogram", f"breakaway {key[:-2]}", target[key], stats[key], "N",
                            "5 %", within_rel(stats[key], target[key], 0.05), note=built_in))
    checks.append(Check("friction_histogram", "push test reads the mapped breakaway force",
                        "the force at slip onset", float(np.max(np.abs(rel_err))), "-",
                        "< 5 % at every position", bool(np.max(np.abs(rel_err)) < 0.05)))
    _figure(ctx, measured, positions)
    with ctx.recorder() as rec:
        counts, edges = np.histogram(measured, bins=np.arange(5.0, 45.0, 2.5))
        rec.log_series("breakaway", 0.5 * (edges[1:] + edges[:-1]), counts, ("count",), x_label="F",
                       x_unit="N", y_unit="-")
        rec.log_series("breakaway_map", positions, np.column_stack((measured, mapped)),
                       ("measured", "map"), x_label="x_c", x_unit="m", y_unit="N")
    sim = dict(stats)
    sim["gauge_error_vs_map_max_rel"] = float(np.max(np.abs(rel_err)))
    sim["gauge_error_vs_map_mean_rel"] = float(np.mean(rel_err))
    notes = ["The map's knot values are quantiles of a Beta law with the paper's bounds, mean and std "
             "(by construction); the numbers above are what the simulated push test reads, which adds "
             "the gauge's onset-detection bias (gauge_error_vs_map_*)."]
    if ctx.smoke:
        notes.append("smoke mode: 20 positions instead of 200")
    return Result(sim=sim, checks=checks, notes=notes)


def _figure(ctx: RunContext, measured: np.ndarray, positions: np.ndarray) -> None:
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.hist(measured, bins=np.arange(5.0, 45.0, 2.5), color="tab:blue", edgecolor="k")
    a.set_xlabel("breakaway friction (N)")
    a.set_ylabel("count")
    a.set_title(f"Fig. 6: {len(measured)} push tests")
    b.plot(positions * 1e3, measured, "b.-", lw=0.5)
    b.set_xlabel("carriage position x_c (mm)")
    b.set_ylabel("breakaway friction (N)")
    b.set_title("friction map along the rail (seeded)")
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig6_friction.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main_for("friction")
