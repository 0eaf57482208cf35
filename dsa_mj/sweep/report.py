"""A sweep's report: DIR/report.md, DIR/report.json and DIR/figures/*.png.

* the fraction of tasks that meet each of the paper's claims the experiment declares
  (``Experiment.claims``: all the checks of its report rows, by their row ids, or a figure's
  bound; for fast_positioning: static precision, Tr1 in +-30 nm within 420 ms, x_f - x_c, speed),
  and the pass fraction of every check;
* the distribution of each headline figure (median, 5 % and 95 % quantiles, min, max) in human
  units, with histograms;
* its sensitivity to each swept key: Spearman's rank correlation (scipy.stats.spearmanr) over the
  tasks that ran, with scatter plots.

Failed tasks count as not meeting a claim; a figure that is nan (e.g. a move that never settled)
is left out of its distribution and counted.
"""

from __future__ import annotations

import itertools
import math
import statistics
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from dsa_mj.runtime.files import atomic_write_json, atomic_write_text
from dsa_mj.runtime.interrupts import shielded
from dsa_mj.runtime.text_table import plain_table
from dsa_mj.sweep import store as sweep_store
from dsa_mj.sweep.spec import SweepSpec
from dsa_mj.units import axis_scale, spread

#: rank correlations with p below this are marked in the report
P_MARK = 0.01

#: a reported figure: (column, label, factor from SI to its display unit, display unit)
Figure = tuple[str, str, float, str]
# (column, label, kind of quantity: its display unit, dsa_mj/units.py) per experiment
HEADLINES: dict[str, tuple[tuple[str, str, str], ...]] = {
    "fast_positioning": (*(
        (f"{tr}.{key}", f"{tr.capitalize()} {label}", unit) for tr in ("tr1", "tr2") for key, label, unit in (
            ("positioning_30nm_s", "positioning to +-30 nm", "time"),
            ("settling_30nm_s", "settling to +-30 nm", "time"),
            ("settling_10nm_s", "settling to +-10 nm", "time"),
            ("static_pp_m", "static precision (pp)", "error"),
            ("max_abs_error_motion_m", "max |r - x_f| in motion", "error"),
            ("max_abs_rel_m", "max |x_f - x_c|", "relative"),
            ("kf_error_motion_m", "Kalman error on x_c in motion", "relative"),  # tens of um
            ("max_speed_m_per_s", "max speed", "velocity"),
            ("max_force_N", "max coarse force", "force"),
        )), ("disturbance_reduction", "disturbance reduction", "percent")),
    "control_comparison": (
        ("smc.max_abs_error_m", "SMC max |r - x_f|", "error"),
        ("leadlag.max_abs_error_m", "lead-lag max |r - x_f|", "error"),
        ("smc.max_abs_rel_m", "SMC max |x_f - x_c|", "relative"),
        ("leadlag.max_abs_rel_m", "lead-lag max |x_f - x_c|", "relative"),
        ("rel_reduction", "x_f - x_c reduction by the SMC", "percent"),
    ),
}

def column(table: pa.Table, name: str) -> np.ndarray:
    """A column as floats (nan for null or missing)."""
    if name not in table.column_names:
        return np.full(table.num_rows, np.nan)
    return np.array([np.nan if v is None else float(v) for v in table.column(name).to_pylist()])


def _bool_column(table: pa.Table, name: str) -> np.ndarray:
    return np.array([v is True for v in table.column(name).to_pylist()], dtype=bool)


def _kind_of(name: str) -> str:
    """The kind of a figure from its SI suffix (lengths as errors: nm)."""
    for suffix, kind in (("_m_per_s", "velocity"), ("_s", "time"), ("_m", "error"), ("_V", "voltage"),
                         ("_N", "force"), ("_hz", "frequency")):
        if name.endswith(suffix):
            return kind
    return "ratio"


def headlines(table: pa.Table, spec: SweepSpec) -> list[Figure]:
    """The figures to report, (column, label, SI-to-display factor, display unit): the
    experiment's list, or every numeric figure that varies."""
    return [(name, label, *axis_scale(kind)) for name, label, kind in _headline_kinds(table, spec)]


def _headline_kinds(table: pa.Table, spec: SweepSpec) -> list[tuple[str, str, str]]:
    if spec.experiment in HEADLINES:
        return [h for h in HEADLINES[spec.experiment] if h[0] in table.column_names]
    meta = {"task_id", "seed", "wall_s", *(a.key for a in spec.axes)}
    out = []
    for name in table.column_names:
        floating = pa.types.is_floating(table.schema.field(name).type)
        if name in meta or name.startswith("check.") or not floating:
            continue
        x = column(table, name)
        if np.isfinite(x).sum() > 1 and np.nanmax(x) > np.nanmin(x):
            out.append((name, name, _kind_of(name)))
    return out


def claims(table: pa.Table, spec: SweepSpec) -> list[dict[str, Any]]:
    """Per claim of the experiment's declaration (``Experiment.claims``, experiments/registry.py):
    its label, how many tasks meet it, of how many. A claim by report rows reads the ``row.<id>``
    columns (all the checks of that row pass; a failed task's is null: not met); ValueError if a
    claim selects no column of a table that has a task that ran."""
    ran = "status" in table.column_names and "ok" in table.column("status").to_pylist()
    out = []
    met_all = np.ones(table.num_rows, dtype=bool)
    for claim, met in _claim_met(table, spec):
        if claim.rows:
            names = [f"{sweep_store.ROW_PREFIX}{r}" for r in claim.rows]
            missing = [n for n in names if n not in table.column_names]
            if missing and ran:
                raise ValueError(f"{spec.experiment}: claim {claim.label!r} selects no check column "
                                 f"{missing}: no check of the tasks that ran feeds those report rows")
            source = "checks of row " + ", ".join(f"`{r}`" for r in claim.rows)
        else:
            source = f"{claim.column} <= {claim.at_most:g}"
        met_all &= met
        out.append({"claim": claim.label, "met": int(met.sum()), "of": table.num_rows, "source": source})
    if len(out) > 1:
        out.append({"claim": "all of the above", "met": int(met_all.sum()), "of": table.num_rows,
                    "source": ""})
    return out


#: the figures a cell's line shows on the terminal (report.md shows them all)
CELL_FIGURES = 3


def _claim_met(table: pa.Table, spec: SweepSpec) -> list[tuple[Any, np.ndarray]]:
    """(claim, met per task) of each claim of the experiment's declaration: by report rows, all of
    their ``row.<id>`` columns true (a missing column: not met); by a figure, its column within the bound."""
    from experiments.registry import SUITE

    out = []
    for claim in SUITE[spec.experiment].claims:
        if claim.rows:
            names = [f"{sweep_store.ROW_PREFIX}{r}" for r in claim.rows]
            met = np.logical_and.reduce([_bool_column(table, n) if n in table.column_names
                                         else np.zeros(table.num_rows, dtype=bool) for n in names])
        else:
            with np.errstate(invalid="ignore"):
                met = column(table, claim.column) <= claim.at_most
        out.append((claim, np.asarray(met, dtype=bool)))
    return out


def cells(table: pa.Table, spec: SweepSpec) -> list[dict[str, Any]]:
    """One entry per grid cell (every combination of the [grid] values, in spec order; one cell "all
    tasks" without a grid): its swept values as people read them, how many tasks ran ok of how many,
    per headline figure its median and range over the cell's ok tasks in human units (SI beside),
    and per claim how many of its tasks meet it (a failed task meets none)."""
    grid = spec.grid
    status = np.array(table.column("status").to_pylist() if table.num_rows else [], dtype=object)
    ok = status == "ok"
    kinds = _headline_kinds(table.filter(pa.array(ok, type=pa.bool_())), spec) if ok.any() else []
    met = _claim_met(table, spec) if table.num_rows else []
    combos = [dict(zip((a.key for a in grid), c, strict=True))
              for c in itertools.product(*(a.values for a in grid))] or [{}]
    out = []
    for values in combos:
        mine = np.ones(table.num_rows, dtype=bool)
        for key, v in values.items():
            mine &= np.isclose(column(table, key), v, rtol=1e-12, atol=0.0)
        figures = {}
        for name, label, kind in kinds:
            x = column(table, name)[mine & ok]
            finite = [float(v) for v in x if math.isfinite(v)]
            figures[name] = {"label": label, "median": statistics.median(finite) if finite else math.nan,
                             "min": min(finite) if finite else math.nan,
                             "max": max(finite) if finite else math.nan, "nan": int(x.size - len(finite)),
                             "text": spread(finite, "", kind) if finite else "-"}
        shown = [a.show(values[a.key]) for a in grid]
        out.append({"values": values, "label": ", ".join(shown) if shown else "all tasks",
                    "tasks": int(mine.sum()), "ok": int((mine & ok).sum()), "figures": figures,
                    "claims": [{"claim": c.label, "met": int((m & mine).sum()), "of": int(mine.sum())}
                               for c, m in met],
                    "all_claims": int(np.logical_and.reduce([m for _, m in met])[mine].sum()) if met
                    else None})
    return out


def _fraction(met: int, of: int) -> str:
    return f"{met}/{of} ({100 * met / of:.0f} %)" if of else "0/0"


def terminal_summary(out: Path, spec: SweepSpec, report: dict[str, Any]) -> str:
    """What ``dsa-mj sweep`` prints at its end: per grid cell its swept values, the tasks that ran,
    the first :data:`CELL_FIGURES` headline figures measured in some cell (median (range)) and the
    fraction meeting every claim; then one verdict line per claim over all tasks, and where the
    files are (report.md has every figure per cell)."""
    lines = [f"sweep {spec.name}: {spec.experiment}{' (smoke)' if spec.smoke else ''}, {report['tasks']} "
             f"tasks, {report['tasks'] - report['failed']} ok, {report['failed']} failed", ""]
    cell_rows = report["cells"]
    measured = [f for f in (cell_rows[0]["figures"] if cell_rows else {})  # nan in every cell: left out
                if any(c["figures"][f]["text"] != "-" for c in cell_rows)]
    first = measured[:CELL_FIGURES]
    labels = [cell_rows[0]["figures"][f]["label"] for f in first]
    judged = bool(cell_rows) and cell_rows[0]["all_claims"] is not None
    header = ("cell", "swept values", "ok", *labels, *(["all claims met"] if judged else []))
    rows = [(str(k), c["label"], f"{c['ok']}/{c['tasks']}", *(c["figures"][f]["text"] for f in first),
             *([_fraction(c["all_claims"], c["tasks"])] if judged else []))
            for k, c in enumerate(cell_rows, start=1)]
    lines += plain_table(header, rows) if cell_rows else []
    if report["claims"]:
        lines += ["", "claims (over every task; a failed task meets none):"]
        lines += [f"  {c['claim']}: {_fraction(c['met'], c['of'])}" for c in report["claims"]]
    files = [out / "report.md", out / "report.json", out / sweep_store.TABLE,
             *sorted((out / "figures").glob("*.png"))]
    lines += ["", f"files in {out}: " + ", ".join(f.relative_to(out).as_posix() for f in files if f.exists())]
    return "\n".join(lines)


def check_fractions(table: pa.Table) -> list[dict[str, Any]]:
    """Every check of the experiment: how many tasks pass it."""
    return [{"check": c.removeprefix("check."), "passed": int(_bool_column(table, c).sum()),
             "of": table.num_rows} for c in table.column_names if c.startswith("check.")]


def distribution(x: np.ndarray) -> dict[str, float]:
    """median, 5 % / 95 % quantiles, min, max of the finite values; n finite, n nan."""
    finite = x[np.isfinite(x)]
    stats = {"n": int(finite.size), "nan": int(x.size - finite.size)}
    if finite.size:
        q = np.quantile(finite, [0.5, 0.05, 0.95])
        stats |= {"median": float(q[0]), "p5": float(q[1]), "p95": float(q[2]), "min": float(finite.min()),
                  "max": float(finite.max())}
    return stats


def sensitivity(table: pa.Table, spec: SweepSpec, figures: list[Figure]) -> dict[str, dict]:
    """{figure: {key: (rho, p, n)}}: Spearman's rank correlation over the tasks with finite values."""
    from scipy.stats import spearmanr

    out: dict[str, dict] = {}
    for name, *_ in figures:
        y = column(table, name)
        out[name] = {}
        for axis in spec.axes:
            x = column(table, axis.key)
            ok = np.isfinite(x) & np.isfinite(y)
            rho = p = math.nan
            if ok.sum() > 2 and np.ptp(x[ok]) > 0 and np.ptp(y[ok]) > 0:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    res = spearmanr(x[ok], y[ok])
                rho, p = float(res.statistic), float(res.pvalue)
            out[name][axis.key] = (rho, p, int(ok.sum()))
    return out


def _cell(text: str) -> str:
    """Text for a markdown table cell ("|" escaped)."""
    return text.replace("|", "\\|")


def _g(v: float) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.3g}"


def cells_section(cell_rows: list[dict[str, Any]]) -> list[str]:
    """report.md's "Per grid cell" table: a row per cell, its swept values, the tasks that ran, each
    claim's and all claims' pass fraction, each headline figure's median (range) in human units."""
    claim_names = [c["claim"] for c in cell_rows[0]["claims"]]
    figure_names = list(cell_rows[0]["figures"])
    every = ["all claims"] if len(claim_names) > 1 else []
    head = ["cell", "swept values", "tasks ok", *claim_names, *every,
            *(cell_rows[0]["figures"][f]["label"] for f in figure_names)]
    lines = ["## Per grid cell", "", "Claims: the fraction of the cell's tasks that meet each (a failed task "
             "meets none); figures: median (range) over the cell's tasks that ran.", "",
             "| " + " | ".join(_cell(h) for h in head) + " |", "|---" * len(head) + "|"]
    for k, c in enumerate(cell_rows, start=1):
        row = [str(k), c["label"], f"{c['ok']}/{c['tasks']}",
               *(_fraction(m["met"], m["of"]) for m in c["claims"]),
               *([_fraction(c["all_claims"], c["tasks"])] if len(claim_names) > 1 else []),
               *(c["figures"][f]["text"] for f in figure_names)]
        lines.append("| " + " | ".join(_cell(x) for x in row) + " |")
    return [*lines, ""]


def write_report(out: Path, spec: SweepSpec, table: pa.Table) -> str:
    """Write DIR/report.md, DIR/report.json and DIR/figures/{distributions,sensitivity}.png; return
    the markdown."""
    out = Path(out)
    figures_dir = out / "figures"
    figures_dir.mkdir(parents=True, exist_ok=True)
    status = table.column("status").to_pylist() if table.num_rows else []
    ok_rows = table.filter(pa.array([s == "ok" for s in status], type=pa.bool_())) if status else table
    n_failed = table.num_rows - ok_rows.num_rows
    n_stopped = sum(s == "stopped" for s in status)  # a loop run stopped early: failed, said so
    figs = headlines(ok_rows, spec) if ok_rows.num_rows else []
    dists = {name: distribution(column(ok_rows, name) * factor) for name, _, factor, _ in figs}
    sens = sensitivity(ok_rows, spec, figs) if spec.axes else {}
    claim_rows = claims(table, spec) if table.num_rows else []
    wall = column(table, "wall_s")
    seeds = (f"{len(spec.seeds)} seeds ({spec.seeds[0]}..{spec.seeds[-1]})" if len(spec.seeds) > 2
             else f"seeds {', '.join(map(str, spec.seeds))}")
    design = ("controllers designed from the nominal rig (model mismatch)" if spec.design == "nominal"
              else "controllers designed from each task's rig")
    lines = [f"# Sweep {spec.name}: {spec.experiment}{' (smoke)' if spec.smoke else ''}", "",
             f"{seeds}, {design}; {table.num_rows} tasks: {ok_rows.num_rows} ok, {n_failed} failed"
             f"{f' ({n_stopped} stopped early)' if n_stopped else ''}. "
             f"Task time: median {_g(np.nanmedian(wall) if np.isfinite(wall).any() else math.nan)} s, "
             f"total {_g(np.nansum(wall))} s of worker time.", ""]
    if spec.axes:
        lines += ["## Swept keys", "", "| key | values | sets |", "|---|---|---|"]
        lines += [f"| `{a.key}` | {a.describe()} | {', '.join(a.paths)} |" for a in spec.axes]
        lines += ["", "x[...]: factors on the nominal value; one draw per seed for random keys.", ""]
    if claim_rows:
        lines += ["## The paper's claims", "", "| claim | tasks meeting it | from |", "|---|---|---|"]
        lines += [f"| {_cell(c['claim'])} | {c['met']}/{c['of']} ({100 * c['met'] / max(c['of'], 1):.0f} %)"
                  f" | {c['source']} |" for c in claim_rows]
        lines += ["", "Failed tasks (stopped ones too) count as not meeting a claim.", ""]
    cell_rows = cells(table, spec) if table.num_rows else []
    if cell_rows:
        lines += cells_section(cell_rows)
    if figs:
        lines += ["## Distributions", "", f"Over the {ok_rows.num_rows} tasks that ran; nan: the figure does "
                  "not exist for that task (e.g. a move that never settled).", "",
                  "| figure | unit | median | 5 % | 95 % | min | max | nan |", "|---" * 8 + "|"]
        for name, label, _, unit in figs:
            d = dists[name]
            lines.append(f"| {_cell(label)} (`{name}`) | {unit} | " + " | ".join(
                _g(d.get(k, math.nan)) for k in ("median", "p5", "p95", "min", "max")) + f" | {d['nan']} |")
        lines += ["", *_images("distributions", len(figs), DISTRIBUTION_COLUMNS), ""]
    if sens:
        keys = [a.key for a in spec.axes]
        lines += ["## Sensitivity", "", f"Spearman's rank correlation of each figure with each swept key "
                  f"(* p < {P_MARK:g}).", "", "| figure | " + " | ".join(f"`{k}`" for k in keys) + " |",
                  "|---|" + "---|" * len(keys)]
        for name, label, *_ in figs:
            rhos = [_g(rho) + ("*" if p < P_MARK else "") for rho, p, _ in (sens[name][k] for k in keys)]
            lines.append(f"| {_cell(label)} | " + " | ".join(rhos) + " |")
        lines += ["", *_images("sensitivity", len(figs) * len(keys), SENSITIVITY_COLUMNS), ""]
    fractions = check_fractions(table) if table.num_rows else []
    if fractions:
        lines += [f"## Every check of {spec.experiment}", "", "| check | tasks passing |", "|---|---|"]
        lines += [f"| {_cell(c['check'])} | {c['passed']}/{c['of']} |" for c in fractions]
        lines.append("")
    if n_failed:
        failed = table.filter(pa.array([s != "ok" for s in status], type=pa.bool_()))
        lines += ["## Failed tasks", "", "| task | seed | status | error |", "|---|---|---|---|"]
        for r in failed.select(["task_id", "seed", "status", "error"]).to_pylist()[:50]:
            lines.append(f"| {r['task_id']} | {r['seed']} | {r['status']} | {_cell(r['error'] or '')} |")
        lines.append("")
    text = "\n".join(lines)
    if figs:  # the figures first: a report is never left pointing at figures not drawn yet
        _plot_distributions(figures_dir / "distributions.png", ok_rows, figs)
        if spec.axes:
            _plot_sensitivity(figures_dir / "sensitivity.png", ok_rows, spec, figs, sens)
    report = {"experiment": spec.experiment, "tasks": table.num_rows, "failed": n_failed,
              "stopped": n_stopped, "claims": claim_rows, "cells": cell_rows,
              "distributions": {name: {"unit": unit, **dists[name]} for name, _, _, unit in figs},
              "sensitivity": {f: {k: {"rho": v[0], "p": v[1], "n": v[2]} for k, v in d.items()}
                              for f, d in sens.items()},
              "checks": fractions}
    with shielded():  # each file the old one or the new one, never a part
        atomic_write_json(out / "report.json", report, allow_nan=True)
        atomic_write_text(out / "report.md", text)
    return text


#: panels of a figure page: columns, and rows at most (more panels go on further pages, NAME_2.png ...)
DISTRIBUTION_COLUMNS, SENSITIVITY_COLUMNS, PAGE_ROWS = 4, 5, 8
PANEL_IN = (3.0, 2.3)  #: a panel's size, inches
DPI = 80  #: so a page is at most 5 x 3.0 x 80 = 1200 px wide and 8 x 2.3 x 80 = 1472 px high


def page_names(stem: str, panels: int, columns: int) -> list[str]:
    """The files a figure of ``panels`` panels is drawn in: stem.png, stem_2.png, ... (figures/)."""
    pages = max(1, math.ceil(panels / (columns * PAGE_ROWS)))
    return [f"{stem}.png" if k == 0 else f"{stem}_{k + 1}.png" for k in range(pages)]


def _images(stem: str, panels: int, columns: int) -> list[str]:
    return [f"![{stem}](figures/{name})" for name in page_names(stem, panels, columns)]


def _pages(folder: Path, stem: str, panels: list, columns: int, draw, title: str) -> None:
    """Draw ``panels`` (each drawn by ``draw(ax, panel)``) on pages of ``columns`` x at most
    :data:`PAGE_ROWS` panels of :data:`PANEL_IN`, at :data:`DPI`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per_page = columns * PAGE_ROWS
    names = page_names(stem, len(panels), columns)
    for k, name in enumerate(names):
        chunk = panels[k * per_page:(k + 1) * per_page]
        ncols = min(columns, len(chunk))
        nrows = math.ceil(len(chunk) / ncols)
        fig, axes = plt.subplots(nrows, ncols, figsize=(PANEL_IN[0] * ncols, PANEL_IN[1] * nrows + 0.4),
                                 squeeze=False)
        for ax, panel in zip(axes.flat, chunk, strict=False):
            draw(ax, panel)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        for ax in list(axes.flat)[len(chunk):]:
            ax.set_visible(False)
        fig.suptitle(title + (f" ({k + 1}/{len(names)})" if len(names) > 1 else ""), fontsize=10)
        fig.tight_layout()
        fig.savefig(folder / name, dpi=DPI)
        plt.close(fig)


def _plot_distributions(path: Path, table: pa.Table, figs: list[Figure]) -> None:
    def draw(ax, fig_entry) -> None:
        name, label, factor, unit = fig_entry
        x = column(table, name) * factor
        finite = x[np.isfinite(x)]
        if finite.size:
            ax.hist(finite, bins=min(30, max(5, finite.size // 3)), color="tab:blue", alpha=0.8)
        nan = x.size - finite.size
        ax.set_title(label + (f" ({nan} nan)" if nan else ""), fontsize=8)
        ax.set_xlabel(unit, fontsize=8)

    _pages(path.parent, path.stem, list(figs), DISTRIBUTION_COLUMNS, draw,
           f"Distributions over {table.num_rows} tasks")


def _plot_sensitivity(path: Path, table: pa.Table, spec: SweepSpec, figs: list[Figure],
                      sens: dict[str, dict]) -> None:
    def draw(ax, panel) -> None:
        (name, label, factor, unit), axis = panel
        ax.plot(column(table, axis.key), column(table, name) * factor, ".", ms=4, color="tab:blue")
        rho, p, _ = sens[name][axis.key]
        ax.set_title(f"{label}\nrho {_g(rho)}" + ("*" if p < P_MARK else ""), fontsize=8)
        ax.set_ylabel(unit, fontsize=8)
        unit_x = " (x nominal)" if axis.relative else f" ({axis.unit})" if axis.unit else ""
        ax.set_xlabel(axis.key + unit_x, fontsize=8)

    panels = [(f, axis) for f in figs for axis in spec.axes]
    _pages(path.parent, path.stem, panels, SENSITIVITY_COLUMNS, draw,
           f"Sensitivity: each figure against each swept key (* p < {P_MARK:g})")
