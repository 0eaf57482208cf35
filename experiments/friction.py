"""Fig. 6: the roller bearings' breakaway friction, 200 push tests at different positions.

The paper's procedure (Sec. 3.4): motor off, the carriage pushed through a force gauge, the force
at the moment it starts sliding recorded, 200 times at different positions. Here the push is a
force ramp on the simulated carriage (dsa_mj.identification.simulated.breakaway_force) at the 200 knots of the
seeded friction map, on the full rig (floor vibration on). The map's knot values are built to
have the paper's statistics (dsa_mj/sim/friction.py); what this experiment measures is that the
simulated bearing breaks away at them: stick, elastic pre-sliding, then slip.

On a lab rig (``--rig HOST:PORT --arm``, :func:`run_on_rig`) there is no force gauge: the friction
along the rail is read from the motor's own force in slow moves out and back, the breakaway from
starts (dsa_mj.identification.friction says how this differs from the push test; the two are
checked against each other on the simulated rig in tests/test_identification.py).
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from dsa_mj import paper
from dsa_mj.identification.friction import FrictionPlan, breakaway_starts, friction_map
from dsa_mj.identification.session import Envelope
from dsa_mj.identification.simulated import breakaway_force
from dsa_mj.units import axis_scale
from experiments.common import Check, Result, RunContext, within_rel
from experiments.on_rig import identification_session, not_evaluated, on_rig, rig_note
from experiments.registry import Experiment, Row

EXPERIMENT = Experiment(
    paper="Fig. 6",
    description="Breakaway friction of the coarse roller bearings from 200 push tests",
    blueprint="fig6",
    rows=(Row("friction_histogram", "friction histogram", "7.7-40.2 N, 19.0, 6.1 N"),),
)

#: the stretch of the travel a smoke run maps on a lab rig, m
SMOKE_TRAVEL_M = (0.03, 0.07)
#: the histogram's bins for Fig. 6's range (7.7-40.2 N), N: edges 5, 7.5, ..., 42.5
FIG6_BINS_N = np.arange(5.0, 45.0, 2.5)


def histogram_bins(forces_N: np.ndarray) -> np.ndarray:
    """Fig. 6's bins (FIG6_BINS_N) if they hold every force, else bins of 2.5 N x an integer that
    cover them all (a rig with another friction range, e.g. 100-250 N: 15 N wide)."""
    lo, hi = float(np.min(forces_N)), float(np.max(forces_N))
    if FIG6_BINS_N[0] <= lo and hi < FIG6_BINS_N[-1]:
        return FIG6_BINS_N
    width = 2.5 * math.ceil((hi - lo) / (FIG6_BINS_N[-1] - FIG6_BINS_N[0]) + 1e-12)
    start = width * math.floor(lo / width)
    return start + width * np.arange(math.floor((hi - start) / width) + 2)


def log_histogram(rec, forces_N: np.ndarray) -> None:
    """Fig. 6's histogram as the series ``breakaway``: the count of forces in each bin of
    :func:`histogram_bins` against the bin's centre (N)."""
    counts, edges = np.histogram(forces_N, bins=histogram_bins(forces_N))
    rec.log_series("breakaway", 0.5 * (edges[1:] + edges[:-1]), counts, ("count",), x_label="F",
                   x_unit="N", y_unit="count")


def _stat_checks(stats: dict[str, float], note: str) -> list[Check]:
    target = paper.FRICTION_STATS
    return [Check("friction_histogram", f"breakaway {key[:-2]}", target[key], stats[key], "N", "5 %",
                  within_rel(stats[key], target[key], 0.05), note=note)
            for key in ("min_N", "max_N", "mean_N", "std_N")]


def run_on_rig(ctx: RunContext) -> Result:
    """Fig. 6 on a lab rig, through its interface (experiments/on_rig.py): no force gauge there, so
    the friction along the rail comes from the motor's own force in slow constant-velocity moves out
    and back (dsa_mj.identification.friction: K_ac u_c - m_c x_c'', the direction-independent part
    removed), and the breakaway from starts at a few positions. K_ac and m_c are the known model's."""
    known = ctx.design_params
    K_ac, m_c = known.coarse.K_ac_N_per_V, known.coarse.m_c_kg
    plan = FrictionPlan(speed_m_per_s=0.05, starts=2) if ctx.smoke else FrictionPlan()
    envelope = Envelope(travel_m=SMOKE_TRAVEL_M) if ctx.smoke else Envelope()
    with identification_session(ctx, envelope) as session:
        fmap = breakaway_starts(session, friction_map(session, K_ac, m_c, plan), plan)
    stats = {"n": int(fmap.friction_N.size), "min_N": fmap.min_N, "max_N": fmap.max_N, "mean_N": fmap.mean_N,
             "std_N": fmap.std_N}
    target = paper.FRICTION_STATS
    tests = Check("friction_histogram", "tests", target["n"], stats["n"], "-", "equal", False)
    checks = [not_evaluated(tests, "not evaluated on a lab rig: its friction is mapped along the rail "
                                   f"({stats['n']} positions {plan.grid_m * 1e3:g} mm apart), not pushed")]
    checks += _stat_checks(stats, "on a lab rig: the sliding friction along the rail from the motor force "
                                  "(not the push test's breakaway) compared with Fig. 6")
    gauge = Check("friction_histogram", "push test reads the mapped breakaway force",
                  "the force at slip onset", None, "-", "< 5 % at every position", False)
    checks.append(not_evaluated(gauge))
    if ctx.draws_figures:
        _figure(ctx, fmap.friction_N, fmap.x_m, "sliding friction along the rail (motor force)")
    with ctx.recorder() as rec:
        log_histogram(rec, fmap.friction_N)
        rec.log_series("friction_map", fmap.x_m, np.column_stack((fmap.friction_N, fmap.g_N)),
                       ("friction", "direction_independent"), x_label="x_c", x_unit="m", y_unit="N",
                       x_display=axis_scale("position"))
    sim = dict(stats)
    sim.update({
        "map": {"x_m": fmap.x_m, "friction_N": fmap.friction_N, "g_N": fmap.g_N},
        "g_rms_N": float(np.sqrt(np.mean(fmap.g_N**2))),
        "starts": {"x_m": fmap.start_x_m, "breakaway_N": fmap.breakaway_N,
                   "sliding_there_N": fmap.sliding_at_starts_N},
        "breakaway_to_sliding": fmap.breakaway_to_sliding,
        "speed_m_per_s": plan.speed_m_per_s,
        "known": {"K_ac_N_per_V": K_ac, "m_c_kg": m_c},
        "rig_time_s": session.rig_time_s,
    })
    notes = [rig_note(ctx, f"the carriage driven out and back over {fmap.x_m[0] * 1e3:.0f}-"
                           f"{fmap.x_m[-1] * 1e3:.0f} mm at {plan.speed_m_per_s * 1e3:g} mm/s by a PID on "
                           "x_c; friction(x) = half the difference of K_ac u_c - m_c x_c'' out and back "
                           f"(the sliding, Coulomb, level), and the breakaway at {plan.starts} starts from "
                           "rest. Unlike the paper's push test (motor off, a force gauge, the static "
                           "breakaway), this reads the sliding friction through K_ac (a K_ac error scales "
                           "it): on a rig with a Stribeck drop breakaway_to_sliding exceeds 1")]
    if ctx.smoke:
        notes.append(f"smoke mode: {SMOKE_TRAVEL_M[0] * 1e3:g}-{SMOKE_TRAVEL_M[1] * 1e3:g} mm of the travel, "
                     f"{plan.starts} starts")
    return Result(sim=sim, checks=checks, notes=notes)


def run(ctx: RunContext) -> Result:
    if on_rig(ctx):
        return run_on_rig(ctx)
    plant = ctx.make_plant()
    positions = plant.friction_map.x_knots
    if ctx.smoke:
        positions = positions[:: max(1, len(positions) // 20)]
    mapped = np.array([plant.friction_map.breakaway_N(x) for x in positions])
    measured = np.empty(len(positions))
    push_limit_N = ctx.params.coarse_force_N  # the gauge pushes up to the force the motor could
    for i, x in enumerate(positions):
        if i % 50 == 0:
            ctx.progress(f"push test {i + 1}/{len(positions)} at x_c = {x * 1e3:.1f} mm")
        measured[i] = breakaway_force(plant, float(x), f_limit_N=push_limit_N)
    if not np.all(np.isfinite(measured)):
        raise RuntimeError(f"a push test did not break the carriage away by {push_limit_N:g} N, the motor's "
                           "force (check_consistency keeps every breakaway below it)")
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
    checks += _stat_checks(stats, built_in)
    checks.append(Check("friction_histogram", "push test reads the mapped breakaway force",
                        "the force at slip onset", float(np.max(np.abs(rel_err))), "-",
                        "< 5 % at every position", bool(np.max(np.abs(rel_err)) < 0.05), kind="percent"))
    if ctx.draws_figures:
        _figure(ctx, measured, positions)
    with ctx.recorder() as rec:
        log_histogram(rec, measured)
        rec.log_series("breakaway_map", positions, np.column_stack((measured, mapped)),
                       ("measured", "map"), x_label="x_c", x_unit="m", y_unit="N",
                       x_display=axis_scale("position"))
    sim = dict(stats)
    sim["gauge_error_vs_map_max_rel"] = float(np.max(np.abs(rel_err)))
    sim["gauge_error_vs_map_mean_rel"] = float(np.mean(rel_err))
    notes = ["The map's knot values are quantiles of a Beta law with the paper's bounds, mean and std "
             "(by construction); the numbers above are what the simulated push test reads, which adds "
             "the gauge's onset-detection bias (gauge_error_vs_map_*)."]
    if ctx.smoke:
        notes.append("smoke mode: 20 positions instead of 200")
    return Result(sim=sim, checks=checks, notes=notes)


def _figure(ctx: RunContext, measured: np.ndarray, positions: np.ndarray, what: str = "") -> None:
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.hist(measured, bins=histogram_bins(measured), color="tab:blue", edgecolor="k")
    a.set_xlabel(f"{what or 'breakaway friction'} [N]")
    a.set_ylabel("count")
    a.set_title(f"Fig. 6: {len(measured)} " + ("positions along the rail" if what else "push tests"))
    scale, unit = axis_scale("position")
    b.plot(positions * scale, measured, "b.-", lw=0.5)
    b.set_xlabel(f"carriage position x_c [{unit}]")
    b.set_ylabel(f"{what or 'breakaway friction'} [N]")
    b.set_title("measured on the lab rig" if what else "friction map along the rail (seeded)")
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig6_friction.png", dpi=110)
    plt.close(fig)

