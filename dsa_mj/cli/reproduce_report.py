"""``OUT/report.md``: the paper-vs-simulation report of ``dsa-mj reproduce``, written to be scanned.

From the top: one summary line ("12 rows agree, 3 differ: a, b, c"), the table (one row per
declared report row: the paper's value, the simulated values in the units people read, agrees or
differs), then for each differing row, numbered as its status cell, the checks that differ and
why, each reason stated once; Table 2 beside the paper's; the figures inline. Values are SI in
result.json and report.json; here they are written with :func:`dsa_mj.units.reading` (nm, um, mm,
ms, Hz, dB, %), several seeds as "median (range)".
"""

from __future__ import annotations

import math
import re
import textwrap
from pathlib import Path

from dsa_mj import paper
from dsa_mj.runtime.files import atomic_write_json, atomic_write_text
from dsa_mj.runtime.interrupts import shielded
from dsa_mj.runtime.provenance import to_jsonable
from dsa_mj.runtime.text_table import plain_table
from dsa_mj.units import factor, factor_spread, quantity, reading, spread
from experiments.common import COMPLETE, INTERRUPTED, NOT_EVALUATED, STOPPED, off_by, tolerance_factor
from experiments.registry import SUITE, Row
from experiments.run import ExperimentRun

AGREES = "agrees"
FIGURES_PER_ROW = 3
#: Table 2's rows: (label, key of fast_positioning's sim)
TABLE2_TIMES = (("settling time, +-30 nm", "settling_30nm_s"),
                ("positioning time, +-30 nm", "positioning_30nm_s"),
                ("settling time, +-10 nm", "settling_10nm_s"),
                ("positioning time, +-10 nm", "positioning_10nm_s"))
#: ... and the move's other figures beside what the paper says of them (Secs. 5.2, 5.3): (label,
#: key, kind, the paper's words; None: its Table 2 value)
TABLE2_OTHERS = (("error in motion", "max_abs_error_motion_m", "error",
                  f"~{quantity(paper.ERROR_MOTION_M, 'error')}"),
                 ("Kalman error in motion", "kf_error_motion_m", "error", "several tens of um"),
                 ("x_f - x_c", "max_abs_rel_m", "relative", f"< {quantity(paper.FINE_STROKE_M, 'relative')}"),
                 ("max speed", "max_speed_m_per_s", "velocity", None),
                 ("max coarse force", "max_force_N", "force", "-"))


def shown_name(name: str, quantity: str) -> str:
    """A check's name as its row shows it: without the row's own label in front ("Table 2: Tr2 in
    +-30 nm" under the row "Table 2" is "Tr2 in +-30 nm"), so every line carries one label."""
    prefix = f"{quantity}: "
    return name[len(prefix):] if name.startswith(prefix) and len(name) > len(prefix) else name


def _check_cells(cs: list[dict], n_seeds: int, name: str) -> tuple[str, int]:
    """"name: value(s)" of one check over the seeds, and how many seeds it passed on."""
    n_pass = sum(bool(c["pass"]) for c in cs)
    value = spread([c["sim"] for c in cs], cs[0]["unit"], cs[0].get("kind"))
    return f"{name}: {value}" + (f" [{n_pass}/{len(cs)} pass]" if n_seeds > 1 else ""), n_pass


def failing_text(name: str, cs: list[dict], n_seeds: int) -> str:
    """What a differing check says under "Why rows differ": its value(s) beside the paper's and the
    tolerance, for a factor tolerance the ratio too ("Tr1 error in motion: 25.8 nm, 19.4x below the
    paper's 500 nm (tolerance 3.16x), fails on 5/5 seeds"), and on how many seeds it fails."""
    n_fail = sum(not c["pass"] for c in cs)
    seeds = f", fails on {n_fail}/{len(cs)} seeds" if n_seeds > 1 else ""
    unit, kind = cs[0]["unit"], cs[0].get("kind")
    value = spread([c["sim"] for c in cs], unit, kind)
    paper_value = reading(cs[0]["paper"], unit, kind)
    f = tolerance_factor(cs[0]["tolerance"])
    numbers = [c for c in cs if _number(c["sim"]) and _number(c["paper"])]
    if f is not None and numbers:
        ratios = [off_by(float(c["sim"]), float(c["paper"])) for c in numbers]
        below = 2 * sum(float(c["sim"]) < float(c["paper"]) for c in numbers) > len(numbers)
        return (f"{name}: {value}, {factor_spread(ratios)} {'below' if below else 'above'} the paper's "
                f"{paper_value} (tolerance {factor(f)}){seeds}")
    return f"{name}: {value} (paper {paper_value}; tolerance {cs[0]['tolerance']}){seeds}"


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def build_rows(rows: list[tuple[str, Row]], results: dict[str, list[ExperimentRun]],
               problems: dict[str, str]) -> list[dict]:
    """The report's rows: {quantity, paper, experiment, sim, status, passed, why}, one per ``rows``
    entry (the reproduce's ``report_rows``), then one for each experiment in ``problems`` that
    declared none.

    results: experiment -> its runs (one per seed); each check feeds the row its id names.
    problems: experiment -> why it has no result ("missing: ..." or "error: ...").
    status: "agrees", "differs (k)" (k: its number among the differing rows) or the problem;
    why: for a differing row, the checks that differ with their tolerance, and the reasons (the
    row's declared reason, then the distinct notes of those checks), each stated once in the
    report: a reason an earlier row gave reads "as in (k)"; "" for other rows.
    """
    out = []
    differing = 0
    given: dict[str, int] = {}  # reason -> the differing row that stated it first
    for exp, r in rows:
        row = {"quantity": r.quantity, "paper": r.paper, "experiment": exp}
        if exp in problems:
            out.append({**row, "sim": "-", "status": problems[exp], "passed": None, "why": ""})
            continue
        per_check: dict[str, list[dict]] = {}
        unevaluated = 0  # runs (seeds) whose checks of this row were not evaluated (interrupted or stopped)
        why_not: dict[str, None] = {}  # why: "interrupted" and / or "stopped", in order
        for run in results.get(exp, []):
            mine = [c for c, row_id in zip(run.result["checks"], run.rows, strict=True) if row_id == r.id]
            if any(c.get("status") == NOT_EVALUATED for c in mine):  # the run was interrupted or stopped
                unevaluated += 1
                why_not[STOPPED if run.result.get("status") == STOPPED else INTERRUPTED] = None
                continue
            for c in mine:
                per_check.setdefault(c["name"], []).append(c)
        n_runs = len(results.get(exp, []))
        if not per_check and unevaluated:
            out.append({**row, "sim": "-", "status": f"{NOT_EVALUATED} ({', '.join(why_not)})",
                        "passed": None, "why": ""})
            continue
        if not per_check:
            out.append({**row, "sim": "-", "status": f"no matching check in {exp}'s result", "passed": None,
                        "why": ""})
            continue
        cells, failing, notes = [], [], [r.reason] if r.reason else []
        n_seeds = n_runs - unevaluated
        evaluated = 0
        for name, checks in per_check.items():
            cs = [c for c in checks if c["pass"] is not None]  # None: not evaluated (a lab rig's)
            if not cs:
                cells.append(f"{shown_name(name, r.quantity)}: {NOT_EVALUATED}")
                continue
            evaluated += 1
            cell, n_pass = _check_cells(cs, n_seeds, shown_name(name, r.quantity))
            cells.append(cell)
            if n_pass < len(cs):
                failing.append(failing_text(shown_name(name, r.quantity), cs, n_seeds))
                for c in cs:
                    if not c["pass"] and c.get("note") and c["note"] not in notes:
                        notes.append(c["note"])
        if not evaluated:
            out.append({**row, "sim": "<br>".join(cells), "status": NOT_EVALUATED, "passed": None, "why": ""})
            continue
        if failing:
            differing += 1
            said = list(dict.fromkeys(f"as in ({given[n]})" if n in given else n for n in notes))
            for n in notes:
                given.setdefault(n, differing)
            why = "; ".join(failing) + (". Why: " + "; ".join(said) if said else "")
            status = f"differs ({differing})"
        else:
            why, status = "", AGREES
        if unevaluated:
            status += f"; {NOT_EVALUATED} on {unevaluated}/{n_runs} seeds ({', '.join(why_not)})"
        out.append({**row, "sim": "<br>".join(cells), "status": status, "passed": not failing, "why": why})
    with_rows = {exp for exp, _ in rows}
    for exp, why in problems.items():
        if exp not in with_rows:  # no declaration to take its rows from
            out.append({"quantity": exp, "paper": "-", "experiment": exp, "sim": "-", "status": why,
                        "passed": None, "why": ""})
    return out


def summary(rows: list[dict]) -> str:
    """"N rows agree, M differ: a, b, c" (and "J not evaluated: y" for rows whose checks all were
    not evaluated, "K not run: x" for rows without a result)."""
    agree = [r["quantity"] for r in rows if r["passed"] is True]
    differ = [r["quantity"] for r in rows if r["passed"] is False]
    blank = [r for r in rows if r["passed"] is None]
    unevaluated = [r["quantity"] for r in blank if r["status"].startswith(NOT_EVALUATED)]
    missing = [r["quantity"] for r in blank if not r["status"].startswith(NOT_EVALUATED)]
    text = (f"{len(agree)} row agrees" if len(agree) == 1 else f"{len(agree)} rows agree") + (
        f", {len(differ)} differs" if len(differ) == 1 else f", {len(differ)} differ") + (
        f": {', '.join(differ)}" if differ else "")
    if unevaluated:
        text += f"; {len(unevaluated)} {NOT_EVALUATED}: {', '.join(unevaluated)}"
    if missing:
        text += f"; {len(missing)} not run: {', '.join(missing)}"
    return text


def _values(runs: list[dict], tr: str, key: str) -> list[float]:
    return [r["sim"][tr][key] if r["sim"][tr][key] is not None else math.nan for r in runs]


TABLE2_HEADER = ("quantity", "Tr1 paper", "Tr1 simulated", "Tr2 paper", "Tr2 simulated")


def table2_rows(runs: list[ExperimentRun]) -> tuple[int, list[tuple[str, ...]]]:
    """Table 2 beside the paper's, and the move's other figures, from fast_positioning's complete
    runs: (how many seeds, rows of :data:`TABLE2_HEADER`'s columns, human units); (0, []) if none."""
    results = [run.result for run in runs if run.result.get("status", COMPLETE) == COMPLETE]
    rows = []
    for label, key in TABLE2_TIMES if results else ():
        cells = [label]
        for tr in ("tr1", "tr2"):
            p = paper.TABLE2[tr].get(key)
            simulated = spread(_values(results, tr, key), "s", "time")
            cells += [quantity(p, "time") if p is not None else "-", simulated]
        rows.append(tuple(cells))
    for label, key, kind, paper_text in TABLE2_OTHERS if results else ():
        cells = [label]
        for tr in ("tr1", "tr2"):
            p = paper_text if paper_text is not None else quantity(paper.TABLE2[tr][key], kind)
            cells += [p, spread(_values(results, tr, key), "", kind)]
        rows.append(tuple(cells))
    return len(results), rows


def table2(runs: list[ExperimentRun]) -> list[str]:
    """The report's Table 2 section (markdown lines; none without a complete fast_positioning run)."""
    n, rows = table2_rows(runs)
    if not rows:
        return []
    lines = ["## Table 2", "", f"Simulated: median (range) over {n} seed(s).", "",
             "| " + " | ".join(TABLE2_HEADER) + " |", "|---|---|---|---|---|"]
    lines += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
    return [*lines, ""]


def _caption(png: Path) -> str:
    """"Fig. 14: fast positioning" for fig14_fast_positioning.png."""
    m = re.match(r"fig(\d+)_(.*)", png.stem)
    return f"Fig. {m.group(1)}: {m.group(2).replace('_', ' ')}" if m else png.stem.replace("_", " ")


def figures(out: Path) -> list[str]:
    """The experiments' figures inline, :data:`FIGURES_PER_ROW` to a table row."""
    pngs = [png for name in SUITE.names() for png in sorted((out / name / "figures").glob("*.png"))]
    if not pngs:
        return []
    cells = [f"![{_caption(p)}]({p.relative_to(out).as_posix()})<br>{_caption(p)}" for p in pngs]
    lines = ["## Figures", "", "|" + " |" * FIGURES_PER_ROW, "|" + "---|" * FIGURES_PER_ROW]
    for i in range(0, len(cells), FIGURES_PER_ROW):
        group = cells[i:i + FIGURES_PER_ROW]
        lines.append("| " + " | ".join(group + [""] * (FIGURES_PER_ROW - len(group))) + " |")
    return [*lines, ""]


def cell(text: str) -> str:
    """Text for a markdown table cell: its pipes escaped ("|S| at 40 Hz")."""
    return str(text).replace("|", "\\|")


def table_line(row: dict) -> str:
    """The row's line of the report's table."""
    return "| " + " | ".join(cell(row[k]) for k in ("quantity", "paper", "sim", "status")) + " |"


def _context(results: dict[str, list[ExperimentRun]], seeds: list[int], wall_s: float) -> str:
    """The line under the summary: the seeds, the wall time, and whether it was a smoke run."""
    smoke = any(run.result.get("smoke") for runs in results.values() for run in runs)
    return (f"Seeds of the dynamic experiments: {', '.join(map(str, seeds))} (simulated: median (range) "
            f"over them); wall time {wall_s:.0f} s."
            + (" Smoke run: short records, the numbers are indicative only." if smoke else ""))


def rows_section(rows: list[dict]) -> tuple[str, list[str]]:
    """report.md's summary line, and its table with the reasons of the differing rows below (markdown
    lines): what the README shows as the example of a reproduction (docs/example_output.py prints it
    from a report.json)."""
    lines = ["| quantity | paper | simulated | status |", "|---|---|---|---|", *map(table_line, rows), ""]
    why = [r for r in rows if r["why"]]
    if why:
        lines += ["## Why rows differ", ""]
        lines += [f"{k}. **{r['quantity']}**: {r['why']}" for k, r in enumerate(why, start=1)]
        lines.append("")
    return f"**{summary(rows)}.**", lines


def write_report(out: Path, rows: list[dict], results: dict[str, list[ExperimentRun]], seeds: list[int],
                 wall_s: float) -> str:
    """Write OUT/report.md (and report.json, the rows as data); return the markdown."""
    head, body = rows_section(rows)
    lines = ["# dsa-mj: paper vs simulation", "", head, "", _context(results, seeds, wall_s), "", *body]
    lines += table2(results.get("fast_positioning", []))
    lines += figures(out)
    text = "\n".join(lines)
    with shielded():  # each file is the old one or the new one, never a part
        atomic_write_text(out / "report.md", text)
        atomic_write_json(out / "report.json", to_jsonable({"seeds": seeds, "rows": rows}))
    return text


# ---- the same on a terminal ----------------------------------------------------------------------
TERMINAL_WIDTH = 100  #: the reasons are wrapped to this width


def terminal_report(out: Path, rows: list[dict], results: dict[str, list[ExperimentRun]], seeds: list[int],
                    wall_s: float) -> str:
    """The report as ``dsa-mj reproduce`` prints it: the summary line first, the rows in aligned
    columns (status before the simulated values, which may run long), the reasons wrapped, Table 2,
    and where the figures are (OUT/report.md shows them inline)."""
    lines = [f"dsa-mj: paper vs simulation: {summary(rows)}.", _context(results, seeds, wall_s), ""]
    lines += plain_table(("quantity", "paper", "status", "simulated"),
                         [(r["quantity"], r["paper"], r["status"], r["sim"]) for r in rows])
    why = [r for r in rows if r["why"]]
    if why:
        lines += ["", "Why rows differ:"]
        for k, r in enumerate(why, start=1):
            lines += textwrap.wrap(f"{k}. {r['quantity']}: {r['why']}", TERMINAL_WIDTH,
                                   subsequent_indent=" " * (len(str(k)) + 2), break_on_hyphens=False)
    n, t2 = table2_rows(results.get("fast_positioning", []))
    if t2:
        lines += ["", f"Table 2 (simulated: median (range) over {n} seed(s)):"]
        lines += plain_table(TABLE2_HEADER, t2)
    n_figs = sum(1 for name in SUITE.names() for _ in (out / name / "figures").glob("*.png"))
    lines += ["", f"{n_figs} figures in {out}/*/figures; {out / 'report.md'} shows them inline."]
    return "\n".join(lines)
