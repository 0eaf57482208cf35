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
from dsa_mj.twin.calibrate import Calibration
from dsa_mj.twin.check import TwinCheck

#: the twin table's quantities: MoveSummary field, what it is, scale and unit for people
TWIN_QUANTITIES = (
    ("max_abs_error_motion_m", "max |r - x_f| in motion", 1e9, "nm"),
    ("max_abs_rel_m", "max |x_f - x_c|", 1e6, "um"),
    ("static_pp_m", "r - x_f pp at rest", 1e9, "nm"),
    ("settling_30nm_s", "settling to +-30 nm", 1e3, "ms"),
    ("settling_10nm_s", "settling to +-10 nm", 1e3, "ms"),
)
#: the quantities the twin must reproduce, and how closely: |twin / rig - 1| <= this
AGREEMENT = {"max_abs_error_motion_m": 0.25, "max_abs_rel_m": 0.25}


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
        for key, what, _, _ in TWIN_QUANTITIES:
            r, t = getattr(chk.rig, key), getattr(chk.twin, key)
            rp = getattr(chk.replay, key) if chk.replay is not None else math.nan
            ratio = t / r if math.isfinite(r) and math.isfinite(t) and r != 0 else math.nan
            rows.append({"move": move, "quantity": key, "what": what, "rig": r, "twin": t, "twin_replay": rp,
                         "twin_over_rig": ratio})
    return rows


def twin_agreement(checks: dict[str, TwinCheck]) -> list[dict[str, Any]]:
    """The twin's targets: |twin / rig - 1| within :data:`AGREEMENT` for each move."""
    out = []
    for move, chk in checks.items():
        for key, tol in AGREEMENT.items():
            r, t = getattr(chk.rig, key), getattr(chk.twin, key)
            rel = t / r - 1 if r else math.nan
            out.append({"move": move, "quantity": key, "rig": r, "twin": t, "rel_error": rel,
                        "tolerance": tol, "pass": bool(math.isfinite(rel) and abs(rel) <= tol)})
    return out


def twin_summary(chk: TwinCheck) -> dict[str, Any]:
    """One move's twin check: the three runs' summaries and the unexplained part (SI)."""
    u = chk.unexplained
    return {"rig": chk.rig.to_dict(), "twin": chk.twin.to_dict(),
            "twin_replay": chk.replay.to_dict() if chk.replay is not None else None,
            "unexplained": {"rms_m": u.de_rms_m, "twin_seed_to_seed_rms_m": u.noise_rms_m,
                            "below_band_rms_m": u.below_band_rms_m, "in_band_rms_m": u.in_band_rms_m,
                            "band_hz": u.band_hz, "rms_left_with_replay_m": chk.replay_rms_m,
                            "force_rms_N": float(np.std(u.force_N)),
                            "file": chk.file.name if chk.file is not None else None}}


def _human(v: float, scale: float) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v * scale:.4g}"


def format_twin_table(checks: dict[str, TwinCheck]) -> str:
    """The twin table as people read it (nm, um, ms)."""
    head = ("move", "quantity", "unit", "rig", "twin", "twin+replay", "twin/rig")
    lines = [head]
    for row in twin_rows(checks):
        scale, unit = next((s, u) for k, _, s, u in TWIN_QUANTITIES if k == row["quantity"])
        ratio = row["twin_over_rig"]
        lines.append((row["move"], row["what"], unit, _human(row["rig"], scale), _human(row["twin"], scale),
                      _human(row["twin_replay"], scale), "-" if not math.isfinite(ratio) else f"{ratio:.3f}"))
    for move, chk in checks.items():
        u = chk.unexplained
        lines.append((move, "rms of r - x_f, rig less twin", "nm", _human(u.de_rms_m, 1e9),
                      f"{u.noise_rms_m * 1e9:.3g} (seed to seed)", _human(chk.replay_rms_m, 1e9), ""))
    return _table("twin check: the rig and its calibrated twin, the controller designed from calibrated.toml",
                  lines)


def format_estimates(cal: Calibration) -> str:
    """The identified parameters: TOML path, estimate +- std, prior, unit."""
    lines = [("parameter", "estimate", "std", "prior", "unit")]
    for path, e in cal.estimates.items():
        lines.append((path, f"{e['estimate']:.5g}", f"{e['std']:.2g}", f"{e['prior']:.5g}", e["unit"]))
    return _table("identified (the rest keeps its prior: calibrated.toml says why)", lines)


def _table(title: str, rows: list[tuple[str, ...]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    body = ["  ".join(s.ljust(w) for s, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    return "\n".join([f"== {title} ==", *body])
