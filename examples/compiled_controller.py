"""Your own controller, compiled: the example to copy (docs/compiled-controller.md).

Fine actuator: the paper's tamed PID (12) on e = r - x_f, plus the fine feedforward and the
decoupling of Sec. 4.4, u_ff = (m_f r'' + LPF[k (r - xhat_c) + c (r' - xhatdot_c)]) / K_af.
Coarse actuator: master-slave, the design's lead-lag (Sec. 4.5) times ``coarse_gain`` on
e_c = x_f - xhat_c, plus the feedforward m_c r''/K_ac. Both on a Kalman estimate of its own
(the design's filter (8)-(9) in plain coordinates x = [x_f, xdot_f, x_c, xdot_c]); every gain from
dsa_mj.design. (Fig. 12(b) fuses the same blocks: dsa_mj.control.dsa.BenchmarkController.)

    from examples.compiled_controller import make
    ctrl = make(make_design(params=params), coarse_gain=1.0)
    result = run_loop(Plant(params), ctrl, tr1(), 0.5, LoopLimits.from_rig(params))  # runs compiled

One kernel, ``step``, serves the compiled loops (through ``controller_kernel()``) and the Python
interface (``ctrl.step``), so both engines give the same numbers bit for bit.
Run ``python -m examples.compiled_controller`` for a 1 mm move on the simulated rig.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dsa_mj.control.errors import non_finite_command, non_finite_input
from dsa_mj.control.kernel import STEP_SIGNATURE, ControllerKernel, CtrlStatus
from dsa_mj.kernels.slots import Slots


class Coef(Slots):
    """``coef``: the gains; the Kalman filter's matrices follow at KF_A, KF_B, KF_M."""

    PID_B0 = "tamed PID (12) b0, V/m"
    PID_B1 = "tamed PID b1"
    PID_B2 = "tamed PID b2"
    PID_A1 = "tamed PID a1"
    PID_A2 = "tamed PID a2"
    FF_M = "fine feedforward m_f / K_af, V s^2/m"
    DEC_A = "decoupling low-pass pole a"
    DEC_K = "decoupling (1 - a) k / K_af, V/m"
    DEC_C = "decoupling (1 - a) c / K_af, V s/m"
    LL_B0 = "coarse lead-lag (Sec. 4.5) b0 times coarse_gain, V/m"
    LL_B1 = "coarse lead-lag b1 times coarse_gain"
    LL_B2 = "coarse lead-lag b2 times coarse_gain"
    LL_A1 = "coarse lead-lag a1"
    LL_A2 = "coarse lead-lag a2"
    FF_COARSE = "coarse feedforward m_c / K_ac, V s^2/m"
    U_F_MAX = "fine command limit, V"
    U_C_MAX = "coarse command limit, V"


KF_A = len(Coef)  #: Kalman Ad (4 x 4, row by row) of x = [x_f, xdot_f, x_c, xdot_c]
KF_B = KF_A + 16  #: Kalman Bd (4 x 2) of u = [u_f, u_c]
KF_M = KF_B + 8  #: Kalman gain M (4) on y = x_f
N_COEF = KF_M + 4


class State(Slots):
    """``state``: the Kalman estimate x[n|n], u[n-1], the filters' states, the recorded signals."""

    N_STEPS = "steps since reset"
    XF = "Kalman xhat_f, m"
    VF = "Kalman xhatdot_f, m/s"
    XC = "Kalman xhat_c, m (recorded: xhat_c)"
    VC = "Kalman xhatdot_c, m/s"
    U_F_PREV = "u_f[n-1] applied, V"
    U_C_PREV = "u_c[n-1] applied, V"
    PID_S1 = "tamed PID state 1"
    PID_S2 = "tamed PID state 2"
    DEC_Q = "decoupling low-pass output, V"
    LL_S1 = "lead-lag state 1"
    LL_S2 = "lead-lag state 2"
    R_C = "coarse reference r_c = x_f, m (recorded: r_c)"
    U_PID = "tamed PID output, V (recorded: u_pid)"
    U_FF = "fine feedforward and decoupling, V (recorded: u_ff)"


def coefficients(design, coarse_gain: float) -> np.ndarray:
    """Every gain in one array (layout :class:`Coef`, then the Kalman matrices), from a Design."""
    if not (isinstance(coarse_gain, (int, float)) and 0 < coarse_gain < math.inf):
        raise ValueError(f"coarse_gain must be a positive number, got {coarse_gain!r}")
    m, c = design.model, np.zeros(N_COEF)
    b, a = design.pid.b, design.pid.a
    c[Coef.PID_B0:Coef.PID_A2 + 1] = [b[0] / a[0], b[1] / a[0], b[2] / a[0], a[1] / a[0], a[2] / a[0]]
    pole = design.decoupling.pole
    c[Coef.FF_M], c[Coef.DEC_A] = m.m_f / m.K_af, pole
    c[Coef.DEC_K], c[Coef.DEC_C] = (1 - pole) * m.k / m.K_af, (1 - pole) * m.c / m.K_af
    b, a = design.leadlag.num_z, design.leadlag.den_z
    g = coarse_gain / a[0]
    c[Coef.LL_B0:Coef.LL_A2 + 1] = [g * b[0], g * b[1], g * b[2], a[1] / a[0], a[2] / a[0]]
    c[Coef.FF_COARSE] = m.m_c / m.K_ac
    c[Coef.U_F_MAX], c[Coef.U_C_MAX] = design.u_f_max, design.u_c_max
    kd = design.kalman
    c[KF_A:KF_B], c[KF_B:KF_M], c[KF_M:N_COEF] = np.ravel(kd.Ad), np.ravel(kd.Bd), kd.M
    return c


def initial_state(x_f0: float) -> np.ndarray:
    """At rest with x_f = x_c = r = x_f0 (m), commands zero: an equilibrium of every part."""
    s = np.zeros(len(State))
    s[State.XF] = s[State.XC] = s[State.R_C] = x_f0
    return s


@njit(cache=True)
def _predict(c, i, s, u_f, u_c):
    """Row i of x[n|n-1] = Ad x[n-1|n-1] + Bd u[n-1] (8)."""
    a, b = KF_A + 4 * i, KF_B + 2 * i
    return (c[a] * s[State.XF] + c[a + 1] * s[State.VF] + c[a + 2] * s[State.XC] + c[a + 3] * s[State.VC]
            + c[b] * u_f + c[b + 1] * u_c)


@njit(STEP_SIGNATURE, cache=True)  # the one signature of compiled controllers (dsa_mj/control/kernel.py)
def step(c, s, x_f, r, r_d, r_dd):
    """One tick: y[n] = x_f (m), r, r', r'' (m, m/s, m/s^2) -> (status, u_f, u_c), V."""
    t = x_f + r + r_d + r_dd
    if t - t != 0.0:  # NaN or inf in an input: change nothing
        return CtrlStatus.BAD_INPUT, 0.0, 0.0
    s[State.N_STEPS] += 1.0
    # Kalman (8)-(9): predict with u[n-1], correct with y[n]; the control uses x[n|n]
    u_f_prev, u_c_prev = s[State.U_F_PREV], s[State.U_C_PREV]
    pf, pv = _predict(c, 0, s, u_f_prev, u_c_prev), _predict(c, 1, s, u_f_prev, u_c_prev)
    pc, pw = _predict(c, 2, s, u_f_prev, u_c_prev), _predict(c, 3, s, u_f_prev, u_c_prev)
    inn = x_f - pf
    xf, vf = pf + c[KF_M] * inn, pv + c[KF_M + 1] * inn
    xc, vc = pc + c[KF_M + 2] * inn, pw + c[KF_M + 3] * inn
    # fine: tamed PID (12) on e = r - x_f (transposed direct form II), feedforward and decoupling
    e = r - x_f
    u_pid = c[Coef.PID_B0] * e + s[State.PID_S1]
    s[State.PID_S1] = c[Coef.PID_B1] * e - c[Coef.PID_A1] * u_pid + s[State.PID_S2]
    s[State.PID_S2] = c[Coef.PID_B2] * e - c[Coef.PID_A2] * u_pid
    q = c[Coef.DEC_A] * s[State.DEC_Q] + c[Coef.DEC_K] * (r - xc) + c[Coef.DEC_C] * (r_d - vc)
    s[State.DEC_Q] = q
    u_ff = c[Coef.FF_M] * r_dd + q
    u_f = u_pid + u_ff
    # coarse: master-slave, lead-lag on e_c = x_f - xhat_c, plus feedforward
    e_c = x_f - xc
    u_ll = c[Coef.LL_B0] * e_c + s[State.LL_S1]
    s[State.LL_S1] = c[Coef.LL_B1] * e_c - c[Coef.LL_A1] * u_ll + s[State.LL_S2]
    s[State.LL_S2] = c[Coef.LL_B2] * e_c - c[Coef.LL_A2] * u_ll
    u_c = u_ll + c[Coef.FF_COARSE] * r_dd
    # the rig's limits; the Kalman filter is fed what is applied
    u_f = min(max(u_f, -c[Coef.U_F_MAX]), c[Coef.U_F_MAX])
    u_c = min(max(u_c, -c[Coef.U_C_MAX]), c[Coef.U_C_MAX])
    s[State.XF], s[State.VF], s[State.XC], s[State.VC] = xf, vf, xc, vc
    s[State.R_C], s[State.U_PID], s[State.U_FF] = x_f, u_pid, u_ff
    if u_f != u_f or u_c != u_c:  # a NaN command: the state is corrupt
        return CtrlStatus.BAD_OUTPUT, u_f, u_c
    s[State.U_F_PREV], s[State.U_C_PREV] = u_f, u_c
    return CtrlStatus.OK, u_f, u_c


class MasterSlave:
    """The controller for the loop: ``reset(x_f0)``, ``step(x_f, r, r_d, r_dd) -> (u_f, u_c)``,
    the recorded r_c, xhat_c, sigma, and ``controller_kernel()`` for the compiled loops."""

    sigma = math.nan  # no sliding surface: NaN in the record, as NO_SLOT gives the compiled loop

    def __init__(self, design, coarse_gain: float = 1.0):
        self.coef = coefficients(design, coarse_gain)
        self.state = initial_state(0.0)

    def reset(self, x_f0: float = 0.0) -> None:
        if not math.isfinite(x_f0):
            raise ValueError(f"reset: x_f0 must be finite, got {x_f0!r}")
        self.state[:] = initial_state(x_f0)  # in place: the kernel holds this very array

    def step(self, x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
        status, u_f, u_c = step(self.coef, self.state, x_f, r, r_d, r_dd)
        if status == CtrlStatus.BAD_INPUT:  # step numbers as the compiled loops word them
            raise non_finite_input(int(self.state[State.N_STEPS]), x_f, r, r_d, r_dd)
        if status != CtrlStatus.OK:
            raise non_finite_command(int(self.state[State.N_STEPS]), u_f, u_c)
        return u_f, u_c

    @property
    def r_c(self) -> float:
        return self.state.item(State.R_C)

    @property
    def xhat_c(self) -> float:
        return self.state.item(State.XC)

    def controller_kernel(self) -> ControllerKernel:
        return ControllerKernel(step, self.coef, self.state, slot_r_c=State.R_C, slot_xhat_c=State.XC,
                                extra_signals=(("u_pid", "V", State.U_PID), ("u_ff", "V", State.U_FF)))


def make(design, **params) -> MasterSlave:
    """The controller for ``design`` (a dsa_mj.design.Design); params: ``coarse_gain`` (default 1)."""
    return MasterSlave(design, **params)


def main() -> None:
    from dsa_mj.design import make_design
    from dsa_mj.loop import LoopLimits, run_loop
    from dsa_mj.params import RigParams
    from dsa_mj.sim.plant import Plant
    from dsa_mj.trajectory.moves import minimum_jerk

    params = RigParams.default()
    move = minimum_jerk(distance_m=1e-3, duration_s=0.05, t0_s=0.005)  # 1 mm in 50 ms
    for engine in ("compiled", "python"):
        result = run_loop(Plant(params, seed=1), make(make_design(params=params)), move, 0.1,
                          LoopLimits.from_rig(params), engine=engine)
        e_nm = 1e9 * np.abs(result["e"])
        print(f"{engine:8s} {result.reason.value}: max |e| {e_nm.max():.1f} nm, final |e| {e_nm[-1]:.2f} nm, "
              f"max |x_f - x_c| {1e6 * np.abs(result['rel']).max():.1f} um")


if __name__ == "__main__":
    main()
