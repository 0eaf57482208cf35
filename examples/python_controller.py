"""A controller of your own, in Python, for every command (docs/your-controller.md).

    dsa-mj run fast_positioning --controller examples/python_controller.py:make
    dsa-mj run fast_positioning --controller examples/python_controller.py:make --config mine.toml
    dsa-mj rig emulate --port 9870 --mode lockstep &
    dsa-mj run fast_positioning --controller examples/python_controller.py:make \\
        --rig 127.0.0.1:9870 --arm --rig-timeout 5

``make(design, **params)`` is the factory the commands call: ``design`` is what
``dsa_mj.design.make_design`` returns for the run's rig, ``params`` the ``[controller]`` table of
``--config`` (here ``alpha`` and ``decoupling_lpf``: ``[controller]`` / ``alpha = 0.5``).

A starting point to change: the paper's dual stage control (Fig. 12(a)) written out from its
blocks, in plain Python. Fine actuator: the Kalman filter (11) on y = x_f, the tamed PID (12) on
r - x_f, the feedforward (4) and the decoupling (6), its relative force through a one-pole
low-pass (or not: ``decoupling_lpf = false``). Coarse actuator: the sliding mode controller
(Sec. 4.3) on r_c = G_ffc((1 - alpha) r + alpha x_f), alpha the blend of reference and lens
position (the paper's by default). Metres in, volts out; the loop calls ``reset`` once and ``step``
every 50 us tick, and records ``r_c``, ``sigma`` and ``xhat_c`` after each step, and the signals
``recorded_signals`` names (here the PID's share of u_f and the decoupling force).
"""

from __future__ import annotations

import math

from dsa_mj.control.kalman import SteadyStateKalman
from dsa_mj.control.pid import TamedPID
from dsa_mj.control.shaping import ShapingFilter
from dsa_mj.control.smc import SlidingModeController


class BlendedDualStage:
    """Fig. 12(a) from its blocks, with the blend ``alpha`` (0: r_c follows the reference, 1: the
    lens) and the decoupling's low-pass (``decoupling_lpf``) as parameters."""

    #: signals of its own the loop records after each step, beside r_c, sigma and xhat_c: float
    #: attributes, (name, SI unit); in the recording as controller/NAME, in `dsa-mj export` too
    recorded_signals = (("u_pid", "V"), ("f_dec", "N"))

    def __init__(self, design, alpha: float | None = None, decoupling_lpf: bool = True):
        alpha = design.alpha if alpha is None else float(alpha)
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"alpha must be in 0..1, got {alpha!r}")
        self.m = design.model  # the controller's model: m_f, m_c (kg), k (N/m), c (N s/m), K_af, K_ac (N/V)
        self.alpha = alpha
        self.lpf = design.decoupling.pole if decoupling_lpf else 0.0  # the one-pole low-pass, per tick
        self.kalman = SteadyStateKalman(design.kalman)
        self.pid = TamedPID(design.pid)
        self.gffc = ShapingFilter(design.gffc)
        self.smc = SlidingModeController(design.smc)
        self.u_f_max, self.u_c_max = design.u_f_max, design.u_c_max  # what the rig applies, V
        self.reset(0.0)

    def reset(self, x_f0: float = 0.0) -> None:
        """At rest with x_f = x_c = r = x_f0 (m): every state consistent, commands zero."""
        x_f0 = float(x_f0)
        self.kalman.reset(x_f0)
        self.pid.reset()
        self.gffc.reset(x_f0)
        self.smc.reset(x_f0)
        self.f_dec = 0.0  # the low-passed relative coupling force, N
        self.u_pid = 0.0  # the tamed PID's share of u_f, V
        self.u_f = self.u_c = 0.0
        self.r_c = self.xhat_c = x_f0
        self.sigma = 0.0

    def step(self, x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
        """y[n] = x_f and the reference at tick n (m, m/s, m/s^2) -> (u_f, u_c) in V."""
        if not math.isfinite(x_f + r + r_d + r_dd):
            raise ValueError(f"non-finite input: x_f={x_f!r}, r={r!r}, r_d={r_d!r}, r_dd={r_dd!r}")
        m, kal = self.m, self.kalman
        kal.step(x_f, self.u_f, self.u_c)  # the commands applied over the last tick
        # fine: tamed PID on r - x_f, plus (m_f r'' + LPF[k (r - xhat_c) + c (r' - xhatdot_c)]) / K_af
        f_rel = m.k * (r - kal.xc) + m.c * (r_d - kal.vc)
        self.f_dec = self.lpf * self.f_dec + (1.0 - self.lpf) * f_rel
        self.u_pid = self.pid.step(r - x_f)
        u_f = self.u_pid + (m.m_f * r_dd + self.f_dec) / m.K_af
        # coarse: blend, shape, slide
        self.r_c = self.gffc.step((1.0 - self.alpha) * r + self.alpha * x_f)
        u_c = self.smc.step(self.r_c, kal.xc, kal.vc)
        self.xhat_c, self.sigma = kal.xc, self.smc.sigma
        self.u_f = min(max(u_f, -self.u_f_max), self.u_f_max)
        self.u_c = min(max(u_c, -self.u_c_max), self.u_c_max)
        return self.u_f, self.u_c


def make(design, **params):
    """The factory ``--controller examples/python_controller.py:make`` names: ``params`` are the
    ``[controller]`` table of ``--config`` (alpha, decoupling_lpf)."""
    return BlendedDualStage(design, **params)
