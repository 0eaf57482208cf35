"""What a recording holds: the channels, their units and meaning, and which entity each lives in.

:class:`Layout` groups a run's channels into entities (:data:`GROUPS`, :data:`DERIVED`); the writer
(:mod:`dsa_mj.record.writer`), the blueprints and the reader all place and find data through it.
The file-format constants (the recording's file name, the layout document's format number) live
here too, so that the writer and the reader agree on them. See :mod:`dsa_mj.record` for the
entity layout of one run.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dsa_mj.loop import SIGNALS

RECORDING_NAME = "recording.rrd"  #: the recording's file name in a run folder
MODES = ("save", "spawn", "off")  #: recorder modes (``--rerun``)
LEVELS = ("CRITICAL", "ERROR", "WARN", "INFO", "DEBUG", "TRACE")  #: event log levels
LAYOUT_FORMAT = 1  #: version of the ``meta/layout`` document
APPLICATION_PREFIX = "dsa-mj"  #: rerun application id: "dsa-mj-EXPERIMENT"


@dataclass(frozen=True)
class ChannelInfo:
    """How a channel is shown and what it means."""

    unit: str
    label: str
    doc: str


CHANNELS = SIGNALS  # what the 20 kHz loop produces per tick (dsa_mj.loop), in its order

CHANNEL_INFO: dict[str, ChannelInfo] = {
    "r": ChannelInfo("m", "r", "reference of the DSA position"),
    "r_c": ChannelInfo("m", "r_c", "coarse reference, Sec. 4.4"),
    "x_f_meas": ChannelInfo("m", "x_f (interferometer)", "control interferometer reading of x_f, Sec. 2"),
    "x_f": ChannelInfo("m", "x_f (true)", "true fine position (simulation truth)"),
    "x_c": ChannelInfo("m", "x_c", "coarse position, evaluation interferometer"),
    "xhat_c": ChannelInfo("m", "xhat_c", "Kalman estimate of x_c, Sec. 4.1"),
    "e": ChannelInfo("m", "r - x_f", "DSA position error, measured"),
    "rel": ChannelInfo("m", "x_f - x_c", "relative distance between the actuators (two interferometers)"),
    "u_f": ChannelInfo("V", "u_f", "fine input held over the tick"),
    "u_c": ChannelInfo("V", "u_c", "coarse input held over the tick"),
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
# Held (zero-order hold) or boolean signals are drawn as steps.
STEP_ENTITIES = ("signals/inputs", "status")

# How run prefixes are named in series names and view titles (others: the prefix itself).
RUN_LABELS = {"smc": "SMC", "leadlag": "lead-lag", "tr1": "Tr1", "tr2": "Tr2"}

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

    def entity_unit(self, entity: str) -> str:
        """The unit shared by an entity's channels, "-" if they differ or are unknown."""
        units = {CHANNEL_INFO[c].unit for c in self.entities[entity] if c in CHANNEL_INFO}
        return units.pop() if len(units) == 1 else "-"


def channel_unit(channel: str) -> str:
    """SI unit of a channel ("" for a channel not in :data:`CHANNEL_INFO`)."""
    info = CHANNEL_INFO.get(channel)
    return info.unit if info else ""


def channel_units(channels: Sequence[str]) -> dict[str, str]:
    """{channel: unit} of ``channels`` (see :func:`channel_unit`)."""
    return {c: channel_unit(c) for c in channels}


def channel_label(channel: str) -> str:
    """'label [unit]' of a channel, the bare name for one not in :data:`CHANNEL_INFO`."""
    info = CHANNEL_INFO.get(channel)
    return f"{info.label} [{info.unit}]" if info else channel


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
