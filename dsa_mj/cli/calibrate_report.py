"""What ``dsa-mj calibrate`` (dsa_mj/cli/calibrate.py) writes and prints about its measurements,
its fit and its twin check: pure functions of the identification, the calibration and the twin
checks (no rig, no MuJoCo). SI units in the dicts (result.json); human units (nm, um, ms) only in
the printed tables.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dsa_mj.identification.sequence import Identification
from dsa_mj.measure.frf import Frf
from dsa_mj.params import RigParams
from dsa_mj.runtime.text_table import plain_table
from dsa_mj.twin.check import TwinCheck
from dsa_mj.units import axis_scale, reading

#: the twin table's quantities: MoveSummary field, what it is, its kind (dsa_mj/units.py: how it is shown)
TWIN_QUANTITIES = (
    ("max_abs_error_motion_m", "max |r - x_f| in motion", "error"),
    ("max_abs_rel_m", "max |x_f - x_c|", "relative"),
    ("static_pp_m", "r - x_f pp at rest", "error"),
    ("settling_30nm_s", "settling to +-30 nm", "time"),
    ("settling_10nm_s", "settling to +-10 nm", "time"),
)
#: the quantities the twin must reproduce, and how closely: |twin / rig - 1| <= this
AGREEMENT = {"max_abs_error_motion_m": 0.25, "max_abs_rel_m": 0.25}
#: what friction.g_rms_N is (printed beside it; it is measured, not a parameter of the twin)
G_RMS_MEANING = ("the rms of the direction-independent force along the rail (half the sum of the forces "
                 "out and back: cogging, the rail's tilt, cable drag), which the friction statistics "
                 "leave out; measured, not a twin parameter")
#: estimates that are measurements, not parameters of the twin (no prior to compare with)
MEASURED_ONLY = frozenset({"friction.g_rms_N"})
#: a design bound that moves by more than this (relative) is reported in the summary
BOUND_CHANGE_REPORTED = 0.01


def frf_dict(frf: Frf | None) -> dict[str, Any] | None:
    """A measured FRF as JSON-able lists: f_hz, magnitude (SI), phase_deg, std (its standard error)."""
    if frf is None:
        return None
    return {"f_hz": frf.f_hz, "magnitude": np.abs(frf.H), "phase_deg": np.degrees(np.angle(frf.H)),
            "std": frf.H_std}


def identification_summary(ident: Identification) -> dict[str, Any]:
    """What each step measured (fits, their quality, the statistics, the curves), None if not run."""
    out: dict[str, Any] = {"m_f_kg": ident.m_f_kg, "m_c_kg": ident.m_c_kg, "rig_time_s": ident.rig_time_s,
                           "wall_time_s": ident.wall_time_s}
    fi = ident.fine
    out["fine"] = None if fi is None else {
        "fit": fi.fit.values, "std": fi.fit.std, "chi2_red": fi.fit.chi2_red, "lines": fi.fit.n_lines,
        "tau_coil_s": fi.tau_coil_s, "frf_uf_xf": frf_dict(Frf(fi.f_hz, fi.H, fi.H_std)),
        "input_sensitivity": frf_dict(Frf(fi.f_hz, fi.S, fi.S_std))}
    se = ident.sensitivity
    out["sensitivity"] = None if se is None else {
        "db_40hz": se.db_at(40.0), "db_80hz": se.db_at(80.0), "S": frf_dict(Frf(se.f_hz, se.S, se.S_std))}
    co = ident.coarse
    out["coarse"] = None if co is None else {
        "fit": co.fit.values, "std": co.fit.std, "fixed": co.fixed, "chi2_red": co.fit.chi2_red,
        "lines": co.fit.n_lines, "m_b_kg": co.m_b_kg, "frf_uc_xc_sliding": frf_dict(co.sliding),
        "frf_uc_xc_rest": frf_dict(co.rest)}
    fl = ident.floor
    out["floor"] = None if fl is None else {
        "record_s": fl.record_s, "x_f_rms_m": fl.x_f_rms_m, "x_f_half_range_m": fl.x_f_half_range_m,
        "x_f_power_below_80hz": fl.x_f_power_below_80hz, "noise_std_f_m": fl.noise_std_f_m,
        "noise_std_c_m": fl.noise_std_c_m, "fit_chi2_red": fl.fit_chi2_red}
    fr = ident.friction
    out["friction"] = None if fr is None else {
        "n": int(fr.friction_N.size), "mean_N": fr.mean_N, "std_N": fr.std_N, "min_N": fr.min_N,
        "max_N": fr.max_N, "speed_m_per_s": fr.speed_m_per_s, "K_ac_N_per_V": fr.K_ac_N_per_V,
        "map": {"x_m": fr.x_m, "friction_N": fr.friction_N, "g_N": fr.g_N},
        "starts": {"x_m": fr.start_x_m, "breakaway_N": fr.breakaway_N,
                   "sliding_there_N": fr.sliding_at_starts_N},
        "breakaway_to_sliding": fr.breakaway_to_sliding}
    return out


def adequacy_summary(ident: Identification) -> list[dict[str, Any]]:
    """result.json's ``sim.adequacy``: one entry per check of each fit (name, test, statistic,
    threshold, p_value, passed, figure, meaning, the parameters it covers)."""
    return [c.to_dict() for c in ident.checks]


def adequacy_lines(adequacy: list[dict[str, Any]]) -> list[str]:
    """The summary's adequacy part: how many checks passed, then a line per failed check."""
    if not adequacy:
        return []
    bad = [a for a in adequacy if not a["passed"]]
    lines = [f"adequacy (each fit's residual against its noise, false alarm {adequacy[0]['false_alarm']:g} "
             f"per check): {len(adequacy) - len(bad)} of {len(adequacy)} checks passed"]
    for a in bad:
        lines.append(f"  FAIL {a['why']}: {a['meaning']}; marks " + ", ".join(a["parameters"]))
    return lines


def records_summary(ident: Identification) -> list[dict[str, Any]]:
    """One entry per move of the sequence: its name, how it ended, its ticks."""
    return [{"index": i, "move": r.name, "reason": r.reason, "message": r.message, "ticks": r.ticks,
             "rig_time_s": r.ticks / r.fs, "signals": sorted({*r.signals, *r.injected})}
            for i, r in enumerate(ident.records)]


def twin_rows(checks: dict[str, TwinCheck]) -> list[dict[str, Any]]:
    """The twin table: per move and quantity, the rig's, the twin's and the twin-with-replay's value
    (SI) and the twin / rig ratio."""
    rows = []
    for move, chk in checks.items():
        for key, what, _ in TWIN_QUANTITIES:
            r, t = getattr(chk.rig, key), getattr(chk.twin, key)
            rp = getattr(chk.replay, key)
            ratio = t / r if math.isfinite(r) and math.isfinite(t) and r != 0 else math.nan
            rows.append({"move": move, "quantity": key, "what": what, "rig": r, "twin": t, "twin_replay": rp,
                         "twin_over_rig": ratio})
    return rows


def twin_agreement(checks: dict[str, TwinCheck]) -> list[dict[str, Any]]:
    """The twin's targets: |twin / rig - 1| within :data:`AGREEMENT` for each move, judged on the
    twin as it is used: with the move's replayed unexplained force where the replay was kept
    (``replay``: True), else the calibrated model alone; ``twin_without_replay`` and
    ``pass_without_replay`` say what the model alone gives."""
    out = []
    for move, chk in checks.items():
        for key, tol in AGREEMENT.items():
            r, alone = getattr(chk.rig, key), getattr(chk.twin, key)
            t = getattr(chk.replay, key) if chk.replay_kept else alone
            rel, rel_alone = (v / r - 1 if r else math.nan for v in (t, alone))
            out.append({"move": move, "quantity": key, "rig": r, "twin": t, "rel_error": rel,
                        "tolerance": tol, "pass": bool(math.isfinite(rel) and abs(rel) <= tol),
                        "replay": bool(chk.replay_kept), "twin_without_replay": alone,
                        "pass_without_replay": bool(math.isfinite(rel_alone) and abs(rel_alone) <= tol)})
    return out


def twin_summary(chk: TwinCheck) -> dict[str, Any]:
    """One move's twin check: the three sides' summaries (means over ``trials``), the unexplained
    repeatable part and whether its replay is kept (SI)."""
    u = chk.unexplained
    key = "max_abs_error_motion_m"
    rig = getattr(chk.rig, key)
    return {"trials": chk.trials, "rig": chk.rig.to_dict(), "twin": chk.twin.to_dict(),
            "twin_replay": chk.replay.to_dict(),
            "replay": {"kept": chk.replay_kept, "verdict": chk.replay_verdict,
                       "rel_error": getattr(chk.replay, key) / rig - 1 if rig else math.nan,
                       "rel_error_without": getattr(chk.twin, key) / rig - 1 if rig else math.nan},
            "unexplained": {"rms_m": u.de_rms_m, "random_rms_m": u.noise_rms_m,
                            "trials_rig": u.trials_rig, "trials_twin": u.trials_twin,
                            "below_band_rms_m": u.below_band_rms_m, "in_band_rms_m": u.in_band_rms_m,
                            "band_hz": u.band_hz, "rms_left_with_replay_m": chk.replay_rms_m,
                            "force_rms_N": float(np.std(u.force_N)),
                            "file": chk.file.name if chk.file is not None else None}}


def _human(v: float | None, kind: str) -> str:
    """A twin-table value in its kind's display unit (the unit is the table's column)."""
    factor, _ = axis_scale(kind)
    return "-" if v is None or not math.isfinite(v) else f"{v * factor:.4g}"


def format_twin_table(checks: dict[str, TwinCheck]) -> str:
    """The twin table as people read it (nm, um, ms), the twin / rig ratio with its tolerance beside
    it where the twin is judged on it (:data:`AGREEMENT`)."""
    head = ("move", "quantity", "unit", "rig", "twin", "twin+replay", "twin/rig", "tolerance")
    lines = [head]
    for row in twin_rows(checks):
        kind = next(k for q, _, k in TWIN_QUANTITIES if q == row["quantity"])
        ratio = row["twin_over_rig"]
        tol = AGREEMENT.get(row["quantity"])
        lines.append((row["move"], row["what"], axis_scale(kind)[1], _human(row["rig"], kind),
                      _human(row["twin"], kind), _human(row["twin_replay"], kind),
                      "-" if not math.isfinite(ratio) else f"{ratio:.3f}",
                      "not judged" if tol is None else f"{1 - tol:.2f}-{1 + tol:.2f}"))
    for move, chk in checks.items():
        u = chk.unexplained
        random = f"{_human(u.noise_rms_m, 'error')} (random)"
        lines.append((move, "rms of r - x_f, rig less twin", "nm", _human(u.de_rms_m, "error"), random,
                      _human(chk.replay_rms_m, "error"), "", ""))
    trials = sorted({chk.trials for chk in checks.values()})
    title = ("twin check: the rig and its calibrated twin, the controller designed from calibrated.toml; "
             f"means over {', '.join(map(str, trials))} moves")
    table = _table(title, lines)
    return "\n".join([table, *(f"{move}: {chk.replay_verdict}" for move, chk in checks.items())])


def estimate_row(path: str, e: dict[str, Any]) -> tuple[str, str, str, str, str]:
    """(path, prior, calibrated, its standard error relative to it, the change) of one estimate, values
    in their unit's prefixes."""
    unit = "" if e["unit"] == "-" else e["unit"]
    prior, est, std = (_finite(e[k]) for k in ("prior", "estimate", "std"))  # result.json: nan is null
    if path in MEASURED_ONLY:
        prior = None
    change = f"{100 * (est / prior - 1):+.1f} %" if prior and est is not None else "-"
    rel = f"+-{100 * std / abs(est):.2g} %" if std is not None and est else reading(std, unit)
    return path, reading(prior, unit), reading(est, unit), rel, change


def _finite(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def design_changes(prior: RigParams, calibrated: RigParams) -> list[dict[str, Any]]:
    """The controller design bounds a calibrated value moves: the sliding mode's switching gain k_sw1
    (set by (26) from friction.max_N, the model's K_ac and m_c) from the prior and from the calibrated
    parameters, if it moves by more than :data:`BOUND_CHANGE_REPORTED`; [] if either cannot be
    designed (the twin check then says why)."""
    from dsa_mj.design import DesignError, make_design

    try:
        a, b = make_design(params=prior).smc, make_design(params=calibrated).smc
    except (DesignError, ValueError):
        return []
    if abs(b.k_sw1_V / a.k_sw1_V - 1) <= BOUND_CHANGE_REPORTED:
        return []
    return [{"bound": "smc.k_sw1_V", "what": "the sliding mode's switching gain k_sw1 (26)", "unit": "V",
             "prior": a.k_sw1_V, "calibrated": b.k_sw1_V, "because": "friction.max_N",
             "because_prior": prior.friction.max_N, "because_calibrated": calibrated.friction.max_N,
             "because_unit": "N"}]


def summary(result: dict[str, Any]) -> str:
    """What ``dsa-mj calibrate`` ends with, from its result.json: each identified parameter prior ->
    calibrated with its uncertainty, the twin check per move and quantity beside its tolerance, the
    design bounds that moved, and a one-line verdict."""
    sim = result["sim"]
    lines = [f"== calibrate: {result['rig']}, {result['plan']} plan: {result['status']} =="]
    rows = [("parameter", "prior", "calibrated", "+- std", "change")]
    rows += [estimate_row(path, e) for path, e in sim["estimates"].items()]
    lines += ["identified (prior -> calibrated):", *("  " + ln for ln in plain_table(rows[0], rows[1:]))]
    if "friction.g_rms_N" in sim["estimates"]:
        lines.append(f"  friction.g_rms_N: {G_RMS_MEANING}")
    for d in sim.get("design", []):
        lines.append(f"design: {d['because']} {reading(d['because_prior'], d['because_unit'])} -> "
                     f"{reading(d['because_calibrated'], d['because_unit'])} moves {d['what']} from "
                     f"{reading(d['prior'], d['unit'])} to {reading(d['calibrated'], d['unit'])} (the twin "
                     "check's controller is designed from the calibrated values)")
    lines += adequacy_lines(sim.get("adequacy", []))
    agreement = sim["twin"]["agreement"]
    if agreement:
        lines.append("twin check (|twin / rig - 1| within the tolerance):")
        kinds = {q: k for q, _, k in TWIN_QUANTITIES}
        whats = {q: w for q, w, _ in TWIN_QUANTITIES}
        for a in agreement:
            rel, kind = a["rel_error"], kinds[a["quantity"]]
            twin = "twin + replay" if a.get("replay") else "twin"
            lines.append(f"  {a['move'].capitalize()} {whats[a['quantity']]}: rig "
                         f"{reading(a['rig'], '', kind)}, {twin} {reading(a['twin'], '', kind)}: "
                         f"{'-' if not math.isfinite(rel) else f'{100 * rel:+.1f} %'} "
                         f"(tolerance +-{100 * a['tolerance']:.0f} %) {'PASS' if a['pass'] else 'FAIL'}")
    for move, t in sim["twin"].items():
        if move not in ("table", "agreement") and t.get("replay"):
            lines.append(f"  {move.capitalize()} {t['replay']['verdict']} (means over {t['trials']} moves)")
    lines.append(f"verdict: {verdict(result)}")
    return "\n".join(lines)


def verdict(result: dict[str, Any]) -> str:
    """One line: "twin agrees with the rig within ..." / "twin differs: ..." / why it was not checked,
    after "model inadequate (the failed checks): " when a fit's adequacy check failed."""
    bad = [a["name"] for a in result["sim"].get("adequacy", []) if not a["passed"]]
    twin = twin_verdict(result)
    return f"model inadequate ({'; '.join(bad)}): {twin}" if bad else twin


def twin_verdict(result: dict[str, Any]) -> str:
    """The twin check's part of the verdict (:func:`verdict`)."""
    agreement = result["sim"]["twin"]["agreement"]
    if result["status"] != "completed":
        why = result.get("stopped") or result.get("error") or result["status"]
        return f"not complete ({result['status']}: {why}); no verdict on the twin"
    if not agreement:
        return "twin not checked (--no-twin)"
    whats = {q: w for q, w, _ in TWIN_QUANTITIES}
    bad = [a for a in agreement if not a["pass"]]
    tol = max(a["tolerance"] for a in agreement)
    moves = sorted({a["move"] for a in agreement})
    # where the model alone fails and the kept replay makes up the difference, the verdict says so
    helped = sorted({a["move"] for a in agreement
                     if a.get("replay") and not a.get("pass_without_replay", True)})
    with_replay = (f" with the replayed unexplained force on {', '.join(m.capitalize() for m in helped)} "
                   "(the calibrated model alone does not explain the rig there)") if helped else ""
    if not bad:
        quantities = ", ".join(dict.fromkeys(whats[a["quantity"]] for a in agreement))
        names = ", ".join(m.capitalize() for m in moves)
        return f"twin agrees with the rig within +-{100 * tol:.0f} % on {names} ({quantities}){with_replay}"
    return "twin differs: " + "; ".join(
        f"{a['move'].capitalize()} {whats[a['quantity']]} "
        + (f"{100 * a['rel_error']:+.1f} %" if math.isfinite(a["rel_error"]) else "not measured")
        + f" (tolerance +-{100 * a['tolerance']:.0f} %)" for a in bad)


def _table(title: str, rows: list[tuple[str, ...]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    body = ["  ".join(s.ljust(w) for s, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    return "\n".join([f"== {title} ==", *body])
