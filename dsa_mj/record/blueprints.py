"""Viewer layouts laid out like the paper's figures, by layout name.

Each figure is a public function returning the viewer tabs of its figure:
:func:`fig4`, :func:`fig5`, :func:`fig6`, :func:`fig7_8`, :func:`fig10_11` lay out one run
(a :class:`Panels`), :func:`fig13`, :func:`fig14_16` and :func:`twin_check` (the calibration's rig
vs twin runs, not a paper figure) several runs side by side (a list of :class:`Panels`).
:func:`blueprint` builds the whole blueprint from a layout NAME
(:data:`LAYOUTS`; None or "generic": every signal, events and run info) and the run
prefixes. The experiments declare which layout and runs they use; this module knows no
experiment by name.

Units and ranges: every time-series view shows its channels in their display units
(:mod:`dsa_mj.record.channels`: r - x_f in nm, x_f - x_c in um, positions in mm, inputs in V),
named in the view's title ("... r - x_f [nm]"); the y ranges of the paper's magnified panels are
fixed (:data:`FIG13_ERROR_RANGE_M` ...; the constants are SI, converted to the view's unit here).
A fixed range clips what exceeds it, so each one has an auto-ranged view of the same signal beside
it in its figure: Fig. 14(c)(d) for (e)-(h), Fig. 15(c)(d) for (e)(f), an extra "full range" view
for Fig. 13(b)(c). x_f - x_c cannot exceed the +-1 mm stroke (the loop stops at the end stop).

Series (non-time arrays, logged with :meth:`dsa_mj.record.writer.RunRecorder.log_series`): one
quantity per series and per view, titled "quantity [y unit] vs x [x unit]" ("Fig. 4(a) u_f ->
x_f, magnitude [dB re 1 m/V] vs f [Hz]"), in the paper's units: Bode magnitudes in dB
(:data:`FRF_MAGNITUDE_UNIT`, :data:`RATIO_DB_UNIT`), phases in deg, frequencies in Hz, PSDs in
nm^2/Hz, forces in N, positions in mm, voltages in V. The names the layouts expect (and the
display the experiments log them in; tests/test_experiments.py checks that every recording's
series are shown in the unit their view names):

- Fig. 4 (a)-(d): ``frf_uf_xf_magnitude``, ``frf_uf_xf_phase`` (and ``frf_uf_xc_``, ``frf_uc_xf_``,
  ``frf_uc_xc_``; on a lab rig ``frf_uc_xc_rest_`` besides (d)): |H| in m/V shown in dB re 1 m/V,
  phase in deg;
- Figs. 5, 16: ``psd`` (m^2/Hz shown in nm^2/Hz); Fig. 6: ``breakaway`` (count per 2.5 N bin),
  ``breakaway_map`` / ``friction_map`` (N along x_c in mm);
- Fig. 7: ``open_loop_magnitude`` (|L| shown in dB), ``open_loop_phase`` (deg); Fig. 8:
  ``sensitivity``, ``sensitivity_measured`` (|S| shown in dB);
- Fig. 10: ``sliding_response_magnitude`` (dB), ``sliding_response_phase`` (deg); Fig. 11:
  ``switching`` (V against sigma).

A series no view of the layout shows (every series of the generic layout) gets a view of its own,
titled with its units, in a "series" tab of the blueprint the recorder sends again as it closes
(:func:`unshown_series`). Rerun 0.41 has no x-y line view, so series show as bar charts with the
abscissa in x units; the matplotlib figures (the same units) stay the reference for those panels.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from dsa_mj import paper
from dsa_mj.record.channels import (
    CHANNELS,
    CONTROLLER_ENTITY,
    RUN_LABELS,
    ChannelInfo,
    Layout,
    channel_info,
    derived_info,
    normalise_prefix,
    run_label,
)
from dsa_mj.units import axis_scale, db_unit, psd_scale

# Fixed y ranges (+-, m) of the paper's panels, from its text (view settings: the user can zoom out).
#: Fig. 13(b)(c): r - x_f "less than +-100 nm even during motion" (Sec. 5.1)
FIG13_ERROR_RANGE_M = paper.TR3_ERROR_BOUND_M
#: Fig. 13(d), Fig. 14(i)(j): x_f - x_c against the fine stroke, "+-1 mm" (Secs. 2, 5.1, 5.2)
STROKE_RANGE_M = paper.FINE_STROKE_M
#: Fig. 14(e)(f): the convergence into Table 2's +-30 and +-10 nm bands (Sec. 5.3)
FIG14_ERROR_RANGE_M = 40e-9
#: Fig. 14(g)(h): the +-2.5 nm_pp static precision (Sec. 5.2)
FIG14_STATIC_RANGE_M = paper.STATIC_PP_M  # +-5 nm: twice the +-2.5 nm band
#: Fig. 15(e)(f): the "(sub) micrometer" estimation error at rest (Sec. 5.2)
FIG15_ESTIMATE_RANGE_M = 2e-6
#: the PSDs (Figs. 5, 16) are shown in nm^2/Hz
PSD_UNIT = psd_scale("error")[1]
#: Fig. 4's Bode magnitudes: |H| in m/V shown as 20 log10(|H| / 1 m/V)
FRF_MAGNITUDE_UNIT = db_unit("m/V")
#: the magnitudes of ratios (open loop, sensitivity, r_c -> x_c) in dB
RATIO_DB_UNIT = db_unit("")
PHASE_UNIT = "deg"  #: phases (Figs. 4, 7, 10)
FREQUENCY_UNIT = "Hz"  #: the abscissa of the frequency responses and PSDs
POSITION_UNIT = axis_scale("position")[1]  #: positions along the rail (Fig. 6's map), mm

GENERIC = "generic"  #: the layout name of the generic layout (same as None)
UNITLESS = ("", "-", "1")


class Panels:
    """View factory for one run prefix ("" for the single run, "/smc" for a named one)."""

    def __init__(self, prefix: str, layout: Layout):
        self.p = prefix
        self.layout = layout
        self.run = run_label(prefix)
        self.shown_series: set[str] = set()  #: the series the views made so far show

    def title(self, text: str) -> str:
        """A view title, with the run's label for a named run."""
        return f"{text} ({self.run})" if self.run else text

    def shown(self, entity: str, show: Sequence[str] | None = None) -> list[ChannelInfo]:
        """How the channels a view of ``entity`` shows are displayed (none if it is not recorded)."""
        if entity in self.layout.derived:
            return [derived_info(entity)]
        return [channel_info(c) for c in self.layout.entities.get(entity, ()) if show is None or c in show]

    def unit(self, entity: str, show: Sequence[str] | None = None) -> str:
        """The display unit of the shown channels, "-" if they differ."""
        units = {i.display_unit for i in self.shown(entity, show)}
        return units.pop() if len(units) == 1 else "-"

    def axis(self, entity: str, show: Sequence[str] | None, range_m: float | None) -> rrb.ScalarAxis | None:
        """The y axis +-range_m (SI) in the shown channels' display unit; None: auto-ranged."""
        if not range_m:
            return None
        scales = {i.scale for i in self.shown(entity, show)} or {1.0}
        if len(scales) != 1:
            raise ValueError(f"{entity}: one y range for channels in different display units")
        scale = scales.pop()
        return rrb.ScalarAxis(range=(-range_m * scale, range_m * scale))

    def ts(self, entity: str, name: str, show: Sequence[str] | None = None,
           range_m: float | None = None) -> rrb.TimeSeriesView:
        """Time series of ``entity`` titled "name [unit]"; ``show``: only these of its channels;
        ``range_m``: y range +-range_m (SI), shown in the display unit."""
        origin = f"{self.p}/{entity}"
        overrides = None
        if show is not None:
            mask = self.layout.visible_mask(entity, show)
            if mask is not None and not all(mask):
                overrides = {origin: rr.SeriesLines.from_fields(visible_series=mask).visualizer()}
        return rrb.TimeSeriesView(origin=origin, name=self.title(with_unit(name, self.unit(entity, show))),
                                  overrides=overrides, axis_y=self.axis(entity, show, range_m))

    def bars(self, series: str | Sequence[str], name: str, unit: str, x_label: str = "f",
             x_unit: str = FREQUENCY_UNIT) -> rrb.BarChartView:
        """Bar chart of the series ``series`` (one name, or several in the same units), titled
        "name [unit] vs x_label [x_unit]" (:func:`series_title`)."""
        names = (series,) if isinstance(series, str) else tuple(series)
        self.shown_series.update(names)
        title = self.title(series_title(name, unit, x_label, x_unit))
        if len(names) == 1:
            return rrb.BarChartView(origin=f"{self.p}/series/{names[0]}", name=title)
        return rrb.BarChartView(origin=f"{self.p}/series", name=title,
                                contents=[f"{self.p}/series/{n}/**" for n in names])

    def series_views(self, series: Mapping[str, Mapping[str, Any]]) -> list[rrb.BarChartView]:
        """A view of each series of ``series`` ({name: its layout document entry}) not shown yet,
        titled with its display units."""
        return [self.bars(name, name, info.get("y_display_unit", info.get("y_unit", "")),
                          info.get("x_label", "x"), info.get("x_display_unit", info.get("x_unit", "")))
                for name, info in series.items() if name not in self.shown_series]

    def controller_view(self, name: str, unit: str) -> rrb.TimeSeriesView:
        """The time series of a controller's own signal ``name`` (recorded in ``unit``, SI)."""
        return rrb.TimeSeriesView(origin=f"{self.p}/{CONTROLLER_ENTITY}/{name}",
                                  name=self.title(with_unit(name, unit)))

    def signals(self) -> rrb.Vertical:
        """Every time signal of the run, one panel per entity, auto-ranged."""
        views = [self.ts(e, e.split("/")[-1]) for e in (*self.layout.entities, *self.layout.derived)]
        return rrb.Vertical(*views, name=self.title("signals"))


def _info(prefixes: Sequence[str]) -> rrb.Horizontal:
    events = rrb.TextLogView(origin="/", contents=[f"{p}/events" for p in prefixes], name="events")
    return rrb.Horizontal(rrb.TextDocumentView(origin="/meta/info", name="run info"), events, name="info")


def with_unit(name: str, unit: str) -> str:
    """"name [unit]", or the name alone for a unitless signal."""
    return name if unit in UNITLESS else f"{name} [{unit}]"


def series_title(name: str, unit: str, x_label: str = "f", x_unit: str = FREQUENCY_UNIT) -> str:
    """The title of a series view: "name [unit] vs x_label [x_unit]" (no brackets for a unitless
    one), e.g. "Fig. 4(a) u_f -> x_f, magnitude [dB re 1 m/V] vs f [Hz]"."""
    return f"{with_unit(name, unit)} {with_unit(f'vs {x_label}', x_unit)}"


def _together(panels: list[Panels], entity: str, name: str,
              range_m: float | None = None) -> rrb.TimeSeriesView:
    """One view of ``entity`` of every run (each line named by its run)."""
    first = panels[0]
    return rrb.TimeSeriesView(origin="/", contents=[f"{p.p}/{entity}" for p in panels],
                              name=with_unit(name, first.unit(entity)),
                              axis_y=first.axis(entity, None, range_m))


# --------------------------------------------------------------------------------------------
# Several runs side by side
# --------------------------------------------------------------------------------------------


def fig13(panels: list[Panels]) -> list[Any]:
    """Fig. 13: (a) reference, (b)(c) the error of each run side by side at the paper's +-100 nm
    (and both runs auto-ranged below), (d) x_f - x_c of all runs against the +-1 mm stroke."""
    a = panels[0]
    err = [p.ts("signals/error", f"Fig. 13({'bc'[i] if i < 2 else '-'}) position error r - x_f",
                range_m=FIG13_ERROR_RANGE_M) for i, p in enumerate(panels)]
    full = _together(panels, "signals/error", "Fig. 13(b)(c) r - x_f, full range")
    rel = _together(panels, "signals/relative", "Fig. 13(d) x_f - x_c (two interferometers)",
                    range_m=STROKE_RANGE_M)
    fig = rrb.Vertical(a.ts("signals/position", "Fig. 13(a) reference r", show=("r",)),
                       rrb.Horizontal(*err), full, rel, name="Fig. 13")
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
            p.ts("signals/position", f"{tag(14, 0, c)} reference r", show=("r",)),
            p.ts("signals/error", f"{tag(14, 1, c)} r - x_f"),
            p.ts("signals/error", f"{tag(14, 2, c)} r - x_f, magnified", range_m=FIG14_ERROR_RANGE_M),
            p.ts("signals/error", f"{tag(14, 3, c)} r - x_f, magnified", range_m=FIG14_STATIC_RANGE_M),
            p.ts("signals/relative", f"{tag(14, 4, c)} x_f - x_c", range_m=STROKE_RANGE_M),
            p.ts("signals/inputs", f"{tag(14, 5, c)} coarse input u_c", show=("u_c",)),
            name=p.run or "run"))
        cols15.append(rrb.Vertical(
            p.ts("signals/position", f"{tag(15, 0, c)} xhat_c and x_c", show=("x_c", "xhat_c")),
            p.ts("signals/estimate_error", f"{tag(15, 1, c)} xhat_c - x_c"),
            p.ts("signals/estimate_error", f"{tag(15, 2, c)} xhat_c - x_c, magnified",
                 range_m=FIG15_ESTIMATE_RANGE_M),
            name=p.run or "run"))
    for p in panels:
        p.shown_series.add("psd")
    psd = rrb.BarChartView(origin="/", contents=[f"{p.p}/series/psd/**" for p in panels],
                           name=series_title("Fig. 16 PSD of r - x_f, 1.1-1.8 s", PSD_UNIT))
    return [rrb.Horizontal(*cols14, name="Fig. 14"), rrb.Horizontal(*cols15, name="Fig. 15"), psd]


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
        inputs = [p.ts("signals/inputs", "coarse input u_c", show=("u_c",)) for p in group]
        tabs.append(rrb.Vertical(
            _together(group, "signals/error", f"{label} r - x_f ({sides})"),
            _together(group, "signals/error", f"{label} r - x_f, magnified ({sides})",
                      range_m=FIG14_ERROR_RANGE_M),
            _together(group, "signals/relative", f"{label} x_f - x_c ({sides})"),
            rrb.Horizontal(*inputs), name=f"{label}: rig and twin"))
    return tabs


# --------------------------------------------------------------------------------------------
# One run
# --------------------------------------------------------------------------------------------


FIG4_PANELS = (("a", "frf_uf_xf", "u_f -> x_f"), ("b", "frf_uf_xc", "u_f -> x_c"),
               ("c", "frf_uc_xf", "u_c -> x_f"), ("d", "frf_uc_xc", "u_c -> x_c"))


def fig4(p: Panels) -> list[Any]:
    """Fig. 4 (a)-(d): the four FRFs u_f, u_c -> x_f, x_c, magnitudes (dB re 1 m/V) above phases (deg);
    (d) also shows u_c -> x_c at rest where a lab rig measured it."""

    def shown(series: str, part: str) -> list[str]:
        rest = [f"{series}_rest_{part}"] if series == "frf_uc_xc" else []
        return [f"{series}_{part}", *rest]

    magnitudes = [p.bars(shown(s, "magnitude"), f"Fig. 4({k}) {io}, magnitude", FRF_MAGNITUDE_UNIT)
                  for k, s, io in FIG4_PANELS]
    phases = [p.bars(shown(s, "phase"), f"Fig. 4({k}) {io}, phase", PHASE_UNIT) for k, s, io in FIG4_PANELS]
    return [rrb.Grid(*magnitudes, *phases, grid_columns=4, name="Fig. 4"), p.signals()]


def fig5(p: Panels) -> list[Any]:
    """Fig. 5: x_f with the actuators off and its PSD."""
    x_f = p.ts("signals/error", "Fig. 5(a) x_f about its rest position r, actuators off: r - x_f")
    psd = p.bars("psd", "Fig. 5(b) PSD of x_f (and x_c on a lab rig)", PSD_UNIT)
    return [rrb.Vertical(x_f, psd, name="Fig. 5"), p.signals()]


def fig6(p: Panels) -> list[Any]:
    """Fig. 6: the breakaway friction histogram, and the friction along the rail."""
    histogram = p.bars("breakaway", "Fig. 6 breakaway friction histogram", "count", "F", "N")
    along = p.bars(("breakaway_map", "friction_map"), "friction along the rail", "N", "x_c", POSITION_UNIT)
    return [rrb.Vertical(histogram, along, name="Fig. 6"), p.signals()]


def fig7_8(p: Panels) -> list[Any]:
    """Figs. 7, 8: open loop (magnitude in dB, phase) and sensitivity (designed and measured, dB) of
    the fine actuation, with the time signals."""
    fig7 = rrb.Vertical(p.bars("open_loop_magnitude", "Fig. 7 open loop L, magnitude", RATIO_DB_UNIT),
                        p.bars("open_loop_phase", "Fig. 7 open loop L, phase", PHASE_UNIT), name="Fig. 7")
    fig8 = p.bars(("sensitivity", "sensitivity_measured"), "Fig. 8 sensitivity |S| of the fine actuation",
                  RATIO_DB_UNIT)
    return [rrb.Horizontal(fig7, fig8, name="Figs. 7, 8"),
            rrb.Vertical(p.ts("signals/error", "position error r - x_f"),
                         p.ts("signals/inputs", "fine input u_f", show=("u_f",)), name="time domain"),
            p.signals()]


def fig10_11(p: Panels) -> list[Any]:
    """Figs. 10, 11: response in the sliding mode (magnitude in dB, phase) and the switching law (V),
    with r_c, x_c, sigma, u_c."""
    what = "Fig. 10 r_c -> x_c in the sliding mode"
    fig10 = rrb.Vertical(p.bars("sliding_response_magnitude", f"{what}, magnitude", RATIO_DB_UNIT),
                         p.bars("sliding_response_phase", f"{what}, phase", PHASE_UNIT), name="Fig. 10")
    fig11 = p.bars("switching", "Fig. 11 switching control u_sw(sigma)", "V", "sigma", "-")
    return [rrb.Horizontal(fig10, fig11, name="Figs. 10, 11"),
            rrb.Vertical(p.ts("signals/position", "r_c and x_c", show=("r_c", "x_c")),
                         p.ts("signals/smc", "sliding variable sigma"),
                         p.ts("signals/inputs", "coarse input u_c", show=("u_c",)), name="time domain"),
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


def _tabs(layout: str | None, runs: Sequence[str], channels: Sequence[str],
          groups: Mapping[str, Sequence[str]] | None) -> tuple[list[Any], list[Panels]]:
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
        tabs = [rrb.Horizontal(*[p.signals() for p in panels], name="signals")]
    return tabs, panels


def unshown_series(layout: str | None, runs: Sequence[str], series: Mapping[str, Mapping[str, Any]],
                   channels: Sequence[str] = CHANNELS,
                   groups: Mapping[str, Sequence[str]] | None = None) -> dict[str, list[str]]:
    """{run prefix: names} of the logged ``series`` ({prefix: {name: layout document entry}}) that no
    view of the layout shows (all of them for the generic layout)."""
    _, panels = _tabs(layout, runs, channels, groups)
    shown = {p.p: p.shown_series for p in panels}
    out = {}
    for prefix, logged in series.items():
        missing = [n for n in logged if n not in shown.get(normalise_prefix(prefix), set())]
        if missing:
            out[normalise_prefix(prefix)] = missing
    return out


def blueprint(layout: str | None, runs: Sequence[str] = (), channels: Sequence[str] = CHANNELS,
              groups: Mapping[str, Sequence[str]] | None = None,
              series: Mapping[str, Mapping[str, Mapping[str, Any]]] | None = None,
              controller: Mapping[str, Mapping[str, str]] | None = None) -> rrb.Blueprint:
    """The viewer blueprint of the layout named ``layout`` for the runs ``runs``.

    layout: a name of :data:`LAYOUTS`, or None / :data:`GENERIC` for the generic layout (every
        signal, events, run info). A one-run layout (:data:`SINGLE_RUN_LAYOUTS`) takes
        at most one run.
    runs: run prefixes (e.g. ("smc", "leadlag")); none: a single run at the root.
    channels, groups: the channels recorded and their grouping (see :class:`Layout`).
    series: {run prefix: {name: layout document entry}} of series logged (``RunRecorder.series``):
        those the layout does not show get a view each, with their units, in a "series" tab.
    controller: {run prefix: {name: SI unit}} of a controller's own signals recorded
        (``RunRecorder.controller_signals``): a time series view each, "NAME [unit]", in a
        "controller" tab.
    Every layout ends with a "signals" tab and an "info" tab (run info and events).
    """
    tabs, panels = _tabs(layout, runs, channels, groups)
    logged = {normalise_prefix(k): v for k, v in (series or {}).items()}
    extra = [view for p in panels for view in p.series_views(logged.get(p.p, {}))]
    if extra:
        tabs.append(rrb.Grid(*extra, name="series"))
    own = {normalise_prefix(k): v for k, v in (controller or {}).items() if v}
    if own:
        tabs.append(rrb.Grid(*[p.controller_view(n, u) for p in panels for n, u in own.get(p.p, {}).items()],
                             name=CONTROLLER_ENTITY))
    tabs.append(_info([p.p for p in panels]))
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(timeline="sim_time"), collapse_panels=False)
