"""``dsa-mj reproduce``: every experiment, then the paper-vs-simulation table (DESIGN section 6).

The static experiments run once with ``options.seed``; the dynamic ones (control_comparison,
fast_positioning) run once per seed. The first seed's runs go to ``OUT/NAME/`` with the chosen
recording mode; further seeds go to ``OUT/seeds/seed_N/NAME/`` without recordings (they only
feed the spread). Jobs run in at most two processes (the machine has two cores).

``OUT/report.md`` has one row per line of DESIGN section 6: the paper's value, the simulated value
(median and range over the seeds), and pass or why it differs; then Table 2 beside the paper's
and links to the figures. A physical mismatch is a result, not an error: the exit code is
non-zero only if an experiment raised. An experiment whose module is not written yet is reported
as missing.
"""

from __future__ import annotations

import importlib.util
import json
import math
import statistics
import sys
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from experiments.common import EXPERIMENTS, RunOptions, run_experiment

DYNAMIC = ("control_comparison", "fast_positioning")
STUDIES = ("fastest_move",)  # studies of their own (dsa-mj run NAME), not part of the reproduction
WORKERS = 2  # the machine's cores

# One row per line of DESIGN section 6: (quantity, paper, experiment, check-name substrings).
ROWS: tuple[tuple[str, str, str, tuple[str, ...]], ...] = (
    ("fine loop crossover, phase margin", "1 kHz, 48 deg", "fine_loop", ("crossover", "phase margin")),
    ("sensitivity", "< -60 dB to 40 Hz, < -40 dB to 80 Hz", "fine_loop", ("sensitivity", "|s|")),
    ("observability (10)", "det = k^2/m_f^2", "design", ("observab",)),
    ("FRF fit", "Table 1; 240 Hz and ~6 kHz modes", "frequency_response", ("fit ", "mode")),
    ("friction histogram", "7.7-40.2 N, 19.0, 6.1 N", "friction", ("",)),
    ("open-loop x_f", "+-130 nm, < 80 Hz", "floor_disturbance", ("",)),
    ("static precision", "+-2.5 nm pp; u_c flat at rest", "fast_positioning",
     ("static precision", "u_c flat", "hunting")),
    ("disturbance reduction", "98 %", "fast_positioning", ("disturbance reduction",)),
    ("Tr3 error in motion", "< +-100 nm, both", "control_comparison", ("error in motion",)),
    ("Tr3 x_f - x_c", "SMC ~80 % smaller; lead-lag near +-1 mm", "control_comparison",
     ("reduction", "lead-lag (near", "run completes")),
    ("Tr1/Tr2 x_f - x_c", "well inside +-1 mm, no end-stop contact", "fast_positioning",
     ("x_f - x_c", "end-stop")),
    ("Table 2", "Tr1 11 / 571 ms, Tr2 0 / 45 ms", "fast_positioning", ("table 2", "fig. 16")),
    ("error in motion", "~+-500 nm", "fast_positioning", ("error in motion",)),
    ("Kalman error on x_c", "sub-um static, tens of um in motion", "fast_positioning", ("kalman",)),
    ("speed limit", "0.33 / 0.34 m/s < 0.40 m/s", "fast_positioning", ("max speed",)),
)
TABLE2_KEYS = ("settling_30nm_s", "positioning_30nm_s", "settling_10nm_s", "positioning_10nm_s")


@dataclass(frozen=True)
class Job:
    name: str
    seed: int
    out: Path
    rerun: str

    @property
    def label(self) -> str:
        return f"{self.name} (seed {self.seed})"


@dataclass
class Outcome:
    job: Job
    result: dict | None = None
    error: str | None = None
    wall_s: float = 0.0


def available(name: str) -> bool:
    """Does experiments/<name>.py exist?"""
    return importlib.util.find_spec(f"experiments.{name}") is not None


def plan(options: RunOptions, seeds: list[int]) -> list[Job]:
    """The jobs: static experiments once, dynamic ones once per seed (the first one recorded)."""
    out = Path(options.out)
    static = [n for n in EXPERIMENTS if n not in DYNAMIC + STUDIES and available(n)]
    jobs = [Job(n, options.seed, out, options.rerun) for n in static]
    for i, seed in enumerate(seeds):
        for n in DYNAMIC:
            if available(n):
                jobs.append(Job(n, seed, out, options.rerun) if i == 0
                            else Job(n, seed, out / "seeds" / f"seed_{seed}", "off"))
    return jobs


def _execute(job: Job, options: RunOptions) -> Outcome:
    t0 = time.perf_counter()
    opts = replace(options, seed=job.seed, out=job.out, rerun=job.rerun, quiet=True)
    try:
        return Outcome(job, result=run_experiment(job.name, opts), wall_s=time.perf_counter() - t0)
    except BaseException as e:  # reported, and the exit code says so; the other jobs go on
        if isinstance(e, KeyboardInterrupt):
            raise
        tb = traceback.format_exception_only(type(e), e)[-1].strip()
        return Outcome(job, error=tb, wall_s=time.perf_counter() - t0)


def run_jobs(jobs: list[Job], options: RunOptions, workers: int = WORKERS) -> list[Outcome]:
    """Run the jobs (at most ``workers`` processes), printing a line as each one ends."""
    def say(s: str) -> None:
        if not options.quiet:
            print(f"[reproduce] {s}", file=sys.stderr, flush=True)

    t_start = time.perf_counter()
    outcomes: list[Outcome] = []

    def done(o: Outcome) -> None:
        outcomes.append(o)
        status = "ok" if o.error is None else f"ERROR {o.error}"
        say(f"{len(outcomes)}/{len(jobs)} {o.job.label}: {status} ({o.wall_s:.1f} s, "
            f"{time.perf_counter() - t_start:.0f} s total)")

    local = [j for j in jobs if j.rerun == "spawn"]  # a live viewer is spawned from this process
    pooled = [j for j in jobs if j.rerun != "spawn"]
    say(f"{len(jobs)} runs in {workers} processes")
    if pooled:
        with ProcessPoolExecutor(max_workers=max(1, min(workers, len(pooled)))) as pool:
            pending: set[Future] = {pool.submit(_execute, j, options) for j in pooled}
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in finished:
                    done(f.result())
    for j in local:
        done(_execute(j, options))
    return outcomes


# -- the report ------------------------------------------------------------------------------

def _fmt(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (int, float)):
        return f"{v:.4g}" if math.isfinite(v) else "nan"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def spread(values: list[Any]) -> str:
    """One value as is; several numbers as 'median (min..max)'; several others as a list."""
    if len(values) == 1:
        return _fmt(values[0])
    nums = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if len(nums) == len(values):
        finite = [v for v in nums if math.isfinite(v)]
        if not finite:
            return "nan"
        tail = f", {len(nums) - len(finite)} nan" if len(finite) < len(nums) else ""
        return f"{_fmt(statistics.median(finite))} ({_fmt(min(finite))}..{_fmt(max(finite))}{tail})"
    return ", ".join(_fmt(v) for v in values)


def observability_checks(rig=None) -> dict:
    """(10) on the controller's model: det U_o = k^2/m_f^2 (to 1e-9), and 0 for zero stiffness.

    No experiment writes it (it is a property of the design), so it is computed here, as a
    result dict with the experiments' ``checks`` layout.
    """
    from dsa_mj.design import observability_determinant
    from dsa_mj.params import PlantModel, RigParams

    model = PlantModel.from_rig(rig or RigParams.default())
    det, closed = observability_determinant(model), model.k**2 / model.m_f**2
    det0 = observability_determinant(replace(model, k=0.0))
    return {"checks": [
        {"name": "observability det U_o (10)", "paper": closed, "sim": det, "unit": "1/s^4",
         "tolerance": "1e-9 rel", "pass": math.isclose(det, closed, rel_tol=1e-9)},
        {"name": "observability det U_o, zero stiffness", "paper": 0.0, "sim": det0, "unit": "1/s^4",
         "tolerance": "1e-9 of k^2/m_f^2", "pass": abs(det0) <= 1e-9 * closed},
    ]}


def _matches(check_name: str, keys: tuple[str, ...]) -> bool:
    name = check_name.lower()
    return any(k in name for k in keys)


def build_rows(results: dict[str, list[dict]], problems: dict[str, str]) -> list[dict]:
    """The report's rows: {quantity, paper, sim, status, passed} per line of DESIGN section 6.

    results: experiment -> its result dicts (one per seed). problems: experiment -> why it has no
    result ("missing: ..." or "error: ...").
    """
    rows = []
    for quantity, paper, exp, keys in ROWS:
        row = {"quantity": quantity, "paper": paper, "experiment": exp}
        if exp in problems:
            rows.append({**row, "sim": "-", "status": problems[exp], "passed": None})
            continue
        per_check: dict[str, list[dict]] = {}
        for res in results.get(exp, []):
            for c in res["checks"]:
                if _matches(c["name"], keys):
                    per_check.setdefault(c["name"], []).append(c)
        if not per_check:
            rows.append({**row, "sim": "-", "status": f"no matching check in {exp}'s result", "passed": None})
            continue
        sims, failing = [], []
        n_seeds = len(results[exp])
        for name, cs in per_check.items():
            unit = cs[0]["unit"]
            n_pass = sum(bool(c["pass"]) for c in cs)
            sims.append(f"{name}: {spread([c['sim'] for c in cs])} {unit}"
                        + (f" [{n_pass}/{len(cs)} pass]" if n_seeds > 1 else ""))
            if n_pass < len(cs):
                notes = {c.get("note", "") for c in cs if not c["pass"] and c.get("note")}
                why = "; " + "; ".join(sorted(notes)) if notes else ""
                failing.append(f"{name} (tolerance {cs[0]['tolerance']}, "
                               f"fails on {len(cs) - n_pass}/{len(cs)} seeds{why})")
        status = "pass" if not failing else "differs: " + "; ".join(failing)
        rows.append({**row, "sim": "<br>".join(sims), "status": status, "passed": not failing})
    return rows


def _table2(results: list[dict]) -> list[str]:
    if not results:
        return []
    paper = results[0]["sim"].get("table2_paper", {})
    lines = ["## Table 2", "", f"Simulated: median (min..max) over {len(results)} seed(s), ms.", "",
             "| quantity | Tr1 paper | Tr1 simulated | Tr2 paper | Tr2 simulated |", "|---|---|---|---|---|"]
    for key in TABLE2_KEYS:
        cells = []
        for tr in ("tr1", "tr2"):
            vals = [r["sim"][tr][key] * 1e3 if r["sim"][tr][key] is not None else math.nan for r in results]
            p = paper.get(tr, {}).get(key)
            cells += [_fmt(p * 1e3) if p is not None else "-", spread(vals)]
        lines.append(f"| {key.replace('_', ' ')} | " + " | ".join(cells) + " |")
    extra = (("max_abs_error_motion_m", "nm", 1e9, ("~500", "~500")), ("kf_error_motion_m", "um", 1e6,
             ("tens", "tens")), ("max_abs_rel_m", "mm", 1e3, ("< 1", "< 1")),
             ("max_speed_m_per_s", "m/s", 1.0, ("0.33", "0.34")), ("max_force_N", "N", 1.0, ("", "")))
    for key, unit, scale, paper_cells in extra:
        cells = []
        for tr, p in zip(("tr1", "tr2"), paper_cells, strict=True):
            vals = [r["sim"][tr][key] * scale if r["sim"][tr][key] is not None else math.nan for r in results]
            cells += [p, spread(vals)]
        lines.append(f"| {key} ({unit}) | " + " | ".join(cells) + " |")
    return [*lines, ""]


def write_report(out: Path, rows: list[dict], results: dict[str, list[dict]], seeds: list[int],
                 wall_s: float) -> str:
    """Write OUT/report.md (and report.json); return the markdown."""
    lines = ["# dsa-mj: paper vs simulation", "",
             f"Seeds of the dynamic experiments: {', '.join(map(str, seeds))}; "
             f"wall time {wall_s:.0f} s. Simulated values: median (min..max) over the seeds.", "",
             "| quantity | paper | simulated | status |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['quantity']} | {r['paper']} | {r['sim']} | {r['status']} |")
    lines.append("")
    lines += _table2(results.get("fast_positioning", []))
    lines += ["## Figures", ""]
    for name in EXPERIMENTS:
        for png in sorted((out / name / "figures").glob("*.png")):
            lines.append(f"- {name}: [{png.name}]({png.relative_to(out).as_posix()})")
    lines.append("")
    text = "\n".join(lines)
    (out / "report.md").write_text(text)
    (out / "report.json").write_text(json.dumps({"seeds": seeds, "rows": rows}, indent=2) + "\n")
    return text


def reproduce(options: RunOptions, seeds: list[int] | None) -> int:
    """Run every experiment, write OUT/report.md, print the table; 1 if an experiment raised, else 0.

    options: the common run options (out, rerun, seed of the static experiments, ...).
    seeds: seeds of the dynamic experiments (default ``[options.seed]``); duplicates are dropped.
    """
    seeds = list(dict.fromkeys(seeds if seeds else [options.seed]))
    t0 = time.perf_counter()
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    problems = {n: f"missing: experiments/{n}.py is not written yet" for n in EXPERIMENTS if not available(n)}
    outcomes = run_jobs(plan(options, seeds), options)
    results: dict[str, list[dict]] = {}
    errors = []
    order = {s: i for i, s in enumerate(seeds)}
    for o in sorted(outcomes, key=lambda o: (o.job.name, order.get(o.job.seed, -1))):
        if o.error is not None:
            errors.append(f"{o.job.label}: {o.error}")
            problems.setdefault(o.job.name, f"error: {o.error}")
        else:
            results.setdefault(o.job.name, []).append(o.result)
    try:
        results["design"] = [observability_checks()]
    except Exception as e:  # reported like a failed experiment
        errors.append(f"design: {e}")
        problems["design"] = f"error: {e}"
    rows = build_rows(results, problems)
    text = write_report(out, rows, results, seeds, time.perf_counter() - t0)
    if not options.quiet:
        print(text)
        print(f"wrote {out / 'report.md'} ({time.perf_counter() - t0:.0f} s)")
    for e in errors:
        print(f"reproduce: {e}", file=sys.stderr)
    return 1 if errors else 0
