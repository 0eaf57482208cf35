"""A light rig: the rigid two-mass model of (2)-(6) with Table 1's values, exactly discretised.

:class:`LinearRig` implements :class:`dsa_mj.rig.Rig` without MuJoCo (~3 us per step): the rig
the emulator serves for protocol tests and wallclock timing runs (``--plant linear``), and a
quick stand-in for :class:`dsa_mj.sim.plant.Plant` wherever the physics beyond the linear model
(friction, frame mode, floor vibration, DAC quantisation) does not matter.
"""

from __future__ import annotations

import math
import random

import numpy as np
from scipy.signal import cont2discrete

from dsa_mj.params import RigParams
from dsa_mj.rig import Measurement, Truth


class LinearRig:
    """The rigid two-mass DSA of (2)-(6) with Table 1's values, exactly discretised (ZOH) at fs.

    m_f x_f'' = K_af u_f - k (x_f - x_c) - c (x_f' - x_c')                       (2), (4), (6)
    m_c x_c'' = F_c + k (x_f - x_c) + c (x_f' - x_c') - K_af u_f                 (3), the fine's reaction
    F_c = clip(K_ac u_c, +-F_max)                                                (1)

    No friction, frame mode, floor vibration or DAC quantisation; the fine end stop is inelastic.
    Sensors as on the rig: noise, 1.25 nm quantisation, lock lost above v_max. Units: m, V, s.
    Implements :class:`dsa_mj.rig.Rig`; ~3 us per step (for wallclock emulation and tests).
    """

    def __init__(self, params: RigParams | None = None, seed: int = 0, *, noise: bool = True):
        self.params = params or RigParams.default()
        self.seed = seed
        self.fs = self.params.fs_hz
        f, co, s = self.params.fine, self.params.coarse, self.params.sensor
        m_f, m_c, k, c, K_af = f.m_f_kg, co.m_c_kg, f.k_N_per_m, f.c_N_s_per_m, f.K_af_N_per_V
        A = [[0.0, 1.0, 0.0, 0.0],
             [-k / m_f, -c / m_f, k / m_f, c / m_f],
             [0.0, 0.0, 0.0, 1.0],
             [k / m_c, c / m_c, -k / m_c, -c / m_c]]
        B = [[0.0, 0.0], [K_af / m_f, 0.0], [0.0, 0.0], [-K_af / m_c, 1.0 / m_c]]  # u_f (V), F_c (N)
        sys_c = (np.array(A), np.array(B), np.eye(4), np.zeros((4, 2)))
        Ad, Bd, *_ = cont2discrete(sys_c, self.params.ts_s, "zoh")
        self._Ad = tuple(tuple(float(v) for v in row) for row in Ad)
        self._Bd = tuple(tuple(float(v) for v in row) for row in Bd)
        self._K_ac = co.K_ac_N_per_V
        self._uf_max, self._uc_max, self._F_max = f.u_max_V, co.u_max_V, co.F_max_N
        self._stroke = f.stroke_m
        self._res, self._v_max = s.resolution_m, s.v_max_m_per_s
        self._std = s.noise_std_m if noise else 0.0
        self._meas = Measurement()
        self._truth = Truth()
        self.reset()

    def reset(self, x_c0: float = 0.0) -> Measurement:
        """At rest, carriage at x_c0 (m), lens centred, tick 0, noise stream restarted; y[0]."""
        self._x = [x_c0, 0.0, x_c0, 0.0]  # x_f, v_f, x_c, v_c
        self._u_f = self._F_c = 0.0
        self._rng = random.Random(self.seed)
        self.tick = 0
        self._meas.lock_f = self._meas.lock_c = True
        self._sample()
        return self._meas

    def step(self, u_f: float, u_c: float) -> Measurement:
        """Apply u[n] (V) over one tick; return y[n+1] (the object is reused)."""
        u_f = min(max(u_f, -self._uf_max), self._uf_max)
        F_c = min(max(self._K_ac * min(max(u_c, -self._uc_max), self._uc_max), -self._F_max), self._F_max)
        self._u_f, self._F_c = u_f, F_c
        x = self._x
        self._x = [a0 * x[0] + a1 * x[1] + a2 * x[2] + a3 * x[3] + b0 * u_f + b1 * F_c
                   for (a0, a1, a2, a3), (b0, b1) in zip(self._Ad, self._Bd, strict=True)]
        x = self._x
        d = x[0] - x[2]
        if abs(d) > self._stroke:  # inelastic end stop
            x[0] = x[2] + math.copysign(self._stroke, d)
            x[1] = x[3]
        self.tick += 1
        self._sample()
        return self._meas

    def rehome(self) -> None:
        """Re-establish lock; the counts read the true positions again."""
        self._meas.lock_f = self._meas.lock_c = True
        self._sample()

    def close(self) -> None:
        """Nothing to release."""

    def _sample(self) -> None:
        m, x, res, std = self._meas, self._x, self._res, self._std
        m.tick = self.tick
        if abs(x[1]) > self._v_max:
            m.lock_f = False
        if abs(x[3]) > self._v_max:
            m.lock_c = False
        if m.lock_f:
            m.x_f = round((x[0] + (self._rng.gauss(0.0, std) if std else 0.0)) / res) * res
        if m.lock_c:
            m.x_c = round((x[2] + (self._rng.gauss(0.0, std) if std else 0.0)) / res) * res

    @property
    def fine_at_end_stop(self) -> bool:
        """The lens touches its +-stroke end stop."""
        return abs(self._x[0] - self._x[2]) >= self._stroke * (1 - 1e-9)

    @property
    def truth(self) -> Truth:
        """Ground truth at the current tick (the object is reused)."""
        t, x = self._truth, self._x
        t.tick, t.x_f, t.v_f, t.x_c, t.v_c = self.tick, x[0], x[1], x[2], x[3]
        t.F_f = self.params.fine.K_af_N_per_V * self._u_f
        t.F_c = self._F_c
        t.u_f, t.u_c = self._u_f, self._F_c / self._K_ac
        return t
