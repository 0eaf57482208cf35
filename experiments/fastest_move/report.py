"""The checks, notes and closing lines of ``fastest_move`` (experiments/fastest_move/__init__.py):
the study's targets on ``sim.best``, the tables of the README and of ``--learn``, where the time goes
in words."""

from __future__ import annotations

import math
import os

from dsa_mj import paper
from dsa_mj.trajectory.moves import TRAVEL_DISTANCE_M
from dsa_mj.units import quantity, spread
from experiments import fast_positioning as fp
from experiments.common import Check, RunContext
from experiments.fastest_move import learned as fl
from experiments.fastest_move import search as fs

# Targets of the study, s
TARGET_10NM_MEDIAN_S = 0.300
TARGET_10NM_EVERY_S = 0.320
TARGET_30NM_MEDIAN_S = 0.290
WALL_TIME_MAX_S = 180.0
LEARN_WALL_TIME_MAX_S = 900.0  # with --learn: 7 moves x 5 rigs x 12 trials of 2.5 s more
#: shaping "pays" if it lowers the objective by more than this, s: half a period of the 240 Hz
#: frame ring, by which a settling time jumps when one excursion more or less leaves the band
SHAPING_PAYS_S = 2e-3


def _worst(s: dict | None, key: str) -> float:
    vals = s["per_seed"][key] if s else []
    return max(vals) if vals and all(math.isfinite(v) for v in vals) else math.nan


def checks(ctx: RunContext, sim: dict, margins: fs.Margins) -> list[Check]:
    b = sim.get("best")
    med = (lambda k: b[k]) if b else (lambda k: math.nan)
    n = len(set(b["per_seed"]["seed"])) if b else len(sim["evaluation_seeds"])
    learned = "learn" in sim
    wall_max = LEARN_WALL_TIME_MAX_S if learned else WALL_TIME_MAX_S
    pp = b["per_seed"]["static_pp_m"] if b else []
    stops = b["per_seed"]["stop"] if b else ["no feasible candidate"]
    lock_lost = any(fp.lost_lock(s) for s in stops)
    v_lock = quantity(ctx.params.sensor.v_max_m_per_s, "velocity")
    checks = [
        Check(
            None,
            "best: +-10 nm positioning, median",
            TARGET_10NM_MEDIAN_S,
            med("positioning_10nm_s"),
            "s",
            f"<= {quantity(TARGET_10NM_MEDIAN_S, 'time')}",
            med("positioning_10nm_s") <= TARGET_10NM_MEDIAN_S,
        ),
        Check(
            None,
            f"best: +-10 nm positioning, every evaluation seed ({n})",
            TARGET_10NM_EVERY_S,
            _worst(b, "positioning_10nm_s"),
            "s",
            f"max <= {quantity(TARGET_10NM_EVERY_S, 'time')}",
            _worst(b, "positioning_10nm_s") <= TARGET_10NM_EVERY_S,
        ),
        Check(
            None,
            "best: +-30 nm positioning, median",
            TARGET_30NM_MEDIAN_S,
            med("positioning_30nm_s"),
            "s",
            f"<= {quantity(TARGET_30NM_MEDIAN_S, 'time')}",
            med("positioning_30nm_s") <= TARGET_30NM_MEDIAN_S,
        ),
        Check(
            None,
            "best: static r - x_f (pp), every seed",
            paper.STATIC_PP_M,
            max(pp) if pp else math.nan,
            "m",
            f"<= {quantity(margins.static_pp_m, 'error')}",
            bool(pp) and all(margins.static_ok(p) for p in pp),
        ),
        Check(
            None,
            f"best: speed of x_f, every seed (lock at {v_lock})",
            f"< {v_lock}",
            _worst(b, "max_speed_m_per_s"),
            "m/s",
            f"<= {quantity(margins.speed_m_per_s, 'velocity')} (margin)",
            _worst(b, "max_speed_m_per_s") <= margins.speed_m_per_s and not lock_lost,
            note=fp.LOCK_LOSS_NOTE if lock_lost else "",
        ),
        Check(
            None,
            "best: peak coarse force, every seed",
            f"<= {quantity(ctx.params.coarse.F_max_N, 'force')}",
            _worst(b, "max_force_N"),
            "N",
            f"<= {quantity(margins.force_N, 'force')} (margin)",
            _worst(b, "max_force_N") <= margins.force_N,
        ),
        Check(
            None,
            "best: x_f - x_c, every seed",
            f"within +-{quantity(ctx.params.fine.stroke_m, 'relative')}",
            _worst(b, "max_abs_rel_m"),
            "m",
            f"<= {quantity(margins.rel_m, 'relative')} (margin)",
            _worst(b, "max_abs_rel_m") <= margins.rel_m,
        ),
        Check(
            None,
            "best: no end-stop contact, every run completes",
            "completed",
            stops,
            "-",
            "all completed",
            all(s == "completed" for s in stops),
        ),
        Check(
            None,
            f"{ctx.name} wall time on this machine",
            wall_max,
            sim["wall_time_s"],
            "s",
            f"< {quantity(wall_max, 'time')}" + (" (with --learn)" if learned else ""),
            sim["wall_time_s"] < wall_max,
            note=f"1-min load average {sim['load_average_1min'][0]:.1f} -> {sim['load_average_1min'][1]:.1f} "
            f"on {os.cpu_count()} cores",
        ),
    ]
    if learned:
        checks.append(_learning_check(sim))
    for name in ("tr1", "tr2"):
        checks.append(
            Check(
                None,
                f"best faster into +-10 nm than {name.capitalize()} (medians)",
                "faster",
                [med("positioning_10nm_s"), sim[name]["positioning_10nm_s"]],
                "s",
                "best < Tr",
                med("positioning_10nm_s") < sim[name]["positioning_10nm_s"],
            )
        )
    return checks


def _learning_check(sim: dict) -> Check:
    """The learned best on fresh trials against the same move without a table (each rig's trial 0):
    its +-10 nm settling no longer on any rig."""
    lr = sim["learn"]
    entry = lr["candidates"][lr["best"]] if lr["best"] is not None else None
    pairs = [(max(t["settling_10nm_s"] for t in r["judging"]), r["tuning"][0]["settling_10nm_s"])
             for r in entry["rigs"]] if entry else []
    ok = bool(pairs) and all(a <= u for a, u in pairs)  # nan (not settled) compares False
    return Check(
        None,
        "learned best: +-10 nm settling on fresh trials <= without the table (trial 0), every rig",
        "no longer",
        [[a, u] for a, u in pairs],
        "s",
        "learned <= unlearned",
        ok,
        note="" if entry else "no learned move kept the margins on every rig's tuning trials",
    )


def terminal_summary(result: dict, folder) -> list[str]:
    """The lines ``dsa-mj run fastest_move`` ends with (after the checks): the best limits with their
    units, its move, positioning and settling times and its static error (medians over the evaluation
    seeds, their range beside), how many of the study's targets it meets, and where best_move.toml is
    with the command that runs it. result: result.json's content; folder: the run folder."""
    from pathlib import Path

    sim = result["sim"]
    seeds = sim["evaluation_seeds"]
    b = sim.get("best")
    targets = [c for c in result["checks"] if c["name"].startswith("best:") and c["pass"] is not None]
    met = sum(bool(c["pass"]) for c in targets)
    if not b:
        if "learn" in sim:
            return ["fastest_move --learn: no learned move kept the margins on every rig (result.json's "
                    "sim.learn); no move file written"]
        return ["fastest_move: no feasible move found (every candidate broke a limit: result.json's "
                "sim.search.rejected_by); no move file written"]

    def median(key: str, kind: str) -> str:
        vals = b["per_seed"][key]
        if not any(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            return "not within the record"  # (a smoke run's records end before the move arrives)
        return spread(vals, "", kind)

    lim = b["limits"]
    move = Path(folder) / sim["move_file"] if sim.get("move_file") else None
    lines = [
        f"fastest_move: best limits v {quantity(lim['v_max_m_per_s'], 'velocity')}, a "
        f"{quantity(lim['a_max_m_per_s2'], 'acceleration')} speeding up / "
        f"{quantity(lim['a_brake_max_m_per_s2'], 'acceleration')} braking, j "
        f"{quantity(lim['j_max_m_per_s3'], 'jerk')}: a {quantity(b['move_s'], 'time')} move over "
        f"{quantity(TRAVEL_DISTANCE_M, 'position')}",
        (f"  over evaluation seeds {seeds[0]}..{seeds[-1]}" if not b.get("learned") else
         f"  learned on the rigs of seeds {sorted(set(b['per_seed']['seed']))}, judged on their fresh trials "
         f"{sim['learn']['plan']['judging_trials']}")
        + ", median (range): into +-10 nm "
        f"{median('positioning_10nm_s', 'time')}, into +-30 nm {median('positioning_30nm_s', 'time')} "
        f"from the move's start; settles into +-10 nm {median('settling_10nm_s', 'time')} after the "
        f"move's end; static error r - x_f {median('static_pp_m', 'error')} pp; peak coarse force "
        f"{median('max_force_N', 'force')}",
        f"  the study's targets: {met} of {len(targets)} met (the checks above)"
        + ("" if sim.get("tuning_seeds") is None else f"; tuning seeds {sim['tuning_seeds']}"),
    ]
    if move is not None:
        lines.append(f"  move file: {move} (run it: dsa-mj run fast_positioning --trajectory {move} "
                     "[--rig HOST:PORT --arm])")
    if move is not None and b.get("learned"):
        lines.append(f"  each rig's table: {Path(folder) / fl.FEEDFORWARD_FILE.format(seed='N')} (apply it: "
                     "dsa-mj run fast_positioning --seed N --trajectory MOVE_FILE --feedforward FILE"
                     f"{' --smoke' if sim['learn']['plan']['t0_s'] == fp.SMOKE_T0_S else ''})")
    return lines


def _ms(x: float) -> str:
    return f"{x * 1e3:.1f}" if isinstance(x, float) and math.isfinite(x) else "-"


def table(sim: dict) -> list[str]:
    """The table of the README: paper, Tr1, Tr2, best (ms), medians with the evaluation seeds' range."""
    rows = [
        "| | +-30 nm positioning | +-10 nm positioning | +-30 nm settling | +-10 nm settling |",
        "|---|---|---|---|---|",
    ]
    keys = ("positioning_30nm_s", "positioning_10nm_s", "settling_30nm_s", "settling_10nm_s")
    for name in ("tr1", "tr2"):
        rows.append(
            f"| paper {name.capitalize()} | " + " | ".join(_ms(paper.TABLE2[name][k]) for k in keys) + " |"
        )
    for name in ("tr1", "tr2", "best"):
        s = sim.get(name)
        if s:
            cells = [f"{_ms(s[k])} ({_ms(min(s['per_seed'][k]))}-{_ms(max(s['per_seed'][k]))})" for k in keys]
            rows.append(
                f"| sim {name if name == 'best' else name.capitalize()} | " + " | ".join(cells) + " |"
            )
    return rows


def time_note(w: dict, learned: bool = False) -> str:
    """Where the time goes, in words, from sim.where_the_time_goes (learned: said of the unlearned
    search's best beside a learned one)."""
    sm = w["shortest_move"]
    complete = sm["status"] == "feasible"

    def worst(key: str) -> float:
        return max(sm[key]) if complete else math.nan

    here = "/".join(_ms(x) for x in sm["this_rig"]["settling_10nm_s"])
    stiff = "/".join(_ms(x) for x in sm["stiff_frame"]["settling_10nm_s"])
    w_ms = {k: _ms(v) for k, v in w.items() if isinstance(v, float)}
    parts = [
        f"where the time goes{' without learning' if learned else ''}: the search's best is a move of "
        f"{w_ms['move_s']} ms + {w_ms['settling_10nm_s']} ms",
        f"settling into +-10 nm (median); the limits alone allow {w_ms['bound_speed_only_s']} ms (speed",
        f"margin) or {w_ms['bound_speed_and_force_s']} ms (speed and force margins, infinite jerk).",
        f"Faster moves pay in settling: the shortest feasible one of the search ({_ms(sm['move_s'])} ms,",
        f"j {sm['limits']['j_max_m_per_s3']:.0f} m/s^3, {worst('max_force_N'):.0f} N peak force) needs",
        f"{_ms(worst('settling_10nm_s'))} ms more into +-10 nm and {_ms(worst('settling_30nm_s'))} ms",
        f"into +-30 nm (worst tuning seed): r - x_f rings at the {w['frame_mode_hz']:.0f} Hz frame mode",
        "that the motor's reaction excites, then a slower transient of the coarse loop at the stop. On",
        f"the evaluation seeds it settles into +-10 nm in {here} ms, with the frame mode moved to",
        f"{sm['stiff_frame']['frame_mode_hz']:.0f} Hz (what-if rig) in {stiff} ms. Each 0.01 m/s of",
        f"speed margin is worth ~{w_ms['move_s_per_0p01_m_per_s']} ms of move.",
    ]
    return " ".join(parts)


def notes(ctx: RunContext, sim: dict, found: fs.SearchResult) -> list[str]:
    seeds = sim["evaluation_seeds"]
    notes = [
        f"ms, medians over evaluation seeds {seeds[0]}..{seeds[-1]} (range); tuning seeds "
        f"{sim['tuning_seeds']}:\n" + "\n".join(table(sim))
    ]
    s = sim["search"]
    notes.append(
        f"search: {s['candidates']} candidates ({s['feasible']} feasible, {s['rejected']} rejected: "
        f"{s['rejected_by']}, {s['pruned']} pruned behind the best) in {s['wall_time_s']:.0f} s"
    )
    if "learn" in sim:
        lr = sim["learn"]
        plan = lr["plan"]
        notes.append(
            f"--learn: each move learned on rigs (seeds) {plan['seeds']} over tuning trials "
            f"{plan['tuning_trials'][0]}..{plan['tuning_trials'][-1]} (gain {lr['gain']:g}, Q from "
            f"{lr['q_cutoff_hz']:g} Hz), the best tuning trial's table judged on fresh trials "
            f"{plan['judging_trials']} of the same rig ({plan['record_s']:g} s records); ms, median "
            "(range):\n" + "\n".join(fl.table(lr))
        )
    b, w = sim.get("best"), sim.get("where_the_time_goes")
    if b is None:
        notes.append("no feasible candidate: every one broke a limit (see search.rejected_by)"
                     if "learn" not in sim else "no learned move kept the margins on every rig (sim.learn)")
        return notes
    lim = b["limits"]
    nearest = (f"nearest its margin: {w['nearest_limit']}" if not b.get("learned") else
               "learned per rig (feedforward_seedN.npz), judged on fresh trials")
    notes.append(
        f"best limits: v {lim['v_max_m_per_s']:.4f} m/s, a {lim['a_max_m_per_s2']:.2f} m/s^2 up / "
        f"{lim['a_brake_max_m_per_s2']:.2f} braking, j {lim['j_max_m_per_s3']:.0f} m/s^3; "
        f"move {b['move_s'] * 1e3:.1f} ms; {nearest}"
    )
    if not ctx.smoke:
        notes.append(time_note(w, bool(b.get("learned"))))
        sh = sim["shaping"]
        notes.append(
            f"coarse reference shaping with the best limits (tuning seeds): best gain "
            f"{_ms(sh['best_gain_s'])} ms over the paper's alpha 0.5 / G_ffc 200 Hz: "
            + (
                "PAYS: consider DesignParams "
                + str(
                    min(
                        sh["variants"].items(),
                        key=lambda kv: (
                            kv[1]["objective_s"] if math.isfinite(kv[1]["objective_s"]) else math.inf
                        ),
                    )[0]
                )
                if sh["pays"]
                else f"does not pay (< {SHAPING_PAYS_S * 1e3:g} ms); the paper's controller is kept"
            )
        )
    else:
        notes.append(
            f"smoke mode: a {len(found.candidates)}-candidate search on records of "
            f"{fs.SMOKE_HORIZON.rest_from_s + fs.SMOKE_HORIZON.rest_s:g} s after arrival and "
            f"{sim['record_s']:g} s evaluation records (the moves do not arrive): not a result"
        )
    return notes
