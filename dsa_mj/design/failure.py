"""Design failures the parameters cause, and the one line that says which parameters and why.

A part of the design (Sec. 4) that cannot be made from what it is given raises :class:`DesignError`
saying why (the fine loop is unstable, the Kalman filter has no steady state, ...).
:func:`dsa_mj.design.make_design` re-raises it naming the inputs of that part that differ from the
nominal rig (models/dsa.xml) and from the paper's design constants (:func:`differing_inputs`).
DesignError is a :class:`dsa_mj.params.ConfigError`: the command line prints it in one line and
exits 2 (dsa_mj/runtime/usererrors.py). An exception of any other kind from the design is a bug.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from dsa_mj.design.params import DesignParams, NominalModel
from dsa_mj.params import ConfigError, RigParams


class DesignError(ConfigError):
    """A part of the controllers' design cannot be made from its parameters; the message says why."""


#: the rig parameters (TOML paths of ``--config``) the controller's plant model (Table 1) is taken from
FINE_MODEL = ("fine.m_lens_kg", "fine.m_appendage_kg", "fine.k_N_per_m", "fine.c_N_s_per_m",
              "fine.K_af_N_per_V")
COARSE_MODEL = ("coarse.m_carriage_kg", "coarse.m_bristle_kg", "coarse.K_ac_N_per_V")
MODEL = ("m_f", "k", "c", "K_af", "m_c", "K_ac")  # NominalModel's fields
PID = ("pid_gain", "pid_zeros_hz", "pid_pole_hz")
KALMAN = ("kalman_q1_V2", "kalman_q2_V2", "kalman_n_m2")
SLIDING = ("lpf_A", "lpf_B", "lpf_C", "S")
LEADLAG = ("leadlag_crossover_hz", "leadlag_lead_ratio", "leadlag_lag_zero_ratio", "leadlag_lag_boost")

#: what each part of the design is made from: (rig paths, NominalModel fields, DesignParams fields)
PART_INPUTS: dict[str, tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]] = {
    "sliding mode": ((*COARSE_MODEL, "friction.max_N", "fs_hz"), ("m_c", "K_ac"),
                     (*SLIDING, "smc_switch_margin", "smc_layer_bandwidth_hz", "smc_reaching_hz")),
    "fine loop": ((*FINE_MODEL, "fine.tau_coil_s", "fs_hz", "delay_ticks"), ("m_f", "k", "c", "K_af"), PID),
    "Kalman filter": ((*FINE_MODEL, *COARSE_MODEL, "fs_hz", "delay_ticks"), MODEL, KALMAN),
    "decoupling": ((*FINE_MODEL, *COARSE_MODEL, "fine.tau_coil_s", "fs_hz", "delay_ticks"), MODEL,
                   (*PID, *KALMAN, "decoupling_lpf_hz")),
    "shaping filter": ((*COARSE_MODEL, "fs_hz"), ("m_c", "K_ac"), (*SLIDING, "gffc_order", "gffc_pole_hz")),
    "lead-lag": ((*COARSE_MODEL, "fs_hz", "delay_ticks"), ("m_c", "K_ac"), LEADLAG),
}


def rig_field(rig: RigParams, path: str) -> tuple[Any, str]:
    """The value at a TOML path of ``rig`` ("fine.k_N_per_m") and its unit."""
    group, _, name = path.rpartition(".")
    unit = next(f.metadata.get("unit", "") for f in dataclasses.fields(rig.value_at(group) if group else rig)
                if f.name == name)
    return rig.value_at(path), "" if unit == "-" else unit


def _value(v: Any, unit: str = "") -> str:
    text = f"{v:g}" if isinstance(v, float) else str(v)
    return f"{text} {unit}" if unit else text


def differing_inputs(part: str, rig: RigParams, model: NominalModel | None, design: DesignParams,
                     fs: float) -> list[str]:
    """The inputs of ``part`` (a key of PART_INPUTS) that differ from the nominal ones, as
    "fine.tau_coil_s = 1e-07 s (nominal 5e-05 s)": the rig's parameters (or, for a plant model
    given in place of the rig's, its fields), the control rate ``fs`` (Hz) if it is not the rig's,
    and the design constants that are not the paper's (DesignParams())."""
    paths, model_fields, design_fields = PART_INPUTS[part]
    nominal = RigParams.default()
    out = []
    for path in paths:
        if model is not None and path in FINE_MODEL + COARSE_MODEL:
            continue
        value, unit = rig_field(rig, path)
        was, _ = rig_field(nominal, path)
        if value != was:
            out.append(f"{path} = {_value(value, unit)} (nominal {_value(was, unit)})")
    if model is not None:
        rig_model = NominalModel.from_rig(nominal)
        out += [f"model.{name} = {_value(getattr(model, name))} (nominal {_value(getattr(rig_model, name))})"
                for name in model_fields if getattr(model, name) != getattr(rig_model, name)]
    if fs != rig.fs_hz:
        out.append(f"fs = {fs:g} Hz (the rig's fs_hz = {rig.fs_hz:g} Hz)")
    paper = DesignParams()
    out += [f"design.{name} = {_value(getattr(design, name))} (the paper's {_value(getattr(paper, name))})"
            for name in design_fields if getattr(design, name) != getattr(paper, name)]
    return out


def design_failure(part: str, why: DesignError, rig: RigParams, model: NominalModel | None,
                   design: DesignParams, fs: float) -> DesignError:
    """The one-line DesignError of ``part`` failing: "the controllers cannot be designed from
    INPUTS: WHY" (INPUTS: :func:`differing_inputs`, or "the nominal parameters" if none differ)."""
    inputs = differing_inputs(part, rig, model, design, fs)
    what = ", ".join(inputs) if inputs else "the nominal parameters"
    return DesignError(f"the controllers cannot be designed from {what}: {why}")
