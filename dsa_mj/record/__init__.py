"""Rerun recordings of 20 kHz runs: a cheap per-tick buffer, paper-figure blueprints, read-back.

The package, by job:

* :mod:`~dsa_mj.record.channels`: the channels, their units, how they group into entities
  (:class:`Layout`), the file-format constants;
* :mod:`~dsa_mj.record.writer`: :class:`RunRecorder`, the buffered writer of one run, and
  :class:`TickClock` (integer tick -> integer nanoseconds);
* :mod:`~dsa_mj.record.recorder`: :class:`Recorder`, one recording stream with its runs,
  metadata and blueprint;
* :mod:`~dsa_mj.record.blueprints`: viewer layouts laid out like the paper's figures, by name
  (:func:`blueprint`);
* :mod:`~dsa_mj.record.reader`: :func:`read_recording`, :func:`read_events`,
  :func:`read_metadata`, :func:`read_series_units`, :func:`read_blueprint` (the views a viewer
  shows: title, class, origin, contents), :func:`read_blueprint_views` and :func:`export` (npz / csv);
* :mod:`~dsa_mj.record.viewer`: :func:`view` opens a recording in the rerun viewer (native, or
  served to a browser);
* :mod:`~dsa_mj.record.web`: the web viewer as a child process (:class:`WebViewer`), serving a
  file (:func:`serve_web`) or live runs (:class:`LiveViewer`, ``--rerun web``).

The loop calls ``rec.append(tick, row)`` once per controller tick; the block is sent every
``flush_every`` ticks with ``send_columns``, one entity per group of channels. Time is the
integer tick: the ``tick`` sequence column and ``sim_time`` = tick / fs as integer nanoseconds
(never an accumulated or rounded float).

Entity layout of one run (``prefix`` "" for a single run, e.g. "/smc" and "/leadlag" when one
recording holds several runs, see :meth:`Recorder.run`)::

    {prefix}/signals/position        r, r_c, x_f_meas, x_f, x_c, xhat_c   (mm)
    {prefix}/signals/error           e = r - x_f_meas                      (nm)
    {prefix}/signals/relative        rel = x_f - x_c                       (um)
    {prefix}/signals/inputs          u_f, u_c                              (V)
    {prefix}/signals/smc             sigma                                 (S x_a, see CHANNEL_INFO)
    {prefix}/signals/estimate_error  xhat_c - x_c (derived at flush)       (um)
    {prefix}/status                  lock_f, supervisor_ok                 (1 = true)
    {prefix}/events                  TextLog: faults ("end stop", "lock loss", "NaN", exceptions)
    {prefix}/series/NAME/COLUMN      BarChart of non-time arrays (PSD, histogram, FRF magnitude, phase)
    {prefix}/meta/layout             JSON: channels, units, entities, series (what read-back uses)
    /meta/info                       Markdown: experiment, paper figure, seed, versions, parameters

The recording holds the values in these display units (rerun cannot rescale an axis): SI x the
channel's scale (:data:`CHANNEL_INFO`); :func:`read_recording` and :func:`export` give SI again.

A series holds one quantity, shown in its own unit (PSDs in nm^2/Hz, positions in mm; Bode
magnitudes in dB, ``log_series(..., y_display=DB_DISPLAY)``: the recording holds 20 log10 of the
SI magnitude and the reader takes it back). The series names the figure layouts expect are listed
in :mod:`dsa_mj.record.blueprints`.
This package never imports mujoco.
"""

from dsa_mj.record.blueprints import (
    FIG13_ERROR_RANGE_M,
    FIG14_ERROR_RANGE_M,
    FIG14_STATIC_RANGE_M,
    FIG15_ESTIMATE_RANGE_M,
    FRF_MAGNITUDE_UNIT,
    GENERIC,
    LAYOUTS,
    PHASE_UNIT,
    PSD_UNIT,
    RATIO_DB_UNIT,
    STROKE_RANGE_M,
    Panels,
    blueprint,
    series_title,
    unshown_series,
)
from dsa_mj.record.channels import (
    APPLICATION_PREFIX,
    CHANNEL_INFO,
    CHANNELS,
    DB_DISPLAY,
    DERIVED,
    GROUPS,
    LAYOUT_FORMAT,
    LEVELS,
    MODES,
    RECORDING_NAME,
    RUN_LABELS,
    STEP_ENTITIES,
    ChannelInfo,
    Layout,
)
from dsa_mj.record.reader import (
    BlueprintView,
    Event,
    SeriesUnits,
    export,
    read_blueprint,
    read_blueprint_views,
    read_events,
    read_metadata,
    read_recording,
    read_series_units,
    recording_path,
)
from dsa_mj.record.recorder import Recorder
from dsa_mj.record.viewer import view
from dsa_mj.record.web import LiveViewer, WebViewer, WebViewerError, serve_web, viewer_executable
from dsa_mj.record.writer import RunRecorder, TickClock, strict_rerun

__all__ = [
    "APPLICATION_PREFIX",
    "CHANNELS",
    "CHANNEL_INFO",
    "DB_DISPLAY",
    "DERIVED",
    "FIG13_ERROR_RANGE_M",
    "FIG14_ERROR_RANGE_M",
    "FIG14_STATIC_RANGE_M",
    "FIG15_ESTIMATE_RANGE_M",
    "FRF_MAGNITUDE_UNIT",
    "GENERIC",
    "GROUPS",
    "LAYOUTS",
    "LAYOUT_FORMAT",
    "LEVELS",
    "MODES",
    "PHASE_UNIT",
    "PSD_UNIT",
    "RATIO_DB_UNIT",
    "RECORDING_NAME",
    "RUN_LABELS",
    "STEP_ENTITIES",
    "STROKE_RANGE_M",
    "BlueprintView",
    "ChannelInfo",
    "Event",
    "Layout",
    "LiveViewer",
    "Panels",
    "Recorder",
    "RunRecorder",
    "SeriesUnits",
    "TickClock",
    "WebViewer",
    "WebViewerError",
    "blueprint",
    "export",
    "read_blueprint",
    "read_blueprint_views",
    "read_events",
    "read_metadata",
    "read_recording",
    "read_series_units",
    "recording_path",
    "series_title",
    "serve_web",
    "strict_rerun",
    "unshown_series",
    "view",
    "viewer_executable",
]
