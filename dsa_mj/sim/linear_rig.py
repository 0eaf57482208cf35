"""A light rig: the rigid two-mass model of (2)-(6) with Table 1's values, exactly discretised with
the command delay d of the timing contract (dsa_mj/rig.py).

:class:`LinearRig` implements :class:`dsa_mj.rig.Rig` without MuJoCo: the rig the emulator serves for
protocol tests and wallclock timing runs (``--plant linear``), and a quick stand-in for
:class:`dsa_mj.sim.plant.Plant` wherever the physics beyond the linear model (friction, frame mode,
floor vibration, DAC quantisation) does not matter. One tick is one compiled kernel,
:func:`linear_step` (numba, nogil), on the arrays :meth:`LinearRig.kernel_arrays` returns:
``LinearRig.step`` calls it, and so does the emulator's compiled wallclock loop (hw/target_loop.py),
so both are one model.

Exact ZOH with an input delay 0 <= d < Ts (u[n] applied at n Ts + d, u[n-1] held before it)::

    x[n+1] = Ad x[n] + B0 u[n] + B1 u[n-1]
    Ad = e^{A Ts},  B0 = int_0^{Ts-d} e^{A s} ds B,  B1 = e^{A (Ts-d)} int_0^{d} e^{A s} ds B

(:func:`delayed_zoh`); B0 + B1 is the undelayed ZOH's Bd, and d = 0 gives it exactly (B1 = 0).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.linalg import expm

from dsa_mj.kernels.cache import flush_if_stale
from dsa_mj.kernels.slots import Slots
from dsa_mj.params import RigParams
from dsa_mj.rig import Measurement, Truth


class LinearParam(Slots):
    """The light rig's scalar parameters (float64 array ``p``)."""

    K_AC = "coarse force constant, N/V"
    UF_MAX = "fine amplifier limit, V"
    UC_MAX = "coarse driver input limit, V"
    F_MAX = "coarse force limit, N"
    STROKE = "fine end stop, m (lens - carriage)"
    RES = "interferometer resolution, m"
    V_MAX = "interferometer lock limit, m/s"
    NOISE_STD = "interferometer noise, m (0: none)"


class LinearState(Slots):
    """The light rig's state (float64 array ``x``)."""

    X_F = "true x_f, m"
    V_F = "true v_f, m/s"
    X_C = "true x_c, m"
    V_C = "true v_c, m/s"
    U_F = "u_f of the last step (clipped), V: u[n-1] for the next one"
    F_C = "coarse force of the last step (clipped), N: u[n-1] for the next one"
    LOCK_F = "x_f interferometer locked (1.0 / 0.0)"
    LOCK_C = "x_c interferometer locked (1.0 / 0.0)"
    Y_F = "measured x_f, m (quantised; kept when lock is lost)"
    Y_C = "measured x_c, m"
    TICK = "tick n of the state"
    GAUSS = "the second normal deviate of the last Box-Muller pair (valid when HAS_GAUSS)"
    HAS_GAUSS = "GAUSS holds an unused deviate (1.0 / 0.0)"


# -- the sensor noise stream ----------------------------------------------------------------------
# xoshiro256** (Blackman & Vigna) seeded by splitmix64, Box-Muller normals: a few lines in the kernel.
# numpy's Generator is callable from numba too, but passing one to a kernel costs ~45 us of dispatch
# (its typing), 15 times the step itself: LinearRig.step must stay cheap.
_M64 = (1 << 64) - 1


#: the seed of trial k is seed + k * TRIAL_STRIDE (splitmix64's increment: trial 0 is the seed's stream)
TRIAL_STRIDE = 0x9E3779B97F4A7C15


def rng_state(seed: int) -> np.ndarray:
    """The noise stream's state (uint64[4]) for ``seed``: splitmix64 of it, four times."""
    out, z = np.zeros(4, dtype=np.uint64), seed & _M64
    for i in range(4):
        z = (z + 0x9E3779B97F4A7C15) & _M64
        v = z
        v = ((v ^ (v >> 30)) * 0xBF58476D1CE4E5B9) & _M64
        v = ((v ^ (v >> 27)) * 0x94D049BB133111EB) & _M64
        out[i] = v ^ (v >> 31)
    return out


@njit(nogil=True, cache=True)
def _rotl(v, k):
    return (v << np.uint64(k)) | (v >> np.uint64(64 - k))


@njit(nogil=True, cache=True)
def rng_next(s):
    """The next 64-bit output of xoshiro256** with state ``s`` (uint64[4])."""
    out = _rotl(s[1] * np.uint64(5), 7) * np.uint64(9)
    t = s[1] << np.uint64(17)
    s[2] ^= s[0]
    s[3] ^= s[1]
    s[1] ^= s[2]
    s[0] ^= s[3]
    s[2] ^= t
    s[3] = _rotl(s[3], 45)
    return out


@njit(nogil=True, cache=True)
def standard_normal(x, s):
    """One N(0, 1) deviate (Box-Muller on two uniforms of 53 bits; the pair's second one kept in x)."""
    if x[LinearState.HAS_GAUSS] != 0.0:
        x[LinearState.HAS_GAUSS] = 0.0
        return x[LinearState.GAUSS]
    u1 = ((rng_next(s) >> np.uint64(11)) + np.uint64(1)) * (1.0 / 9007199254740992.0)  # (0, 1]
    u2 = (rng_next(s) >> np.uint64(11)) * (1.0 / 9007199254740992.0)  # [0, 1)
    r = np.sqrt(-2.0 * np.log(u1))
    x[LinearState.GAUSS] = r * np.sin(2.0 * np.pi * u2)
    x[LinearState.HAS_GAUSS] = 1.0
    return r * np.cos(2.0 * np.pi * u2)


#: columns of the discrete model's matrix ``m`` (float64[4, 8]): Ad, then B0, then B1 (inputs u_f, F_c)
M_AD, M_B0, M_B1 = 0, 4, 6


def delayed_zoh(A: np.ndarray, B: np.ndarray, ts: float, d: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Ad, B0, B1) of x' = A x + B u sampled at ts with u[n] applied d after the sample, u[n-1] held
    before (exact ZOH with an input delay, module docstring); 0 <= d < ts. ValueError otherwise."""
    if not 0.0 <= d < ts:
        raise ValueError(f"the command delay d = {d!r} s must be in [0, Ts = {ts!r} s)")
    n, k = B.shape
    aug = np.zeros((n + k, n + k))
    aug[:n, :n], aug[:n, n:] = A, B

    def phi_gamma(t: float) -> tuple[np.ndarray, np.ndarray]:
        e = expm(t * aug)[:n, :]  # as scipy.signal.cont2discrete's "zoh"
        return e[:, :n], e[:, n:]

    Ad, Bd = phi_gamma(ts)
    if d == 0.0:
        return Ad, Bd, np.zeros_like(Bd)
    phi_rest, B0 = phi_gamma(ts - d)
    return Ad, B0, phi_rest @ phi_gamma(d)[1]


@njit(nogil=True, cache=True)
def linear_sample(p, x, rng):
    """The interferometers at the current state: lock lost above v_max, noise, quantisation."""
    if abs(x[LinearState.V_F]) > p[LinearParam.V_MAX]:
        x[LinearState.LOCK_F] = 0.0
    if abs(x[LinearState.V_C]) > p[LinearParam.V_MAX]:
        x[LinearState.LOCK_C] = 0.0
    std, res = p[LinearParam.NOISE_STD], p[LinearParam.RES]
    if x[LinearState.LOCK_F] != 0.0:
        y = x[LinearState.X_F] + (std * standard_normal(x, rng) if std != 0.0 else 0.0)
        x[LinearState.Y_F] = np.rint(y / res) * res + 0.0  # + 0.0: no -0.0
    if x[LinearState.LOCK_C] != 0.0:
        y = x[LinearState.X_C] + (std * standard_normal(x, rng) if std != 0.0 else 0.0)
        x[LinearState.Y_C] = np.rint(y / res) * res + 0.0


@njit(nogil=True, cache=True)
def linear_step(m, p, x, rng, u_f, u_c):
    """Apply u[n] = (u_f, u_c) (V) at n Ts + d, u[n-1] held before: the state to tick n+1, sampled."""
    uf_max, uc_max, f_max = p[LinearParam.UF_MAX], p[LinearParam.UC_MAX], p[LinearParam.F_MAX]
    u_f = min(max(u_f, -uf_max), uf_max)
    F_c = min(max(p[LinearParam.K_AC] * min(max(u_c, -uc_max), uc_max), -f_max), f_max)
    uf_prev, fc_prev = x[LinearState.U_F], x[LinearState.F_C]
    x0, x1, x2, x3 = x[LinearState.X_F], x[LinearState.V_F], x[LinearState.X_C], x[LinearState.V_C]
    new = np.empty(4)
    for i in range(4):
        new[i] = (m[i, 0] * x0 + m[i, 1] * x1 + m[i, 2] * x2 + m[i, 3] * x3
                  + m[i, M_B0] * u_f + m[i, M_B0 + 1] * F_c + m[i, M_B1] * uf_prev + m[i, M_B1 + 1] * fc_prev)
    stroke = p[LinearParam.STROKE]
    gap = new[0] - new[2]
    if abs(gap) > stroke:  # inelastic end stop
        new[0] = new[2] + (stroke if gap > 0 else -stroke)
        new[1] = new[3]
    x[LinearState.X_F], x[LinearState.V_F] = new[0], new[1]
    x[LinearState.X_C], x[LinearState.V_C] = new[2], new[3]
    x[LinearState.U_F], x[LinearState.F_C] = u_f, F_c
    x[LinearState.TICK] += 1.0
    linear_sample(p, x, rng)


@njit(nogil=True, cache=True)
def linear_rehome(p, x, rng):
    """Re-establish lock; the counts read the true positions again (if not too fast)."""
    x[LinearState.LOCK_F] = x[LinearState.LOCK_C] = 1.0
    linear_sample(p, x, rng)


@njit(nogil=True, cache=True)
def linear_at_end_stop(p, x):
    """The lens touches its +-stroke end stop."""
    return abs(x[LinearState.X_F] - x[LinearState.X_C]) >= p[LinearParam.STROKE] * (1 - 1e-9)


flush_if_stale([_rotl, rng_next, standard_normal, linear_sample, linear_step, linear_rehome,
                linear_at_end_stop],
               ("sim/linear_rig.py", "kernels/slots.py"), "linear_rig.sha256")


class LinearRig:
    """The rigid two-mass DSA of (2)-(6) with Table 1's values, exactly discretised (ZOH) at fs with
    the command delay d = ``RigParams.delay_s`` (module docstring).

    m_f x_f'' = K_af u_f - k (x_f - x_c) - c (x_f' - x_c')                       (2), (4), (6)
    m_c x_c'' = F_c + k (x_f - x_c) + c (x_f' - x_c') - K_af u_f                 (3), the fine's reaction
    F_c = clip(K_ac u_c, +-F_max)                                                (1)

    No friction, frame mode, floor vibration or DAC quantisation; the fine end stop is inelastic.
    Sensors as on the rig: noise (the kernel's xoshiro256** stream of ``seed`` and ``trial``), 1.25 nm
    quantisation, lock lost above v_max. Units: m, V, s. Implements :class:`dsa_mj.rig.Rig`.
    """

    def __init__(self, params: RigParams | None = None, seed: int = 0, *, noise: bool = True, trial: int = 0):
        self.params = params or RigParams.default()
        self.seed = seed
        self.trial = trial  #: the noise stream's trial (as dsa_mj.sim.plant.Plant: may be set between runs)
        self.fs = self.params.fs_hz
        f, co, s = self.params.fine, self.params.coarse, self.params.sensor
        m_f, m_c, k, c, K_af = f.m_f_kg, co.m_c_kg, f.k_N_per_m, f.c_N_s_per_m, f.K_af_N_per_V
        A = np.array([[0.0, 1.0, 0.0, 0.0],
                      [-k / m_f, -c / m_f, k / m_f, c / m_f],
                      [0.0, 0.0, 0.0, 1.0],
                      [k / m_c, c / m_c, -k / m_c, -c / m_c]])
        # inputs u_f (V), F_c (N)
        B = np.array([[0.0, 0.0], [K_af / m_f, 0.0], [0.0, 0.0], [-K_af / m_c, 1.0 / m_c]])
        Ad, B0, B1 = delayed_zoh(A, B, self.params.ts_s, self.params.delay_s)
        self._m = np.ascontiguousarray(np.hstack((Ad, B0, B1)))
        self._p = np.zeros(len(LinearParam))
        self._p[LinearParam.K_AC] = co.K_ac_N_per_V
        self._p[LinearParam.UF_MAX], self._p[LinearParam.UC_MAX] = f.u_max_V, co.u_max_V
        self._p[LinearParam.F_MAX], self._p[LinearParam.STROKE] = co.F_max_N, f.stroke_m
        self._p[LinearParam.RES], self._p[LinearParam.V_MAX] = s.resolution_m, s.v_max_m_per_s
        self._p[LinearParam.NOISE_STD] = s.noise_std_m if noise else 0.0
        self._K_ac, self._K_af = co.K_ac_N_per_V, K_af
        self._x = np.zeros(len(LinearState))
        self._rng = rng_state(seed)
        self._meas = Measurement()
        self._truth = Truth()
        self.reset()

    @property
    def discrete_model(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Ad, B0, B1) of the model (copies; inputs u_f in V, F_c in N)."""
        m = self._m
        return m[:, M_AD:M_B0].copy(), m[:, M_B0:M_B1].copy(), m[:, M_B1:].copy()

    def kernel_arrays(self) -> tuple:
        """(m, p, x, rng) (rng: the noise stream's uint64[4] state): what :func:`linear_step`,
        :func:`linear_rehome` and :func:`linear_at_end_stop`
        run on (after them: u_f, u_c). The rig reads its state from them: a kernel may step it."""
        return self._m, self._p, self._x, self._rng

    def reset(self, x_c0: float = 0.0) -> Measurement:
        """At rest, carriage at x_c0 (m), lens centred, tick 0, u[-1] = 0, noise stream restarted; y[0]."""
        x = self._x
        x[:] = 0.0
        x[LinearState.X_F] = x[LinearState.X_C] = x_c0
        x[LinearState.LOCK_F] = x[LinearState.LOCK_C] = 1.0
        self._rng[:] = rng_state(self.seed + self.trial * TRIAL_STRIDE)  # in place: a kernel may hold it
        linear_sample(self._p, x, self._rng)
        return self.measurement()

    def step(self, u_f: float, u_c: float) -> Measurement:
        """Apply u[n] (V) at n Ts + d; return y[n+1] (the object is reused)."""
        linear_step(self._m, self._p, self._x, self._rng, u_f, u_c)
        return self.measurement()

    def measurement(self) -> Measurement:
        """y at the current tick, from the state (the object is reused)."""
        m, x = self._meas, self._x
        m.tick = self.tick
        m.x_f, m.x_c = x.item(LinearState.Y_F), x.item(LinearState.Y_C)
        m.lock_f, m.lock_c = x.item(LinearState.LOCK_F) != 0.0, x.item(LinearState.LOCK_C) != 0.0
        return m

    @property
    def tick(self) -> int:
        return int(self._x.item(LinearState.TICK))

    def rehome(self) -> None:
        """Re-establish lock; the counts read the true positions again."""
        linear_rehome(self._p, self._x, self._rng)
        self.measurement()

    def close(self) -> None:
        """Nothing to release."""

    @property
    def fine_at_end_stop(self) -> bool:
        """The lens touches its +-stroke end stop."""
        return bool(linear_at_end_stop(self._p, self._x))

    @property
    def truth(self) -> Truth:
        """Ground truth at the current tick (the object is reused)."""
        t, x = self._truth, self._x
        t.tick = self.tick
        t.x_f, t.v_f = x.item(LinearState.X_F), x.item(LinearState.V_F)
        t.x_c, t.v_c = x.item(LinearState.X_C), x.item(LinearState.V_C)
        u_f, F_c = x.item(LinearState.U_F), x.item(LinearState.F_C)
        t.F_f, t.F_c = self._K_af * u_f, F_c
        t.u_f, t.u_c = u_f, F_c / self._K_ac
        return t
