"""Viewer layouts laid out like the paper's figures, by layout name.

Each figure is a public function returning the viewer tabs of its figure:
:func:`fig4`, :func:`fig5`, :func:`fig6`, :func:`fig7_8`, :func:`fig10_11` lay out one run
(a :class:`Panels`), :func:`fig13`, :func:`fig14_16` and :func:`twin_check` (the calibration's rig
vs twin runs, not a paper figure) several runs side by side (a list of :class:`Panels`).
:func:`blueprint` builds the whole blueprint from a layout NAME
(:data:`LAYOUTS`; None or "generic": every signal, series, events and run info) and the run
prefixes. The experiments declare which layout and runs they use; this module knows no
experiment by name, except the deprecated :data:`LEGACY_EXPERIMENT_LAYOUTS` table behind
:func:`blueprint_for`.

Series names the layouts expect (experiments log them with
:meth:`dsa_mj.record.writer.RunRecorder.log_series`): ``frf_uf_xf``, ``frf_uf_xc``,
``frf_uc_xf``, ``frf_uc_xc`` (Fig. 4 (a)-(d)); ``psd`` (Figs. 5, 16); ``breakaway`` (Fig. 6);
``open_loop`` (Fig. 7); ``sensitivity`` (Fig. 8); ``sliding_response`` (Fig. 10); ``switching``
(Fig. 11). Rerun 0.41 has no x-y line view, so these show as bar charts with the abscissa in x
units; the matplotlib figures stay the reference for those panels.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from dsa_mj.record.channels import CHANNELS, RUN_LABELS, Layout, normalise_prefix, run_label

# Magnified y ranges of the paper's panels, m (view settings only, the user can zoom out):
# Fig. 14(e)(f) show the approach to Table 2's +-30 / +-10 nm bands, (g)(h) the +-2.5 nm pp static
# error, Fig. 15(e)(f) the (sub-)micrometre static estimation error.
ERROR_ZOOM_M = 50e-9
ERROR_FINE_ZOOM_M = 5e-9
ESTIMATE_ZOOM_M = 2e-6

GENERIC = "generic"  #: the layout name of the generic layout (same as None)


class Panels:
    """View factory for one run prefix ("" for the single run, "/smc" for a named one)."""

    def __init__(self, prefix: str, layout: Layout):
        self.p = prefix
        self.layout = layout
        self.run = run_label(prefix)

    def title(self, text: str) -> str:
        """A view title, with the run's label for a named run."""
        return f"{text} ({self.run})" if self.run else text

    def ts(self, entity: str, name: str, show: Sequence[str] | None = None,
           zoom: float | None = None) -> rrb.TimeSeriesView:
        """Time series of ``entity``; ``show``: only these of its channels; ``zoom``: y range +-zoom."""
        origin = f"{self.p}/{entity}"
        overrides = None
        if show is not None:
            mask = self.layout.visible_mask(entity, show)
            if mask is not None and not all(mask):
                overrides = {origin: rr.SeriesLines.from_fields(visible_series=mask).visualizer()}
        axis = rrb.ScalarAxis(range=(-zoom, zoom)) if zoom else None
        return rrb.TimeSeriesView(origin=origin, name=self.title(name), overrides=overrides, axis_y=axis)

    def bars(self, series: str, name: str) -> rrb.BarChartView:
        """Bar chart of the series ``series`` (logged with ``log_series``)."""
        return rrb.BarChartView(origin=f"{self.p}/series/{series}", name=self.title(name))

    def signals(self) -> rrb.Vertical:
        """Every time signal of the run, one panel per entity."""
        views = [self.ts(e, f"{e.split('/')[-1]} [{self.layout.entity_unit(e)}]")
                 for e in self.layout.entities]
        views += [self.ts(e, f"{e.split('/')[-1]} [m]") for e in self.layout.derived]
        return rrb.Vertical(*views, name=self.title("signals"))


def _info(prefixes: Sequence[str]) -> rrb.Horizontal:
    events = rrb.TextLogView(origin="/", contents=[f"{p}/events" for p in prefixes], name="events")
    return rrb.Horizontal(rrb.TextDocumentView(origin="/meta/info", name="run info"), events, name="info")


# --------------------------------------------------------------------------------------------
# Several runs side by side
# --------------------------------------------------------------------------------------------


def fig13(panels: list[Panels]) -> list[Any]:
    """Fig. 13: reference, the error of each run side by side, x_f - x_c of all runs."""
    a = panels[0]
    err = [p.ts("signals/error", f"Fig. 13({'bc'[i] if i < 2 else '-'}) position error r - x_f [m]")
           for i, p in enumerate(panels)]
    rel = rrb.TimeSeriesView(origin="/", contents=[f"{p.p}/signals/relative" for p in panels],
                             name="Fig. 13(d) x_f - x_c (two interferometers) [m]")
    fig = rrb.Vertical(a.ts("signals/position", "Fig. 13(a) reference r [m]", show=("r",)),
                       rrb.Horizontal(*err), rel, name="Fig. 13")
    return [fig]


def fig14_16(panels: list[Panels]) -> list[Any]:
    """Figs. 14, 15 (one column per run, lettered as the paper for two runs) and 16 (PSD)."""
    letters = "abcdefghijkl"
    two = len(panels) == 2

    def tag(fig: int, row: int, col: int) -> str:
        return f"Fig. {fig}({letters[2 * row + col]})" if two else f"Fig. {fig}"

    cols14, cols15 = [], []
    for c, p in enumerate(panels):
        cols14.append(rrb.Vertical(
            p.ts("signals/position", f"{tag(14, 0, c)} reference r [m]", show=("r",)),
            p.ts("signals/error", f"{tag(14, 1, c)} r - x_f [m]"),
            p.ts("signals/error", f"{tag(14, 2, c)} r - x_f, magnified [m]", zoom=ERROR_ZOOM_M),
            p.ts("signals/error", f"{tag(14, 3, c)} r - x_f, magnified [m]", zoom=ERROR_FINE_ZOOM_M),
            p.ts("signals/relative", f"{tag(14, 4, c)} x_f - x_c [m]"),
            p.ts("signals/inputs", f"{tag(14, 5, c)} coarse input u_c [V]", show=("u_c",)),
            name=p.run or "run"))
        cols15.append(rrb.Vertical(
            p.ts("signals/position", f"{tag(15, 0, c)} xhat_c and x_c [m]", show=("x_c", "xhat_c")),
            p.ts("signals/estimate_error", f"{tag(15, 1, c)} xhat_c - x_c [m]"),
            p.ts("signals/estimate_error", f"{tag(15, 2, c)} xhat_c - x_c, magnified [m]",
                 zoom=ESTIMATE_ZOOM_M),
            name=p.run or "run"))
    psd = rrb.BarChartView(origin="/", contents=[f"{p.p}/series/psd/**" for p in panels],
                           name="Fig. 16 PSD of r - x_f, 1.1-1.8 s")
    return [rrb.Horizontal(*cols14, name="Fig. 14"), rrb.Horizontal(*cols15, name="Fig. 15"), psd]


def _overlay(group: list[Panels], entity: str, name: str, zoom: float | None = None) -> rrb.TimeSeriesView:
    """One time-series view of ``entity`` of every run in ``group``; ``zoom``: y range +-zoom."""
    axis = rrb.ScalarAxis(range=(-zoom, zoom)) if zoom else None
    return rrb.TimeSeriesView(origin="/", contents=[f"{p.p}/{entity}" for p in group], name=name, axis_y=axis)


def twin_check(panels: list[Panels]) -> list[Any]:
    """The twin check (``dsa-mj calibrate``): each validation move on the lab rig and on its
    calibrated twin, runs named MOVE_SIDE (e.g. tr1_rig, tr1_twin, tr1_replay). One tab per move:
    r - x_f (whole and magnified) and x_f - x_c of its runs overlaid, then u_c of each run."""
    moves: dict[str, list[Panels]] = {}
    for p in panels:
        run = p.p.strip("/")
        moves.setdefault(run.rpartition("_")[0] or run, []).append(p)
    tabs = []
    for move, group in moves.items():
        label = RUN_LABELS.get(move, move) or "run"
        sides = ", ".join(p.p.strip("/").rpartition("_")[2] or "run" for p in group)
        inputs = [p.ts("signals/inputs", "coarse input u_c [V]", show=("u_c",)) for p in group]
        tabs.append(rrb.Vertical(
            _overlay(group, "signals/error", f"{label} r - x_f [m] ({sides})"),
            _overlay(group, "signals/error", f"{label} r - x_f, magnified [m] ({sides})", ERROR_ZOOM_M),
            _overlay(group, "signals/relative", f"{label} x_f - x_c [m] ({sides})"),
            rrb.Horizontal(*inputs), name=f"{label}: rig and twin"))
    return tabs


# --------------------------------------------------------------------------------------------
# One run
# --------------------------------------------------------------------------------------------


def fig4(p: Panels) -> list[Any]:
    """Fig. 4 (a)-(d): the four FRFs u_f, u_c -> x_f, x_c."""
    grid = rrb.Grid(p.bars("frf_uf_xf", "Fig. 4(a) u_f -> x_f"), p.bars("frf_uf_xc", "Fig. 4(b) u_f -> x_c"),
                    p.bars("frf_uc_xf", "Fig. 4(c) u_c -> x_f"), p.bars("frf_uc_xc", "Fig. 4(d) u_c -> x_c"),
                    grid_columns=2, name="Fig. 4")
    return [grid, p.signals()]


def fig5(p: Panels) -> list[Any]:
    """Fig. 5: x_f with the actuators off and its PSD."""
    x_f = p.ts("signals/position", "Fig. 5(a) x_f, actuators off [m]", show=("x_f_meas", "x_f"))
    return [rrb.Vertical(x_f, p.bars("psd", "Fig. 5(b) PSD of x_f"), name="Fig. 5"), p.signals()]


def fig6(p: Panels) -> list[Any]:
    """Fig. 6: the breakaway friction histogram."""
    return [p.bars("breakaway", "Fig. 6 breakaway friction histogram"), p.signals()]


def fig7_8(p: Panels) -> list[Any]:
    """Figs. 7, 8: open loop and sensitivity of the fine actuation, with the time signals."""
    return [rrb.Horizontal(p.bars("open_loop", "Fig. 7 open loop of the fine actuation"),
                           p.bars("sensitivity", "Fig. 8 sensitivity of the fine actuation"),
                           name="Figs. 7, 8"),
            rrb.Vertical(p.ts("signals/error", "position error r - x_f [m]"),
                         p.ts("signals/inputs", "fine input u_f [V]", show=("u_f",)), name="time domain"),
            p.signals()]


def fig10_11(p: Panels) -> list[Any]:
    """Figs. 10, 11: response in the sliding mode and the switching law, with r_c, x_c, sigma, u_c."""
    return [rrb.Horizontal(p.bars("sliding_response", "Fig. 10 response in the sliding mode"),
                           p.bars("switching", "Fig. 11 switching control u_sw(sigma)"), name="Figs. 10, 11"),
            rrb.Vertical(p.ts("signals/position", "r_c and x_c [m]", show=("r_c", "x_c")),
                         p.ts("signals/smc", "sliding variable sigma"),
                         p.ts("signals/inputs", "coarse input u_c [V]", show=("u_c",)), name="time domain"),
            p.signals()]


#: layouts of one run, by name
SINGLE_RUN_LAYOUTS: dict[str, Callable[[Panels], list[Any]]] = {
    "fig4": fig4, "fig5": fig5, "fig6": fig6, "fig7_8": fig7_8, "fig10_11": fig10_11}
#: layouts of several runs side by side, by name
MULTI_RUN_LAYOUTS: dict[str, Callable[[list[Panels]], list[Any]]] = {"fig13": fig13, "fig14_16": fig14_16,
                                                                    "twin_check": twin_check}
#: every layout name :func:`blueprint` accepts besides None / :data:`GENERIC`
LAYOUTS = (*SINGLE_RUN_LAYOUTS, *MULTI_RUN_LAYOUTS)


def check_layout(layout: str | None) -> str | None:
    """``layout`` if it names a layout (None and :data:`GENERIC` included); ValueError otherwise."""
    if layout is not None and layout != GENERIC and layout not in LAYOUTS:
        raise ValueError(f"unknown blueprint layout {layout!r}; choose one of {', '.join(LAYOUTS)} "
                         f"or {GENERIC!r}")
    return layout


def blueprint(layout: str | None, runs: Sequence[str] = (), channels: Sequence[str] = CHANNELS,
              groups: Mapping[str, Sequence[str]] | None = None) -> rrb.Blueprint:
    """The viewer blueprint of the layout named ``layout`` for the runs ``runs``.

    layout: a name of :data:`LAYOUTS`, or None / :data:`GENERIC` for the generic layout (every
        signal, series, events, run info). A one-run layout (:data:`SINGLE_RUN_LAYOUTS`) takes
        at most one run.
    runs: run prefixes (e.g. ("smc", "leadlag")); none: a single run at the root.
    channels, groups: the channels recorded and their grouping (see :class:`Layout`).
    Every layout ends with a "signals" tab and an "info" tab (run info and events).
    """
    check_layout(layout)
    grouped = Layout.of(channels, groups)
    prefixes = [normalise_prefix(r) for r in runs] or [""]
    panels = [Panels(p, grouped) for p in prefixes]
    if layout in MULTI_RUN_LAYOUTS:
        tabs = MULTI_RUN_LAYOUTS[layout](panels)
        tabs += [rrb.Tabs(*[p.signals() for p in panels], name="signals")]
    elif layout in SINGLE_RUN_LAYOUTS:
        if len(panels) != 1:
            raise ValueError(f"blueprint layout {layout!r} lays out one run, got {len(panels)}: "
                             f"{', '.join(runs)}")
        tabs = SINGLE_RUN_LAYOUTS[layout](panels[0])
    else:
        tabs = [rrb.Horizontal(*[p.signals() for p in panels], name="signals"),
                rrb.BarChartView(origin="/", contents=[f"{p.p}/series/**" for p in panels], name="series")]
    tabs.append(_info(prefixes))
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(timeline="sim_time"), collapse_panels=False)
