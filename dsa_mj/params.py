"""The rig's parameters, in SI units: RigParams, the physics of the simulated rig, read from
models/dsa.xml with TOML overrides.

The defaults are *read* from ``models/dsa.xml`` (the single source of truth, with the paper section
beside each value); nothing physical is typed in twice. A TOML file may override any field; it is
validated against the allowed range of each field, and a bad file raises :class:`ConfigError`
naming the key, the value and the range; values each in range that contradict each other raise
:class:`InconsistentConfig` (:func:`check_consistency`). :class:`RigConfig` is what a run used and
where it came from.

What the controller design is made from (its nominal model of the rig, Table 1, and the paper's
design constants, Sec. 4) lives with the design: dsa_mj/design/params.py.

This module never imports mujoco: controllers and the hardware path use it as well.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from dsa_mj.runtime.inputs import InputError, read_input
from dsa_mj.runtime.toml_files import toml_text

MODEL_PATH = Path(__file__).resolve().parent.parent / "models" / "dsa.xml"


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or out of its allowed range."""


class InconsistentConfig(ConfigError):
    """Values each in range that contradict each other (see :func:`check_consistency`)."""


def _p(xml: tuple[str, str, str], lo: float, hi: float, unit: str, doc: str = ""):
    """A rig parameter: where it lives in the MJCF (element kind, name, attribute), its range."""
    return field(metadata={"xml": xml, "range": (lo, hi), "unit": unit, "doc": doc})


# --------------------------------------------------------------------------------------------
# Rig physics (defaults from models/dsa.xml)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FineParams:
    """Fine actuator: wire-suspended voice-coil lens (Sec. 2, 3.1, Table 1)."""

    m_lens_kg: float = _p(("body", "lens", "mass"), 1e-5, 1e-2, "kg")
    m_appendage_kg: float = _p(("body", "appendage", "mass"), 1e-7, 1e-3, "kg")
    k_N_per_m: float = _p(("joint", "fine", "stiffness"), 0.0, 1e4, "N/m")
    c_N_s_per_m: float = _p(("joint", "fine", "damping"), 0.0, 10.0, "N s/m")
    k_flex_N_per_m: float = _p(("joint", "lens_flex", "stiffness"), 1e2, 1e8, "N/m")
    c_flex_N_s_per_m: float = _p(("joint", "lens_flex", "damping"), 0.0, 10.0, "N s/m")
    K_af_N_per_V: float = _p(("actuator", "fine_coil", "gainprm"), 1e-4, 1.0, "N/V")
    tau_coil_s: float = _p(("actuator", "fine_coil", "dynprm"), 1e-7, 1e-3, "s")
    stroke_m: float = _p(("joint", "fine", "range"), 1e-5, 1e-2, "m")
    u_max_V: float = _p(("actuator", "fine_coil", "ctrlrange"), 0.1, 10.0, "V")

    @property
    def m_f_kg(self) -> float:
        """Moving mass of the fine actuator m_f (Sec. 3.1)."""
        return self.m_lens_kg + self.m_appendage_kg

    @property
    def mode2_hz(self) -> float:
        """Second resonance of the mover (Sec. 3.2), Hz: sqrt(k_flex (1/m_lens + 1/m_app))."""
        w2 = self.k_flex_N_per_m * (1 / self.m_lens_kg + 1 / self.m_appendage_kg)
        return math.sqrt(w2) / (2 * math.pi)


@dataclass(frozen=True)
class CoarseParams:
    """Coarse actuator: linear motor carriage on roller bearings (Sec. 2, 3.1, 3.4, Table 1)."""

    m_carriage_kg: float = _p(("body", "carriage", "mass"), 0.1, 100.0, "kg")
    m_bristle_kg: float = _p(("body", "bristle", "mass"), 1e-3, 10.0, "kg")
    k_presliding_N_per_m: float = _p(("joint", "bearing_presliding", "stiffness"), 1e4, 1e9, "N/m")
    c_presliding_N_s_per_m: float = _p(("joint", "bearing_presliding", "damping"), 0.0, 1e6, "N s/m")
    K_ac_N_per_V: float = _p(("actuator", "coarse_motor", "gainprm"), 1.0, 1e3, "N/V")
    F_max_N: float = _p(("actuator", "coarse_motor", "forcerange"), 1.0, 1e4, "N")
    u_max_V: float = _p(("actuator", "coarse_motor", "ctrlrange"), 0.1, 10.0, "V")
    cogging_N: float = _p(("numeric", "cogging_N", "data"), 0.0, 250.0, "N",
                          "amplitude of the motor's cogging force (0: none)")
    cogging_pitch_m: float = _p(("numeric", "cogging_pitch_m", "data"), 1e-4, 1.0, "m")

    @property
    def m_c_kg(self) -> float:
        """Total coarse moving mass m_c incl. the fine stator (Sec. 3.1)."""
        return self.m_carriage_kg + self.m_bristle_kg


@dataclass(frozen=True)
class FrameParams:
    """Machine frame carrying the motor stator and the interferometer heads (Sec. 3.2, 5.3)."""

    m_kg: float = _p(("body", "frame", "mass"), 0.1, 1e4, "kg", "modal mass (calibrated)")
    k_N_per_m: float = _p(("joint", "frame_x", "stiffness"), 1e3, 1e12, "N/m")
    c_N_s_per_m: float = _p(("joint", "frame_x", "damping"), 0.0, 1e7, "N s/m")

    @property
    def mode_hz(self) -> float:
        """Frame resonance (the ~240 Hz mode of Fig. 4(d)), Hz."""
        return math.sqrt(self.k_N_per_m / self.m_kg) / (2 * math.pi)

    @property
    def zeta(self) -> float:
        """Damping ratio of the frame mode (-)."""
        return self.c_N_s_per_m / (2 * math.sqrt(self.k_N_per_m * self.m_kg))


@dataclass(frozen=True)
class FrictionParams:
    """Breakaway friction of the roller bearings along the rail (Sec. 3.4, Fig. 6)."""

    min_N: float = _p(("numeric", "friction_min_N", "data"), 0.0, 1e3, "N")
    max_N: float = _p(("numeric", "friction_max_N", "data"), 0.0, 1e3, "N")
    mean_N: float = _p(("numeric", "friction_mean_N", "data"), 0.0, 1e3, "N")
    std_N: float = _p(("numeric", "friction_std_N", "data"), 0.0, 1e3, "N")
    rail_min_m: float = _p(("numeric", "friction_rail_min_m", "data"), -1.0, 1.0, "m")
    rail_max_m: float = _p(("numeric", "friction_rail_max_m", "data"), -1.0, 1.0, "m")
    knots: int = _p(("numeric", "friction_knots", "data"), 2, 100000, "-")
    correlation_m: float = _p(("numeric", "friction_correlation_m", "data"), 0.0, 1.0, "m")
    coulomb_ratio: float = _p(("numeric", "friction_coulomb_ratio", "data"), 0.0, 1.0, "-",
                              "sliding friction / breakaway friction")
    stribeck_velocity_m_per_s: float = _p(("numeric", "friction_stribeck_velocity_m_per_s", "data"),
                                          1e-7, 1.0, "m/s")
    map_file: str = field(default="", metadata={"doc": "a measured breakaway map (.npz, "
                                                       "dsa_mj/sim/friction.py) in place of the seeded "
                                                       "random field; relative to the TOML file's folder"})


@dataclass(frozen=True)
class FloorParams:
    """Floor vibration entering through the frame support (Sec. 3.3, Fig. 5)."""

    mode_hz: float = _p(("numeric", "floor_mode_hz", "data"), 0.1, 1e3, "Hz")
    zeta: float = _p(("numeric", "floor_zeta", "data"), 1e-3, 10.0, "-")
    highpass_hz: float = _p(("numeric", "floor_highpass_hz", "data"), 0.01, 100.0, "Hz")
    rms_m: float = _p(("numeric", "floor_rms_m", "data"), 0.0, 1e-3, "m", "calibrated to Fig. 5")


@dataclass(frozen=True)
class SensorParams:
    """Laser interferometers on x_f (control) and x_c (evaluation only) (Sec. 2)."""

    resolution_m: float = _p(("numeric", "interferometer_resolution_m", "data"), 1e-12, 1e-6, "m")
    noise_std_m: float = _p(("numeric", "interferometer_noise_std_m", "data"), 0.0, 1e-6, "m")
    v_max_m_per_s: float = _p(("numeric", "interferometer_v_max_m_per_s", "data"), 1e-3, 10.0, "m/s")


@dataclass(frozen=True)
class DacParams:
    """DACs in front of the voltage amplifier and the servo driver (Sec. 2)."""

    bits: int = _p(("numeric", "dac_bits", "data"), 4, 32, "-")
    range_V: float = _p(("numeric", "dac_range_V", "data"), 0.1, 100.0, "V")

    @property
    def lsb_V(self) -> float:
        """One DAC step, V (bipolar range +-range_V over 2**bits codes)."""
        return 2 * self.range_V / 2**self.bits


@dataclass(frozen=True)
class DisturbanceParams:
    """A recorded force on the lens that the plant replays tick by tick (dsa_mj/sim/replay.py), e.g. the
    part of a lab rig's r - x_f its calibrated twin does not explain (dsa_mj/twin/check.py). Not in the
    MJCF: the nominal rig has none (file = "")."""

    file: str = field(default="", metadata={"doc": "replay file (.npz); relative to the TOML file's folder"})
    scale: float = field(default=1.0, metadata={"range": (-1e3, 1e3), "unit": "-",
                                                "doc": "factor on the replayed force"})


@dataclass(frozen=True)
class RigParams:
    """Everything the simulated rig is made of. ``RigParams.default()`` reads models/dsa.xml."""

    fs_hz: float = _p(("numeric", "sample_rate_hz", "data"), 100.0, 1e6, "Hz")
    substeps: int = _p(("option", "", "timestep"), 1, 64, "-", "physics steps per control tick")
    delay_ticks: float = _p(("numeric", "command_delay_ticks", "data"), 0.0, 0.99, "Ts",
                            "the command delay d / Ts: u[n] is applied at n Ts + d (the timing contract, "
                            "dsa_mj/rig.py); a whole number of physics steps")
    fine: FineParams = field(default_factory=FineParams)
    coarse: CoarseParams = field(default_factory=CoarseParams)
    frame: FrameParams = field(default_factory=FrameParams)
    friction: FrictionParams = field(default_factory=FrictionParams)
    floor: FloorParams = field(default_factory=FloorParams)
    sensor: SensorParams = field(default_factory=SensorParams)
    dac: DacParams = field(default_factory=DacParams)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)

    def __post_init__(self) -> None:
        check_consistency(self)

    @property
    def ts_s(self) -> float:
        """Control sampling period Ts = 1/fs, s."""
        return 1.0 / self.fs_hz

    @property
    def delay_substeps(self) -> int:
        """The command delay d in physics steps (d = delay_ticks Ts, a whole number of steps)."""
        return round(self.delay_ticks * self.substeps)

    @property
    def delay_s(self) -> float:
        """The command delay d = delay_substeps Ts/substeps, s: u[n] is applied at n Ts + d (the
        timing contract, dsa_mj/rig.py); a rig's command deadline after y[n] is sampled."""
        return self.delay_substeps * self.timestep_s

    @property
    def timestep_s(self) -> float:
        """Physics timestep Ts/substeps, s."""
        return self.ts_s / self.substeps

    @property
    def coarse_force_N(self) -> float:
        """The largest force the coarse motor can deliver, N: min(F_max_N, K_ac_N_per_V min(u_max_V,
        dac.range_V)) ((1): F_c = K_ac u_c, u_c limited by the driver's input and the DAC)."""
        c = self.coarse
        return min(c.F_max_N, c.K_ac_N_per_V * min(c.u_max_V, self.dac.range_V))

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def default(cls) -> RigParams:
        """The nominal rig, read from models/dsa.xml."""
        return cls.from_xml(MODEL_PATH)

    @classmethod
    def from_xml(cls, path: str | Path) -> RigParams:
        """Read every field from the MJCF file (see each field's ``xml`` metadata)."""
        root = ET.parse(path).getroot()
        fs = _read_xml(root, ("numeric", "sample_rate_hz", "data"))
        timestep = _read_xml(root, ("option", "", "timestep"))
        values: dict[str, Any] = {"fs_hz": fs, "substeps": round(1.0 / (fs * timestep)),
                                  "delay_ticks": _read_xml(root, ("numeric", "command_delay_ticks", "data"))}
        for f in fields(cls):
            if f.name in values:
                continue
            group_cls = f.default_factory  # type: ignore[misc]
            kwargs = {}
            for g in fields(group_cls):
                if "xml" not in g.metadata:  # not a physical constant of the MJCF: its default
                    continue
                v = _read_xml(root, g.metadata["xml"])
                kwargs[g.name] = round(v) if g.type in ("int", int) else v
            values[f.name] = group_cls(**kwargs)
        try:
            return cls(**values)
        except InconsistentConfig as e:
            raise InconsistentConfig(f"{path}: {e}") from None

    @classmethod
    def from_toml(cls, path: str | Path, base: RigParams | None = None) -> RigParams:
        """Overrides from a TOML file: tables [fine], [coarse], ... and top-level keys, or all of
        them inside one [rig] table (not both); files it names (disturbance.file,
        friction.map_file) relative to its folder. ConfigError (one line) for anything wrong."""
        return load_rig_config(path, base).params

    def updated(self, data: dict[str, Any], source: str = "config") -> RigParams:
        """A copy with the values in ``data`` (nested dicts per group), each validated, then the
        whole checked for values that contradict each other (:func:`check_consistency`)."""
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: the rig parameters must be a table, got {data!r}")
        try:
            return _update(self, data, prefix="", source=source)
        except InconsistentConfig as e:
            raise InconsistentConfig(f"{source}: {e}") from None

    def value_at(self, path: str) -> Any:
        """The value at a TOML path ("fine.k_N_per_m", "substeps")."""
        obj: Any = self
        for part in path.split("."):
            obj = getattr(obj, part)
        return obj

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict of every field (what ``to_toml`` writes)."""
        return dataclasses.asdict(self)

    def to_toml(self) -> str:
        """TOML text that ``from_toml`` reads back to an equal object."""
        return toml_text(self.to_dict())


def _read_xml(root: ET.Element, where: tuple[str, str, str]) -> float:
    """One number from the MJCF tree; for a symmetric range attribute, its upper limit."""
    kind, name, attr = where
    path = {
        "option": "option",
        "body": f".//body[@name='{name}']/inertial",
        "joint": f".//joint[@name='{name}']",
        "actuator": f".//actuator/*[@name='{name}']",
        "numeric": f".//custom/numeric[@name='{name}']",
    }[kind]
    el = root.find(path)
    text = None if el is None else el.get(attr)
    if text is None:
        raise ConfigError(f"models/dsa.xml has no {kind} '{name}' with attribute '{attr}'")
    numbers = [float(t) for t in text.split()]
    return numbers[-1]


def _update(obj: Any, data: dict[str, Any], prefix: str, source: str) -> Any:
    known = {f.name: f for f in fields(obj)}
    changes: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in known:
            raise ConfigError(f"{source}: unknown key '{name}'; allowed: {', '.join(sorted(known))}")
        f = known[key]
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: '{name}' must be a table of {type(current).__name__}")
            changes[key] = _update(current, value, prefix=f"{name}.", source=source)
            continue
        if isinstance(current, str):
            if not isinstance(value, str):
                raise ConfigError(f"{source}: '{name}' must be a string, got {value!r}")
            changes[key] = value
            continue
        lo, hi = f.metadata.get("range", (-math.inf, math.inf))
        unit = f.metadata.get("unit", "")
        want_int = isinstance(current, int) and not isinstance(current, bool)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(
                f"{source}: '{name}' must be a number in [{lo:g}, {hi:g}] {unit}, got {value!r}")
        if want_int and value != int(value):
            raise ConfigError(
                f"{source}: '{name}' must be an integer in [{lo:g}, {hi:g}], got {value!r}")
        if not (lo <= value <= hi) or not math.isfinite(value):
            raise ConfigError(
                f"{source}: '{name}' = {value!r} is outside the allowed range [{lo:g}, {hi:g}] {unit}")
        changes[key] = int(value) if want_int else float(value)
    return replace(obj, **changes)


# --------------------------------------------------------------------------------------------
# Values that contradict each other (each is in its own range; together they cannot work)
# --------------------------------------------------------------------------------------------
#: MuJoCo's Euler step (implicit damping, explicit stiffness) keeps an undamped mode of angular
#: frequency w bounded only if w dt < 2 (symplectic Euler: p(-1) = 4 - (w dt)^2 > 0)
EULER_STABILITY_LIMIT = 2.0


def check_consistency(rig: RigParams) -> None:
    """Raise :class:`InconsistentConfig` (one line naming the keys and values) when values that
    are each in range contradict each other, i.e. would give NaN, a traceback or a rig that
    cannot work later:

    * friction: a Beta law with the bounds, mean and std exists (:func:`beta_shape`; otherwise an
      all-NaN friction map, a ZeroDivisionError or a ValueError when the plant is built);
    * friction: rail_min_m < rail_max_m (the map's knots need a rail);
    * the motor can break the carriage away everywhere: friction max_N + coarse cogging_N below
      the force it can deliver, min(F_max_N, K_ac_N_per_V min(u_max_V, dac.range_V));
    * the DAC can reach each amplifier's input limit: fine/coarse u_max_V <= dac.range_V (else
      the supervisor's clamp and the loop's saturation check watch a limit never reached);
    * floor: highpass_hz < mode_hz (the high-pass removes drift below the floor's mode);
    * the command delay d = delay_ticks Ts is a whole number of physics steps;
    * the physics timestep 1 / (fs_hz substeps) resolves the rig's fastest mechanical mode:
      2 pi f_max dt < 2 (beyond, MuJoCo's Euler step diverges: BADQACC and a reset state).
    """
    steps = rig.delay_ticks * rig.substeps
    if abs(steps - round(steps)) > 1e-9:
        raise InconsistentConfig(
            f"delay_ticks = {rig.delay_ticks:g} with substeps = {rig.substeps} puts the command delay d = "
            f"{steps:g} physics steps: d must be a whole number of them (delay_ticks = 0.5 needs an "
            f"even substeps; delay_ticks = 0 fits any)")
    fr = rig.friction
    beta_shape(fr)
    if not fr.rail_min_m < fr.rail_max_m:
        raise InconsistentConfig(
            f"friction needs rail_min_m < rail_max_m, got rail_min_m = {fr.rail_min_m:g} m, "
            f"rail_max_m = {fr.rail_max_m:g} m")
    f, c, dac = rig.fine, rig.coarse, rig.dac
    for name, u_max in (("fine", f.u_max_V), ("coarse", c.u_max_V)):
        if u_max > dac.range_V:
            raise InconsistentConfig(
                f"{name}.u_max_V = {u_max:g} V exceeds dac.range_V = {dac.range_V:g} V: the DAC cannot reach "
                f"the amplifier's input limit that the supervisor and the loop watch")
    F_motor = rig.coarse_force_N  # = min(F_max_N, K_ac u_max_V): u_max_V <= dac.range_V, checked above
    hi = fr.max_N
    if hi + c.cogging_N >= F_motor:
        raise InconsistentConfig(
            f"friction max_N = {hi:g} N + coarse.cogging_N = {c.cogging_N:g} N is not below the motor's "
            f"force min(coarse.F_max_N = {c.F_max_N:g} N, coarse.K_ac_N_per_V x u_max_V = "
            f"{c.K_ac_N_per_V * c.u_max_V:g} N): the carriage could not break away")
    fl = rig.floor
    if not fl.highpass_hz < fl.mode_hz:
        raise InconsistentConfig(f"floor.highpass_hz = {fl.highpass_hz:g} Hz must be below floor.mode_hz = "
                                 f"{fl.mode_hz:g} Hz (the high-pass removes drift below the floor's mode)")
    f_max, keys = fastest_mode(rig)
    dt = rig.timestep_s
    if 2 * math.pi * f_max * dt >= EULER_STABILITY_LIMIT:
        need = math.floor(2 * math.pi * f_max * rig.ts_s / EULER_STABILITY_LIMIT) + 1
        while abs(rig.delay_ticks * need - round(rig.delay_ticks * need)) > 1e-9:  # d in whole steps
            need += 1
        raise InconsistentConfig(
            f"fs_hz = {rig.fs_hz:g} Hz with substeps = {rig.substeps} (physics step {dt:.3g} s) cannot "
            f"integrate the rig's fastest mode, {f_max:.4g} Hz ({keys}): 2 pi f dt = "
            f"{2 * math.pi * f_max * dt:.3g} must be < {EULER_STABILITY_LIMIT:g}; substeps >= {need} would")


def fastest_mode(rig: RigParams) -> tuple[float, str]:
    """The highest undamped natural frequency of the rig's mechanics (Hz), and the keys of the
    spring that carries most of its strain energy. Absolute coordinates along x: frame (on the
    floor spring), rolling elements, carriage, lens, appendage; the rolling elements either stuck
    to the frame or sliding freely (the higher of the two counts)."""
    import numpy as np  # here, not at the top: `dsa-mj --help` loads this module and no numpy

    f, c, fr = rig.fine, rig.coarse, rig.frame
    springs = (("frame.k_N_per_m, frame.m_kg", fr.k_N_per_m),
               ("coarse.k_presliding_N_per_m, coarse.m_bristle_kg", c.k_presliding_N_per_m),
               ("fine.k_N_per_m", f.k_N_per_m),
               ("fine.k_flex_N_per_m, fine.m_appendage_kg", f.k_flex_N_per_m))
    best, best_keys = 0.0, ""
    for stuck in (True, False):
        # bodies, and for each spring the two bodies it joins (-1: the ground)
        if stuck:
            masses = [fr.m_kg + c.m_bristle_kg, c.m_carriage_kg, f.m_lens_kg, f.m_appendage_kg]
            ends = ((-1, 0), (0, 1), (1, 2), (2, 3))
        else:
            masses = [fr.m_kg, c.m_bristle_kg, c.m_carriage_kg, f.m_lens_kg, f.m_appendage_kg]
            ends = ((-1, 0), (1, 2), (2, 3), (3, 4))
        n = len(masses)
        K = np.zeros((n, n))
        for (_, k), (a, b) in zip(springs, ends, strict=True):
            for i, j, s in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
                if i >= 0 and j >= 0:
                    K[i, j] += s * k
        m_isqrt = 1.0 / np.sqrt(masses)
        w2, vec = np.linalg.eigh(K * np.outer(m_isqrt, m_isqrt))
        if w2[-1] > best:
            x = vec[:, -1] * m_isqrt  # the mode shape in displacements
            energy = [k * ((x[b] if b >= 0 else 0.0) - (x[a] if a >= 0 else 0.0)) ** 2
                      for (_, k), (a, b) in zip(springs, ends, strict=True)]
            best, best_keys = float(w2[-1]), springs[int(np.argmax(energy))][0]
    return math.sqrt(best) / (2 * math.pi), best_keys


#: the smallest friction std_N, as a fraction of max_N - min_N: below it the Beta law's shape
#: parameters pass ~1e11 and, by 1e16, scipy's quantile function returns NaN
BETA_MIN_RELATIVE_STD = 1e-6


def beta_shape(fr: FrictionParams) -> tuple[float, float]:
    """Shape parameters (a, b) of the Beta law on [min_N, max_N] with mean mean_N and standard
    deviation std_N, by the method of moments (dsa_mj/sim/friction.py builds the map from it).

    With m = (mean - min)/w, v = (std/w)^2, w = max - min: a = m c, b = (1 - m) c, c = m(1 - m)/v - 1.
    Both are > 0 exactly when min < mean < max and 0 < std^2 < (mean - min)(max - mean) (no law on
    [min, max] has a larger variance: Bhatia-Davis). InconsistentConfig otherwise, or when std is
    below BETA_MIN_RELATIVE_STD of the width (a numerically degenerate law)."""
    lo, mean, hi, std = fr.min_N, fr.mean_N, fr.max_N, fr.std_N
    if not lo < mean < hi:
        raise InconsistentConfig(
            f"friction needs min_N < mean_N < max_N, got min_N = {lo:g}, mean_N = {mean:g}, max_N = {hi:g} N")
    width = hi - lo
    m = (mean - lo) / width
    v = (std / width) ** 2
    std_max = math.sqrt((mean - lo) * (hi - mean))
    if not (0 < m < 1 and 0 < v < m * (1 - m)):
        raise InconsistentConfig(
            f"friction std_N = {std:g} N: no law on [min_N, max_N] = [{lo:g}, {hi:g}] N with "
            f"mean_N = {mean:g} N "
            f"has it; it must be in (0, sqrt((mean_N - min_N)(max_N - mean_N)) = {std_max:.4g}) N")
    if std < BETA_MIN_RELATIVE_STD * width:
        raise InconsistentConfig(
            f"friction std_N = {std:g} N is below {BETA_MIN_RELATIVE_STD:g} (max_N - min_N) = "
            f"{BETA_MIN_RELATIVE_STD * width:.3g} N: the Beta law degenerates numerically")
    common = m * (1 - m) / v - 1
    return m * common, (1 - m) * common


# --------------------------------------------------------------------------------------------
# Loading a config file, and what a result records about it
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RigConfig:
    """The parameters a run uses and where they came from: ``path`` (absolute; None for the
    defaults) and the sha256 of the bytes that were parsed. ``controller``: the file's
    ``[controller]`` table, the parameters of a user's controller (``--controller``: passed to its
    factory as they are; not rig parameters)."""

    params: RigParams
    path: Path | None = None
    sha256: str | None = None
    controller: dict[str, Any] = field(default_factory=dict)

    def provenance(self, design: Any = None) -> dict[str, Any]:
        """What ``result.json`` records: the config file's path and hash (None without one), the
        MJCF the defaults came from and its hash, and the full parameters (rig, and design if given:
        a dataclass, the design constants of dsa_mj/design/params.py)."""
        out: dict[str, Any] = {
            "config_path": None if self.path is None else str(self.path),
            "config_sha256": self.sha256,
            "model_path": str(MODEL_PATH),
            "model_sha256": file_sha256(MODEL_PATH),
            "rig": self.params.to_dict(),
        }
        if design is not None:
            out["design"] = dataclasses.asdict(design)
        return out


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


#: the table of a config file that holds a user controller's parameters, not the rig's
CONTROLLER_TABLE = "controller"


def load_rig_config(path: str | Path | None, base: RigParams | None = None) -> RigConfig:
    """The rig parameters of a TOML file (None: the defaults), with their provenance.

    The file is read once and bounded (:func:`dsa_mj.runtime.inputs.read_input`: at most 1 MiB; a
    pipe, ``/dev/stdin`` or a FIFO within 10 s, its bytes kept for a second load): the bytes parsed are
    the bytes hashed. Every problem is a one-line :class:`ConfigError`: a missing file, a folder, one
    larger than the limit, a stream that does not end, unreadable or binary content, invalid TOML,
    a ``[rig]`` table beside top-level keys or tables, unknown keys, values out of range,
    values that contradict each other. A ``[controller]`` table (beside the rig's tables or a
    ``[rig]`` table) is kept as it is, in ``RigConfig.controller``."""
    base = base or RigParams.default()
    if path is None:
        return RigConfig(base)
    path = Path(path)
    try:
        raw = read_input(path, "config")  # once, at most 1 MiB; a stream's bytes kept (runtime/inputs.py)
    except InputError as e:
        raise ConfigError(str(e)) from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text (UTF-8 TOML) file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    controller = data.pop(CONTROLLER_TABLE, {})
    if not isinstance(controller, dict):
        raise ConfigError(f"{path}: '{CONTROLLER_TABLE}' must be a table ([{CONTROLLER_TABLE}]: the "
                          f"parameters of your controller, --controller), got {controller!r}")
    if "rig" in data:
        others = sorted(k for k in data if k != "rig")
        if others:
            raise ConfigError(f"{path}: a [rig] table beside top-level keys or tables ({', '.join(others)}): "
                              "put every parameter inside [rig] or none")
        data = data["rig"]
    params = base.updated(data, source=str(path))
    for group, key in (("disturbance", "file"), ("friction", "map_file")):  # files named in the TOML:
        g = getattr(params, group)
        name = getattr(g, key)
        if name and not Path(name).is_absolute():  # relative to the TOML file's folder
            params = replace(params, **{group: replace(g, **{key: str((path.parent / name).resolve())})})
    where = path.resolve() if path.is_file() else Path(os.path.abspath(path))  # a pipe: as named
    return RigConfig(params, where, hashlib.sha256(raw).hexdigest(), controller)
