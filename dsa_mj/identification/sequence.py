"""The identification sequence: every measurement the calibration needs, on one rig, in order.

    1. fine FRF u_f -> x_f in closed loop            k, c, K_af (m_f given), the loop's S   (fine)
    2. fine-loop sensitivity, output injection         S at 40 / 80 Hz (Fig. 8)            (fine)
    3. coarse FRF u_c -> x_c while sliding             K_ac (m_c given), frame mode          (coarse)
    4. coarse FRF at rest                              pre-rolling contact k_ps, c_ps        (coarse)
    5. both actuators at 0 V                           floor rms and shape, head noise       (floor)
    6. out and back along the rail                     friction map: mean, std, min, max    (friction)
    7. breakaway starts                                static friction at a few positions   (friction)

Every move is bounded and guarded (:mod:`dsa_mj.identification.session`); the plan's total rig
time is checked against the envelope before the first move. The sequence stops at the first move
that does not complete (the rig tripped, hit a limit, did not answer or arm, Ctrl-C) with that
one-line reason in ``Identification.stopped``; every measurement made so far is kept (the raw
records of every move, the analysed results of every step that completed; a coarse fit without
the at-rest FRF holds k_ps, c_ps at the prior). The rig is left disarmed at 0 V.

:func:`identify_rig` takes any Rig (a simulated Plant, or ``hw.safety.SupervisedRig`` around
``hw.driver.UdpRig``) and the prior RigParams the host assumes; it never reads ground truth.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsa_mj.identification.adequacy import coarse_checks, fine_checks, floor_checks, friction_checks
from dsa_mj.identification.coarse import CoarsePlan, CoarseResult, fit_coarse, measure_rest, measure_sliding
from dsa_mj.identification.fine import (
    TWIN_FIT,
    FinePlan,
    FineResult,
    SensitivityResult,
    fit_fine,
    measure_fine,
    measure_sensitivity,
)
from dsa_mj.identification.floor import Chain, FloorResult, analyse_floor, record_at_rest
from dsa_mj.identification.friction import FrictionPlan, FrictionResult, breakaway_starts, friction_map
from dsa_mj.identification.session import Envelope, MoveRecord, SequenceStopped, Session, save_records
from dsa_mj.measure.adequacy import Check
from dsa_mj.params import RigParams


@dataclass(frozen=True)
class IdentificationPlan:
    """What the sequence measures and for how long. ``full()`` for a calibration, ``short()`` for
    tests (fewer periods, a shorter floor record, faster friction moves, fewer starts)."""

    fine: FinePlan = field(default_factory=lambda: FinePlan(**TWIN_FIT))
    sensitivity_periods: int = 6
    coarse: CoarsePlan = field(default_factory=CoarsePlan)
    floor_s: float = 4.0
    friction: FrictionPlan = field(default_factory=FrictionPlan)
    steps: tuple[str, ...] = ("fine", "sensitivity", "coarse", "rest", "floor", "friction", "starts")

    @classmethod
    def full(cls) -> IdentificationPlan:
        return cls()

    @classmethod
    def short(cls) -> IdentificationPlan:
        return cls(fine=FinePlan(periods=4, **TWIN_FIT), sensitivity_periods=3,
                   coarse=CoarsePlan(periods=3, rest_periods=3), floor_s=3.0,
                   friction=FrictionPlan(speed_m_per_s=0.05, starts=4))

    def rig_time_s(self, envelope: Envelope, fs: float) -> float:
        """Upper bound of the rig time the plan takes (s), to refuse one beyond the envelope up front."""
        f, c, fr = self.fine, self.coarse, self.friction
        t = 0.0
        if "fine" in self.steps:
            t += (f.periods + 1) * f.period / fs
        if "sensitivity" in self.steps:
            t += (self.sensitivity_periods + 1) * f.period / fs
        if "coarse" in self.steps:
            t += 2 * c.t_acc_s + 3.0 / c.bandwidth_hz + (c.periods + 1) * c.period / fs + 0.1
        if "rest" in self.steps:
            t += (c.rest_periods + 1) * c.rest_period / fs
        if "floor" in self.steps:
            t += self.floor_s
        lo, hi = envelope.travel_m
        if "friction" in self.steps:
            t += 2 * ((hi - lo - 2 * fr.margin_m) / fr.speed_m_per_s + fr.t_acc_s + 0.1)
        if "starts" in self.steps:
            t += fr.starts * (fr.start_move_m / fr.start_speed_m_per_s + 0.1)
        return t


@dataclass
class Identification:
    """Everything one sequence measured. A field is None when its step did not run or complete;
    ``checks``: each completed fit's adequacy checks (dsa_mj/identification/adequacy.py)."""

    prior: RigParams
    m_f_kg: float
    m_c_kg: float
    fine: FineResult | None = None
    sensitivity: SensitivityResult | None = None
    coarse: CoarseResult | None = None
    floor: FloorResult | None = None
    friction: FrictionResult | None = None
    stopped: str | None = None
    records: list[MoveRecord] = field(default_factory=list)
    checks: list[Check] = field(default_factory=list)
    rig_time_s: float = 0.0
    wall_time_s: float = 0.0

    @property
    def completed(self) -> bool:
        return self.stopped is None

    def chain(self) -> Chain:
        """The floor-to-heads chain from what was identified (the prior where it was not)."""
        p = self.prior
        k, c = p.fine.k_N_per_m, p.fine.c_N_s_per_m
        if self.fine is not None:
            k, c = self.fine.k.value, self.fine.c.value
        m_b = p.coarse.m_bristle_kg
        co, fr = p.coarse, p.frame
        k_ps, c_ps, M, k_fr, c_fr = (co.k_presliding_N_per_m, co.c_presliding_N_s_per_m, fr.m_kg,
                                     fr.k_N_per_m, fr.c_N_s_per_m)
        if self.coarse is not None:
            v = self.coarse.value
            k_ps, c_ps, M = v("k_ps"), v("c_ps"), v("M")
            w = 2 * np.pi * v("mode_hz")
            k_fr, c_fr = M * w * w, 2 * v("zeta") * M * w
        return Chain(m_f=self.m_f_kg, k=k, c=c, m_cb=self.m_c_kg - m_b, k_ps=k_ps, c_ps=c_ps, M=M + m_b,
                     k_fr=k_fr, c_fr=c_fr)

    @property
    def failed_checks(self) -> list[Check]:
        """The adequacy checks that failed: where the model does not explain the measurement."""
        return [c for c in self.checks if not c.passed]

    def save_records(self, path: str | Path) -> Path:
        """Every move's raw record in one ``.npz`` (:func:`~dsa_mj.identification.session.save_records`)."""
        return save_records(self.records, path)


def identify_rig(rig, prior: RigParams, plan: IdentificationPlan | None = None, *,
                 m_f_kg: float | None = None, m_c_kg: float | None = None, envelope: Envelope | None = None,
                 arm: bool = False,
                 progress: Callable[[str], None] | None = None,
                 on_move: Callable[[float], None] | None = None) -> Identification:
    """Run the sequence on ``rig`` (see the module docstring). m_f_kg, m_c_kg: the masses the user
    supplies (default: the prior's, Sec. 3.1). arm: arm a lab rig for each move (it moves only then).
    progress: callable(str), a line per move; on_move: called with the rig time so far (s) after
    each move (at most ``plan.rig_time_s``: a progress bar's count). The rig is closed (0 V,
    disarmed) at the end."""
    plan = plan or IdentificationPlan()
    envelope = envelope or Envelope()
    t_wall = time.perf_counter()
    need = plan.rig_time_s(envelope, rig.fs)
    if need > envelope.max_total_s:
        raise ValueError(f"the identification plan needs ~{need:.0f} s of rig time, more than the envelope's "
                         f"{envelope.max_total_s:g} s")
    session = Session(rig, prior, envelope, arm=arm, progress=progress, on_move=on_move)
    out = Identification(prior=prior, m_f_kg=prior.fine.m_f_kg if m_f_kg is None else m_f_kg,
                         m_c_kg=prior.coarse.m_c_kg if m_c_kg is None else m_c_kg, records=session.records)
    steps = plan.steps
    sliding = floor_record = None
    try:
        if "fine" in steps:
            frf, S, S_std = measure_fine(session, plan.fine)
            out.fine = fit_fine(prior, frf, S, S_std, out.m_f_kg, plan.fine.fit_band_hz,
                                plan.fine.second_mode)
        if "sensitivity" in steps:
            out.sensitivity = measure_sensitivity(session, periods=plan.sensitivity_periods,
                                                  period=plan.fine.period)
        if "coarse" in steps:
            sliding = measure_sliding(session, plan.coarse, out.m_c_kg)
            out.coarse = fit_coarse(prior, sliding, None, out.m_c_kg, plan.coarse.band_hz)
        if "rest" in steps and sliding is not None:
            rest = measure_rest(session, plan.coarse)
            out.coarse = fit_coarse(prior, sliding, rest, out.m_c_kg, plan.coarse.band_hz)
        if "floor" in steps:
            rec = record_at_rest(session, plan.floor_s)
            out.floor = analyse_floor(rec["x_f"], rec["x_c"], session.fs, out.chain(), prior.floor,
                                      prior.sensor.resolution_m)
            floor_record = rec
        if "friction" in steps:
            K_ac = out.coarse.K_ac.value if out.coarse is not None else prior.coarse.K_ac_N_per_V
            out.friction = friction_map(session, K_ac, out.m_c_kg, plan.friction)
        if "starts" in steps and out.friction is not None:
            out.friction = breakaway_starts(session, out.friction, plan.friction)
    except SequenceStopped as e:
        out.stopped = str(e)
    except KeyboardInterrupt:
        out.stopped = "interrupted"
    finally:
        session.close()
        out.rig_time_s = session.rig_time_s
        out.wall_time_s = time.perf_counter() - t_wall
    out.checks = adequacy_checks(out, floor_record)
    if out.stopped and progress is not None:
        progress(f"identification stopped: {out.stopped}")
    return out


def adequacy_checks(ident: Identification, floor_record: MoveRecord | None) -> list[Check]:
    """The adequacy checks of every fit ``ident`` holds (dsa_mj/identification/adequacy.py); the
    floor's need its 0 V record."""
    fs = ident.prior.fs_hz
    out: list[Check] = []
    if ident.fine is not None:
        out += fine_checks(ident.fine, fs)
    if ident.coarse is not None:
        out += coarse_checks(ident.coarse, fs)
    if ident.floor is not None and floor_record is not None:
        out += floor_checks(floor_record["x_f"], floor_record["x_c"], fs, ident.floor, ident.chain())
    if ident.friction is not None:
        out += friction_checks(ident.friction)
    return out
