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
  :func:`read_metadata`, :func:`read_blueprint_views` and :func:`export` (npz / csv);
* :mod:`~dsa_mj.record.viewer`: :func:`view` opens a recording in the rerun viewer.

The loop calls ``rec.append(tick, row)`` once per controller tick; the block is sent every
``flush_every`` ticks with ``send_columns``, one entity per group of channels. Time is the
integer tick: the ``tick`` sequence column and ``sim_time`` = tick / fs as integer nanoseconds
(never an accumulated or rounded float).

Entity layout of one run (``prefix`` "" for a single run, e.g. "/smc" and "/leadlag" when one
recording holds several runs, see :meth:`Recorder.run`)::

    {prefix}/signals/position        r, r_c, x_f_meas, x_f, x_c, xhat_c   (m)
    {prefix}/signals/error           e = r - x_f_meas                      (m)
    {prefix}/signals/relative        rel = x_f - x_c                       (m)
    {prefix}/signals/inputs          u_f, u_c                              (V)
    {prefix}/signals/smc             sigma                                 (S x_a, see CHANNEL_INFO)
    {prefix}/signals/estimate_error  xhat_c - x_c (derived at flush)       (m)
    {prefix}/status                  lock_f, supervisor_ok                 (1 = true)
    {prefix}/events                  TextLog: faults ("end stop", "lock loss", "NaN", exceptions)
    {prefix}/series/NAME/COLUMN      BarChart of non-time arrays (PSD, histogram, FRF)
    {prefix}/meta/layout             JSON: channels, units, entities, series (what read-back uses)
    /meta/info                       Markdown: experiment, paper figure, seed, versions, parameters

The series names the figure layouts expect are listed in :mod:`dsa_mj.record.blueprints`.
This package never imports mujoco.
"""

from dsa_mj.record.blueprints import (
    ERROR_FINE_ZOOM_M,
    ERROR_ZOOM_M,
    ESTIMATE_ZOOM_M,
    GENERIC,
    LAYOUTS,
    Panels,
    blueprint,
)
from dsa_mj.record.channels import (
    APPLICATION_PREFIX,
    CHANNEL_INFO,
    CHANNELS,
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
    Event,
    export,
    read_blueprint_views,
    read_events,
    read_metadata,
    read_recording,
    recording_path,
)
from dsa_mj.record.recorder import Recorder
from dsa_mj.record.viewer import view, viewer_executable
from dsa_mj.record.writer import RunRecorder, TickClock, strict_rerun

__all__ = [
    "APPLICATION_PREFIX",
    "CHANNELS",
    "CHANNEL_INFO",
    "DERIVED",
    "ERROR_FINE_ZOOM_M",
    "ERROR_ZOOM_M",
    "ESTIMATE_ZOOM_M",
    "GENERIC",
    "GROUPS",
    "LAYOUTS",
    "LAYOUT_FORMAT",
    "LEVELS",
    "MODES",
    "RECORDING_NAME",
    "RUN_LABELS",
    "STEP_ENTITIES",
    "ChannelInfo",
    "Event",
    "Layout",
    "Panels",
    "Recorder",
    "RunRecorder",
    "TickClock",
    "blueprint",
    "export",
    "read_blueprint_views",
    "read_events",
    "read_metadata",
    "read_recording",
    "recording_path",
    "strict_rerun",
    "view",
    "viewer_executable",
]
