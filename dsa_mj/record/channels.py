"""What a recording holds: the channels, their units and meaning, and which entity each lives in.

:class:`Layout` groups a run's channels into entities (:data:`GROUPS`, :data:`DERIVED`); the writer
(:mod:`dsa_mj.record.writer`), the blueprints and the reader all place and find data through it.
The file-format constants (the recording's file name, the layout document's format number) live
here too, so that the writer and the reader agree on them. See :mod:`dsa_mj.record` for the
entity layout of one run.

Display units, declared once here: each channel has a *kind* of :mod:`dsa_mj.units` (errors in
nm, x_f - x_c in um, positions in mm, voltages in V) and so a display unit and a scale
(:attr:`ChannelInfo.display_unit`, :attr:`ChannelInfo.scale`: SI value x scale = displayed
value). The rerun viewer (0.41) cannot rescale an axis, so the recording holds the displayed
values: the writer multiplies by the scale when it sends a block, the layout document stores each
channel's unit and scale, and the reader divides by it, so :func:`dsa_mj.record.read_recording`
and ``dsa-mj export`` give SI values again (to the rounding of one multiplication and one
division: within 2.3e-16 relative; ticks and times exact).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dsa_mj.loop import SIGNALS
from dsa_mj.units import axis_scale

RECORDING_NAME = "recording.rrd"  #: the recording's file name in a run folder
MODES = ("save", "spawn", "web", "off")  #: recorder modes (``--rerun``)
LEVELS = ("CRITICAL", "ERROR", "WARN", "INFO", "DEBUG", "TRACE")  #: event log levels
#: version of the ``meta/layout`` document (2: display units and scales; 3: a series may be shown in dB,
#: its "y_map" :data:`DB_MAP`)
LAYOUT_FORMAT = 3
READABLE_FORMATS = (1, 2, 3)  #: layout formats the reader reads (1: SI values, no scales)
APPLICATION_PREFIX = "dsa-mj"  #: rerun application id: "dsa-mj-EXPERIMENT"


@dataclass(frozen=True)
class ChannelInfo:
    """How a channel is shown and what it means.

    unit: its SI unit (what the code and the exports hold). kind: a kind of :mod:`dsa_mj.units`
    ("error", "relative", "position", "voltage") that fixes the display unit, or None to show the
    SI value as is.
    """

    unit: str
    label: str
    doc: str
    kind: str | None = None

    @property
    def scale(self) -> float:
        """SI value x scale = the value shown (and recorded), e.g. 1e9 for nm."""
        return axis_scale(self.kind)[0] if self.kind else 1.0

    @property
    def display_unit(self) -> str:
        """The unit shown (and recorded), e.g. "nm"."""
        return axis_scale(self.kind)[1] if self.kind else self.unit

    @property
    def title(self) -> str:
        """'label [display unit]', e.g. "r - x_f [nm]"."""
        return f"{self.label} [{self.display_unit}]"


CHANNELS = SIGNALS  # what the 20 kHz loop produces per tick (dsa_mj.loop), in its order

CHANNEL_INFO: dict[str, ChannelInfo] = {
    "r": ChannelInfo("m", "r", "reference of the DSA position", "position"),
    "r_c": ChannelInfo("m", "r_c", "coarse reference, Sec. 4.4", "position"),
    "x_f_meas": ChannelInfo("m", "x_f (interferometer)", "control interferometer reading of x_f, Sec. 2",
                            "position"),
    "x_f": ChannelInfo("m", "x_f (true)", "true fine position (simulation truth)", "position"),
    "x_c": ChannelInfo("m", "x_c", "coarse position, evaluation interferometer", "position"),
    "xhat_c": ChannelInfo("m", "xhat_c", "Kalman estimate of x_c, Sec. 4.1", "position"),
    "e": ChannelInfo("m", "r - x_f", "DSA position error, measured", "error"),
    "rel": ChannelInfo("m", "x_f - x_c", "relative distance between the actuators (two interferometers)",
                       "relative"),
    "u_f": ChannelInfo("V", "u_f", "fine input held over the tick", "voltage"),
    "u_c": ChannelInfo("V", "u_c", "coarse input held over the tick", "voltage"),
    "sigma": ChannelInfo("-", "sigma", "sliding variable S x_a of (19); k_sw2 sigma is in V, (24)"),
    "lock_f": ChannelInfo("1", "lock_f", "control interferometer locked (1) or lost (0)"),
    "supervisor_ok": ChannelInfo("1", "supervisor_ok", "safety supervisor not tripped (1)"),
}

# Entity (relative to the run prefix) -> the channels it holds, in this order.
GROUPS: dict[str, tuple[str, ...]] = {
    "signals/position": ("r", "r_c", "x_f_meas", "x_f", "x_c", "xhat_c"),
    "signals/error": ("e",),
    "signals/relative": ("rel",),
    "signals/inputs": ("u_f", "u_c"),
    "signals/smc": ("sigma",),
    "status": ("lock_f", "supervisor_ok"),
}
# Derived entities: the difference a - b of two channels, computed at flush (Fig. 15(c)-(f)).
DERIVED: dict[str, tuple[str, str]] = {"signals/estimate_error": ("xhat_c", "x_c")}
#: how each derived entity is shown (its unit, label and display unit)
DERIVED_INFO: dict[str, ChannelInfo] = {
    "signals/estimate_error": ChannelInfo("m", "xhat_c - x_c", "Kalman estimation error on x_c, "
                                          "Fig. 15(c)-(f)", "relative"),
}
#: the entity (relative to the run prefix) under which a controller's own signals are recorded, one
#: entity each (``RunRecorder.log_controller_signals``: the names and units it declares, SI, scale 1)
CONTROLLER_ENTITY = "controller"
#: names a controller signal cannot have: the reader's time keys
RESERVED_NAMES = ("tick", "sim_time", "sim_time_ns")

# Held (zero-order hold) or boolean signals are drawn as steps.
STEP_ENTITIES = ("signals/inputs", "status")

# How run prefixes are named in series names and view titles (others: the prefix itself).
RUN_LABELS = {"smc": "SMC", "leadlag": "lead-lag", "tr1": "Tr1", "tr2": "Tr2"}

# Series (``log_series``) shown in decibels: the viewer cannot take a logarithm, so the recording
# holds 20 log10(|y| / 1 y_unit) and the reader takes it back.
DB_DISPLAY = "dB"  #: ``log_series(..., y_display=DB_DISPLAY)``: magnitudes shown in dB re 1 y_unit
SCALE_MAP = "scale"  #: a series' "y_map" in the layout document: shown = SI x y_scale
DB_MAP = "dB20"  #: a series' "y_map" in the layout document: shown = 20 log10(SI / 1 y_unit)


def to_db(magnitude: np.ndarray) -> np.ndarray:
    """20 log10(magnitude): what a series shown in dB records (magnitude >= 0, in its SI unit)."""
    return 20.0 * np.log10(magnitude)


def from_db(db: np.ndarray) -> np.ndarray:
    """The magnitude (SI) of a value recorded in dB: 10^(dB / 20). Back from :func:`to_db` within
    eps (1 + 2 ln(10) |log10 magnitude|) relative: log10, x 20, / 20 each round to half an ulp of the
    exponent, whose error 10^x multiplies by ln(10), and 10^x adds its own ulp (6.4e-15 at 1e-6 m/V)."""
    return 10.0 ** (db / 20.0)


_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def check_name(kind: str, name: str) -> str:
    """``name`` if it is an identifier (letters, digits, '_'); ValueError naming ``kind`` otherwise."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"{kind} {name!r} must be an identifier (letters, digits, '_')")
    return name


@dataclass(frozen=True)
class Layout:
    """Where a run's channels live: entities (relative paths) with their column indices."""

    channels: tuple[str, ...]
    entities: dict[str, tuple[str, ...]]
    derived: dict[str, tuple[str, str]]

    @classmethod
    def of(cls, channels: Sequence[str], groups: Mapping[str, Sequence[str]] | None = None) -> Layout:
        """Group ``channels`` by ``groups`` (default :data:`GROUPS`); others get signals/NAME."""
        channels = tuple(channels)
        if not channels:
            raise ValueError("a recorder needs at least one channel")
        for c in channels:
            check_name("channel", c)
        dup = sorted({c for c in channels if channels.count(c) > 1})
        if dup:
            raise ValueError(f"duplicate channels: {', '.join(dup)}")
        groups = GROUPS if groups is None else groups
        entities: dict[str, tuple[str, ...]] = {}
        placed: set[str] = set()
        for entity, members in groups.items():
            present = tuple(c for c in members if c in channels and c not in placed)
            if present:
                entities[entity] = present
                placed.update(present)
        for c in channels:
            if c not in placed:
                entities[f"signals/{c}"] = (c,)
        derived = {e: ab for e, ab in DERIVED.items() if ab[0] in channels and ab[1] in channels}
        return cls(channels, entities, derived)

    def columns(self, entity: str) -> np.ndarray:
        """Column indices (into a row of ``channels``) of an entity's channels."""
        return np.array([self.channels.index(c) for c in self.entities[entity]], dtype=np.intp)

    def visible_mask(self, entity: str, show: Sequence[str]) -> list[bool] | None:
        """visible_series of ``entity`` showing only ``show``; None if the entity is absent."""
        members = self.entities.get(entity)
        if members is None or not any(c in show for c in members):
            return None
        return [c in show for c in members]

    def scales(self, entity: str) -> np.ndarray:
        """Display scale of each of an entity's channels (SI x scale = recorded), shape (k,)."""
        return np.array([channel_info(c).scale for c in self.entities[entity]], dtype=np.float64)


def channel_info(channel: str) -> ChannelInfo:
    """How ``channel`` is shown: its :data:`CHANNEL_INFO` entry, or its name, no unit, scale 1."""
    return CHANNEL_INFO.get(channel) or ChannelInfo("", channel, "")


def derived_info(entity: str) -> ChannelInfo:
    """How the derived ``entity`` is shown (:data:`DERIVED_INFO`; a - b in a's unit otherwise)."""
    if entity in DERIVED_INFO:
        return DERIVED_INFO[entity]
    a, b = DERIVED[entity]
    info = channel_info(a)
    return ChannelInfo(info.unit, f"{info.label} - {channel_info(b).label}", "", info.kind)


def channel_unit(channel: str) -> str:
    """SI unit of a channel ("" for a channel not in :data:`CHANNEL_INFO`)."""
    info = CHANNEL_INFO.get(channel)
    return info.unit if info else ""


def channel_units(channels: Sequence[str]) -> dict[str, str]:
    """{channel: unit} of ``channels`` (see :func:`channel_unit`)."""
    return {c: channel_unit(c) for c in channels}


def channel_label(channel: str) -> str:
    """'label [display unit]' of a channel ("r - x_f [nm]"), the bare name for one not in
    :data:`CHANNEL_INFO`."""
    info = CHANNEL_INFO.get(channel)
    return info.title if info else channel


def display_units(channels: Sequence[str]) -> dict[str, dict[str, float | str]]:
    """{channel: {"unit": display unit, "scale": SI x scale = recorded}} (the layout document's)."""
    return {c: {"unit": channel_info(c).display_unit, "scale": channel_info(c).scale} for c in channels}


def run_label(prefix: str) -> str:
    """How a run prefix is named to people ("/smc" -> "SMC"; "" for the single run)."""
    name = prefix.strip("/")
    return RUN_LABELS.get(name, name)


def normalise_prefix(prefix: str) -> str:
    """"smc" or "/smc" -> "/smc"; "" or "/" -> "" (the single run at the root)."""
    name = prefix.strip("/")
    if not name:
        return ""
    check_name("run prefix", name)
    return "/" + name


def run_key(prefix: str, name: str) -> str:
    """Key of ``name`` in :func:`dsa_mj.record.read_recording`'s dict: "RUN/name", or "name"."""
    return f"{prefix.strip('/')}/{name}" if prefix else name
