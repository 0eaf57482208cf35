"""Rig parameters the controllers cannot be designed from are a one-line ConfigError naming them
(dsa_mj/design/failure.py), and parameters they can be designed from give a design.

Before: make_design let the parts' own errors out, none naming a parameter: ValueError("the fine loop
with decoupling is unstable") for fine.K_af_N_per_V = 1, LinAlgError("Failed to find a finite
solution.") for fine.k_N_per_m = 0, ValueError("loop gain has no crossover") for a crossover above
the Nyquist frequency -- and for fine.tau_coil_s = 1e-7 s, whose loop does cross over at 1 kHz:
python-control's polynomial margins lose that crossover (a pole of the ZOH plant at z ~ 1e-218),
and at 1e-6 s return a "crossover" where |L| = 1.05. Those two are not the parameters' fault:
the margins now check the crossovers they are given (lti.margins) and the design is made.
"""

from __future__ import annotations

import dataclasses
import math

import control as ct
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dsa_mj.control import fused
from dsa_mj.design import Design, DesignError, fine_plant_tf, freq_response, make_design, pid_discrete_tf
from dsa_mj.design.failure import PART_INPUTS, rig_field
from dsa_mj.design.params import NominalModel
from dsa_mj.params import ConfigError, InconsistentConfig, RigParams
from dsa_mj.runtime.usererrors import is_user_error, one_line

RIG = RigParams.default()


def _one_line_design_error(table: dict, *needles: str) -> str:
    with pytest.raises(DesignError) as e:
        make_design(params=RIG.updated(table))  # each value in range, and consistent with the others
    text = str(e.value)
    assert isinstance(e.value, ConfigError) and is_user_error(e.value) and one_line(e.value) == text
    assert text.startswith("the controllers cannot be designed from ")
    for needle in needles:
        assert needle in text, text
    return text


@pytest.mark.parametrize(("table", "needles"), [
    ({"fine": {"k_N_per_m": 0.0}},
     ("fine.k_N_per_m = 0 N/m (nominal 42 N/m)", "Kalman filter (11) has no steady state", "k^2/m_f^2 = 0")),
    # 4x the actuator gain: with the command delay's phase loss the decoupled loop is unstable (at 1 N/V
    # the sampled loop without the coil lag already has no crossover: the third case's error)
    ({"fine": {"K_af_N_per_V": 0.1}},
     ("fine.K_af_N_per_V = 0.1 N/V (nominal 0.0259 N/V)", "decoupling", "is unstable", "|z| = ")),
    ({"fine": {"m_lens_kg": 2.35e-5, "K_af_N_per_V": 1.0}},  # a loop gain far too high: |L| > 1 to fs/2
     ("fine.m_lens_kg = 2.35e-05 kg", "fine.K_af_N_per_V = 1 N/V", "stays above 1 up to the Nyquist "
      "frequency, 1e+04 Hz: no crossover")),
])
def test_parameters_no_design_can_be_made_from_are_named_in_one_line(table, needles):
    text = _one_line_design_error(table, *needles)
    assert "fine.c_N_s_per_m" not in text and "coarse." not in text  # only what differs is named


def test_the_inputs_named_are_those_of_the_failing_part():
    """A change the failing part does not read is not named: the Kalman filter does not read the coil lag."""
    text = _one_line_design_error({"fine": {"k_N_per_m": 0.0, "tau_coil_s": 2e-5}}, "fine.k_N_per_m = 0")
    assert "tau_coil_s" not in text
    assert "fine.tau_coil_s" in PART_INPUTS["fine loop"][0]
    assert "fine.tau_coil_s" not in PART_INPUTS["Kalman filter"][0]


def _sampled_loop_gain_at(design: Design, tau_coil_s: float, f_hz: float) -> complex:
    """|C_PID(z) K_af P_f(z)| of the design's own coefficients, the plant with the coil lag behind the
    hold that switches at the command delay d: rebuilt here, independently of the margins'
    computation, as python-control's ZOH over [0, d) (u[n-1]) then over [d, Ts) (u[n])."""
    ss = ct.ss(fine_plant_tf(design.model, tau_coil_s))
    d, ts = design.delay_s, design.ts
    first, rest = ct.sample_system(ss, d, "zoh"), ct.sample_system(ss, ts - d, "zoh")
    A1, B1, A2, B2 = (np.asarray(m) for m in (first.A, first.B, rest.A, rest.B))
    n = A1.shape[0]
    A = np.block([[A2 @ A1, A2 @ B1], [np.zeros((1, n)), np.zeros((1, 1))]])
    Pd = ct.ss(A, np.vstack([B2, [[1.0]]]), np.hstack([np.asarray(ss.C), [[0.0]]]), 0.0, ts)
    return complex(freq_response(pid_discrete_tf(design.pid, design.ts) * Pd, f_hz)[0])


@pytest.mark.parametrize("tau_coil_s", [RIG.fine.tau_coil_s, 1e-6, 1e-7])
def test_a_fast_coil_lag_designs_and_its_sampled_crossover_is_one(tau_coil_s):
    """Before: 1e-7 s raised "no crossover"; at 1e-6 s the reported crossover had |L| = 1.05."""
    d = make_design(params=RIG.updated({"fine": {"tau_coil_s": tau_coil_s}}))
    p = d.pid
    assert abs(_sampled_loop_gain_at(d, tau_coil_s, p.crossover_sampled_hz)) == pytest.approx(1.0, abs=1e-6)
    if tau_coil_s < d.ts / 10:  # a lag far below Ts delays the sampled loop by ~tau: 360 f_c tau deg
        assert p.phase_margin_sampled_no_coil_deg - p.phase_margin_sampled_deg == pytest.approx(
            360 * p.crossover_sampled_hz * tau_coil_s, abs=0.01)


# -- every rig the validation accepts: a design or a ConfigError ------------------------------------
#: what make_design reads of the rig: the parts' inputs and the actuator limits
DESIGN_PATHS = sorted({p for paths, _, _ in PART_INPUTS.values() for p in paths}
                      | {"fine.u_max_V", "coarse.u_max_V", "coarse.F_max_N"})


def _field_range(path: str) -> tuple[float, float]:
    *groups, name = path.split(".")
    obj = RIG
    for g in groups:
        obj = getattr(obj, g)
    return next(f.metadata["range"] for f in dataclasses.fields(obj) if f.name == name)


def _values(path: str):
    """The ends of a parameter's allowed range, and values between them (log-uniform)."""
    lo, hi = _field_range(path)
    low = lo if lo > 0 else hi * 1e-9
    between = st.floats(math.log(low), math.log(hi)).map(math.exp).filter(lambda v: lo <= v <= hi)
    return st.one_of(st.sampled_from([lo, hi]), between)


@st.composite
def design_tables(draw):
    """A few of the parameters make_design reads, each anywhere in its allowed range."""
    table: dict = {}
    for path in draw(st.lists(st.sampled_from(DESIGN_PATHS), min_size=1, max_size=4, unique=True)):
        *groups, name = path.split(".")
        d = table
        for g in groups:
            d = d.setdefault(g, {})
        d[name] = draw(_values(path))
    return table


@settings(max_examples=8, deadline=None, derandomize=True)
@given(table=design_tables())
def test_any_rig_in_range_designs_or_is_one_config_error(table):
    """Offline, 3000 such rigs (all of these parameters, 30 % of them drawn each time) gave a design,
    an InconsistentConfig or one of the DesignErrors above, and nothing else."""
    try:
        rig = RIG.updated(table)
    except InconsistentConfig:  # values that contradict each other: refused on loading (test_config_fuzz)
        assume(False)
    try:
        d = make_design(params=rig)
    except ConfigError as e:
        assert isinstance(e, DesignError) and is_user_error(e) and one_line(e) == str(e), table
        return
    for sliding_mode in (True, False):  # the gains the 20 kHz blocks run on, Fig. 12(a) and (b)
        assert np.all(np.isfinite(fused.coefficients(d, sliding_mode))), table


def test_named_values_are_read_from_the_rig():
    assert rig_field(RIG, "fine.tau_coil_s") == (RIG.fine.tau_coil_s, "s")
    assert rig_field(RIG, "fs_hz") == (RIG.fs_hz, "Hz")
    assert rig_field(RIG, "substeps")[1] == ""  # dimensionless: no unit


def test_non_parameters_stay_value_errors():
    """What is not a rig's parameter at all (a bad argument of the API) is not a user's config."""
    with pytest.raises(ValueError, match="fs must be") as e:
        make_design(fs=-1.0)
    assert not isinstance(e.value, ConfigError)
    with pytest.raises(ValueError, match="m_f") as e:
        make_design(model=dataclasses.replace(NominalModel.from_rig(RIG), m_f=0.0))
    assert not isinstance(e.value, ConfigError)
