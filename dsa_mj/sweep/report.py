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

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from dsa_mj.runtime.files import atomic_write_json, atomic_write_text
from dsa_mj.runtime.interrupts import shielded
from dsa_mj.sweep import store as sweep_store
from dsa_mj.sweep.spec import SweepSpec
from dsa_mj.units import axis_scale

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
    from experiments.registry import SUITE

    ran = "status" in table.column_names and "ok" in table.column("status").to_pylist()
    out = []
    met_all = np.ones(table.num_rows, dtype=bool)
    for claim in SUITE[spec.experiment].claims:
        if claim.rows:
            names = [f"{sweep_store.ROW_PREFIX}{r}" for r in claim.rows]
            missing = [n for n in names if n not in table.column_names]
            if missing and ran:
                raise ValueError(f"{spec.experiment}: claim {claim.label!r} selects no check column "
                                 f"{missing}: no check of the tasks that ran feeds those report rows")
            met = np.logical_and.reduce([_bool_column(table, n) if n in table.column_names
                                         else np.zeros(table.num_rows, dtype=bool) for n in names])
            source = "checks of row " + ", ".join(f"`{r}`" for r in claim.rows)
        else:
            with np.errstate(invalid="ignore"):
                met = column(table, claim.column) <= claim.at_most
            source = f"{claim.column} <= {claim.at_most:g}"
        met_all &= met
        out.append({"claim": claim.label, "met": int(met.sum()), "of": table.num_rows, "source": source})
    if len(out) > 1:
        out.append({"claim": "all of the above", "met": int(met_all.sum()), "of": table.num_rows,
                    "source": ""})
    return out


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
    if figs:
        lines += ["## Distributions", "", f"Over the {ok_rows.num_rows} tasks that ran; nan: the figure does "
                  "not exist for that task (e.g. a move that never settled).", "",
                  "| figure | unit | median | 5 % | 95 % | min | max | nan |", "|---" * 8 + "|"]
        for name, label, _, unit in figs:
            d = dists[name]
            lines.append(f"| {_cell(label)} (`{name}`) | {unit} | " + " | ".join(
                _g(d.get(k, math.nan)) for k in ("median", "p5", "p95", "min", "max")) + f" | {d['nan']} |")
        lines += ["", "![distributions](figures/distributions.png)", ""]
    if sens:
        keys = [a.key for a in spec.axes]
        lines += ["## Sensitivity", "", f"Spearman's rank correlation of each figure with each swept key "
                  f"(* p < {P_MARK:g}).", "", "| figure | " + " | ".join(f"`{k}`" for k in keys) + " |",
                  "|---|" + "---|" * len(keys)]
        for name, label, *_ in figs:
            cells = [_g(rho) + ("*" if p < P_MARK else "") for rho, p, _ in (sens[name][k] for k in keys)]
            lines.append(f"| {_cell(label)} | " + " | ".join(cells) + " |")
        lines += ["", "![sensitivity](figures/sensitivity.png)", ""]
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
              "stopped": n_stopped, "claims": claim_rows,
              "distributions": {name: {"unit": unit, **dists[name]} for name, _, _, unit in figs},
              "sensitivity": {f: {k: {"rho": v[0], "p": v[1], "n": v[2]} for k, v in d.items()}
                              for f, d in sens.items()},
              "checks": fractions}
    with shielded():  # each file the old one or the new one, never a part
        atomic_write_json(out / "report.json", report, allow_nan=True)
        atomic_write_text(out / "report.md", text)
    return text


def _plot_distributions(path: Path, table: pa.Table, figs: list[Figure]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncols = 4
    nrows = math.ceil(len(figs) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.2 * ncols, 2.4 * nrows), squeeze=False)
    for ax, (name, label, factor, unit) in zip(axes.flat, figs, strict=False):
        x = column(table, name) * factor
        finite = x[np.isfinite(x)]
        if finite.size:
            ax.hist(finite, bins=min(30, max(5, finite.size // 3)), color="tab:blue", alpha=0.8)
        nan = x.size - finite.size
        ax.set_title(label + (f" ({nan} nan)" if nan else ""), fontsize=8)
        ax.set_xlabel(unit, fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(figs):]:
        ax.set_visible(False)
    fig.suptitle(f"Distributions over {table.num_rows} tasks", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_sensitivity(path: Path, table: pa.Table, spec: SweepSpec, figs: list[Figure],
                      sens: dict[str, dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes_spec = spec.axes
    fig, axes = plt.subplots(len(figs), len(axes_spec), figsize=(2.2 * len(axes_spec), 1.7 * len(figs)),
                             squeeze=False, sharex="col")
    for i, (name, label, factor, unit) in enumerate(figs):
        y = column(table, name) * factor
        for j, axis in enumerate(axes_spec):
            ax = axes[i, j]
            ax.plot(column(table, axis.key), y, ".", ms=3, color="tab:blue")
            rho, p, _ = sens[name][axis.key]
            ax.set_title(f"rho {_g(rho)}" + ("*" if p < P_MARK else ""), fontsize=7)
            ax.tick_params(labelsize=6)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(f"{label}\n({unit})", fontsize=6)
            if i == len(figs) - 1:
                ax.set_xlabel(axis.key + (" (x nominal)" if axis.relative else ""), fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
