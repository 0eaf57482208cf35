"""The whole design: :func:`make_design` runs every part and collects the discrete-time
coefficients the 20 kHz blocks need into one frozen :class:`Design`."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from dsa_mj.design.decoupling import DecouplingDesign, design_decoupling
from dsa_mj.design.failure import DesignError, design_failure
from dsa_mj.design.kalman import KalmanDesign, design_kalman
from dsa_mj.design.leadlag import LeadLagDesign, design_leadlag
from dsa_mj.design.lti import observability_determinant
from dsa_mj.design.params import DesignParams, NominalModel
from dsa_mj.design.pid import PIDDesign, design_pid
from dsa_mj.design.shaping import ShapingDesign, design_shaping
from dsa_mj.design.smc import SMCDesign, design_smc
from dsa_mj.params import RigParams
from dsa_mj.runtime.provenance import to_jsonable


@dataclass(frozen=True)
class Design:
    """Everything the 20 kHz blocks need, plus the design's figures of merit (SI units).

    fs (Hz), ts = 1/fs (s); delay_s: the command delay d the design models (u[n] applied at
    n Ts + d, the timing contract; d = RigParams.delay_ticks Ts); alpha: coarse reference blend
    (Sec. 4.4); u_f_max, u_c_max (V): the
    commands the rig can apply (fine amplifier range; coarse range and force limit F_max/K_ac).
    """

    model: NominalModel
    params: DesignParams
    fs: float
    ts: float
    delay_s: float
    alpha: float
    u_f_max: float
    u_c_max: float
    observability_det: float
    pid: PIDDesign
    kalman: KalmanDesign
    decoupling: DecouplingDesign
    smc: SMCDesign
    gffc: ShapingDesign
    leadlag: LeadLagDesign

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (JSON-safe: tuples become lists, inf becomes None)."""
        return to_jsonable(dataclasses.asdict(self))


def make_design(model: NominalModel | None = None, design: DesignParams | None = None,
                fs: float | None = None, params: RigParams | None = None) -> Design:
    """The full design. Defaults: the nominal rig (models/dsa.xml), Table 1, the paper's Sec. 4.

    model: the controller's plant model (default ``NominalModel.from_rig(params)``); design: the paper's
    design constants; fs: control rate in Hz (default params.fs_hz); params: the rig's parameters,
    which supply the coil lag, the command delay d = delay_ticks Ts, the friction bound d_c_max
    (= params.friction.max_N) and the actuator
    limits. Cached per argument set.

    Parameters no design can be made from (e.g. a fine loop the decoupling makes unstable, a
    stiffness k = 0 the Kalman filter cannot see x_c through) raise :class:`DesignError`, a
    one-line ConfigError: "the controllers cannot be designed from fine.k_N_per_m = 0 N/m (nominal
    ...): why", naming the inputs of the failing part that differ from the nominal rig's and the
    paper's. Arguments that are not parameters at all (fs <= 0, a mass <= 0) raise ValueError.
    """
    return _make_design_cached(model, design, fs, params)


@lru_cache(maxsize=16)
def _make_design_cached(model_arg: NominalModel | None, design: DesignParams | None, fs: float | None,
                        rig_params: RigParams | None) -> Design:
    rig = rig_params or RigParams.default()
    model = model_arg or NominalModel.from_rig(rig)
    params = design or DesignParams()
    fs = float(fs if fs is not None else rig.fs_hz)
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"fs must be a positive number of Hz, got {fs!r}")
    for name in ("m_f", "m_c", "K_af", "K_ac"):
        if not getattr(model, name) > 0:
            raise ValueError(f"NominalModel.{name} must be > 0, got {getattr(model, name)!r}")
    if not 0.0 <= params.alpha <= 1.0:
        raise ValueError(f"DesignParams.alpha must be in [0, 1], got {params.alpha!r}")
    ts = 1.0 / fs

    def part(name: str, build, *args):  # one part of the design; its DesignError names its inputs
        try:
            return build(*args)
        except DesignError as e:
            raise design_failure(name, e, rig, model_arg, params, fs) from None

    delay_s = rig.delay_ticks * ts  # the command delay d (the timing contract, dsa_mj/rig.py)
    smc = part("sliding mode", design_smc, model, params, ts, rig.friction.max_N)
    pid = part("fine loop", design_pid, model, params, ts, rig.fine.tau_coil_s, delay_s)
    kalman = part("Kalman filter", design_kalman, model, params, ts, delay_s)
    return Design(
        model=model, params=params, fs=fs, ts=ts, delay_s=delay_s, alpha=params.alpha,
        u_f_max=rig.fine.u_max_V,
        u_c_max=min(rig.coarse.u_max_V, rig.coarse.F_max_N / rig.coarse.K_ac_N_per_V),
        observability_det=observability_determinant(model),
        pid=pid,
        kalman=kalman,
        decoupling=part("decoupling", design_decoupling, model, params, pid, kalman, ts),
        smc=smc,
        gffc=part("shaping filter", design_shaping, smc, params, ts),
        leadlag=part("lead-lag", design_leadlag, model, params, ts, delay_s),
    )
