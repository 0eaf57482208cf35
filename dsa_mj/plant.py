"""The simulated rig: models/dsa.xml stepped by MuJoCo at 20 kHz (implements :class:`dsa_mj.rig.Rig`).

Per tick n -> n+1 (the timing contract of dsa_mj/rig.py):

1. the commands u_f, u_c (V) pass the 16-bit DACs (quantised, +-range) and the drivers' limits
   (fine amplifier +-u_max; coarse servo force +-F_max, in the MJCF);
2. the floor displacement x_g[n] drives the frame through its support spring and damper (and a
   configured ``[disturbance]`` replays its recorded force on the lens, dsa_mj/replay.py);
3. the bearing's breakaway force is set from the friction map at the carriage position;
4. MuJoCo advances ``substeps`` physics steps (one batched ``mj_step`` call);
5. the interferometers sample x_f and x_c (noise, 1.25 nm quantisation, lock check).

Measured positions are relative to the frame, where the interferometer heads sit (Sec. 2):
x_c = bearing_slip + bearing_presliding, x_f = x_c + fine. Ground truth for evaluation is in
``Plant.truth`` (never used by a controller).

Steps 1-5 are one compiled kernel, :func:`plant_step` (numba, MuJoCo's C ``mj_step`` called
directly): ``Plant.step`` calls it for the per-tick loop, and dsa_mj/fastloop.py calls it inline.
Its parameters and state live in float arrays (slots below), the Plant's attributes read them.

The plant knows nothing about controllers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from numba import njit

from dsa_mj import mjc
from dsa_mj.disturbance import FloorVibration, GaussianNoise
from dsa_mj.friction import FrictionMap
from dsa_mj.params import MODEL_PATH, RigParams
from dsa_mj.replay import load_lens_force
from dsa_mj.rig import Measurement, Truth


@dataclass(frozen=True)
class PlantOptions:
    """Switches for tests and identification; the defaults are the full rig.

    floor: floor vibration on; friction: bearing friction on; sensor_noise: interferometer noise
    on; quantise: 1.25 nm interferometer and DAC quantisation on.
    """

    floor: bool = True
    friction: bool = True
    sensor_noise: bool = True
    quantise: bool = True


BLOCK = 20000  #: ticks of floor vibration and sensor noise generated at a time (1 s at 20 kHz)

# qpos / qvel addresses of the five slides (Plant.__init__ checks models/dsa.xml against them)
SLIDES = ("frame_x", "bearing_slip", "bearing_presliding", "fine", "lens_flex")
Q_FRAME, Q_SLIP, Q_PS, Q_FINE = range(4)
# integer parameters of the kernel
(I_MODEL, I_DATA, I_SUBSTEPS, I_FLOOR, I_FRICTION, I_A_FINE, I_A_COARSE, I_LENS_FORCE, N_IPARAM) = range(9)
# float parameters: DAC LSB (0: no quantisation) and range, V; friction: Coulomb ratio, 1 - ratio,
# 1 / Stribeck velocity (s/m), the map's first knot (m) and spacing (m); interferometer resolution
# (0: none), m, and lock speed, m/s; cogging amplitude (N) and 2 pi / pitch (1/m)
(P_DAC_LSB, P_DAC_MAX, P_COULOMB, P_STATIC_EXCESS, P_INV_V_STRIBECK, P_KNOT_X0, P_KNOT_DX, P_RES,
 P_V_MAX, P_COGGING_N, P_COGGING_WAVENUMBER, N_PARAM) = range(12)
# state: the tick's slot in the current block; x_floor (m); true x_c, x_f, fine deflection (m), slip
# speed (m/s) at the last sample; lock flags (1/0); the measured x_f, x_c (m); the push force (N)
(S_BLOCK_INDEX, S_X_FLOOR, S_X_C, S_X_F, S_Q_FINE, S_V_SLIP, S_LOCK_F, S_LOCK_C, S_Y_F, S_Y_C,
 S_PUSH, N_STATE) = range(12)
# rows of the per-block arrays: floor displacement (m), floor force on the frame (N), noise (m),
# the replayed force on the lens (N)
B_X_FLOOR, B_FORCE, B_NOISE_F, B_NOISE_C, B_LENS_FORCE = range(5)


@njit(cache=True)
def breakaway(fp, knots, x_c):
    """F_s(x_c) of the friction map (N): linear between knots, end values beyond the rail."""
    t = (x_c - fp[P_KNOT_X0]) / fp[P_KNOT_DX]
    last = knots.size - 1
    if t <= 0.0:
        return knots[0]
    i = int(t)
    if i >= last:
        return knots[last]
    w = t - i
    return knots[i] * (1.0 - w) + knots[i + 1] * w


@njit(cache=True)
def sample(fp, st, blk, qpos, qvel):
    """Step 5: the interferometers at the current state (Sec. 2): noise, quantisation, lock."""
    x_c = qpos[Q_SLIP] + qpos[Q_PS]
    x_f = x_c + qpos[Q_FINE]
    v_c = qvel[Q_SLIP] + qvel[Q_PS]
    v_f = v_c + qvel[Q_FINE]
    st[S_X_C], st[S_X_F], st[S_Q_FINE], st[S_V_SLIP] = x_c, x_f, qpos[Q_FINE], qvel[Q_SLIP]
    v_max, res = fp[P_V_MAX], fp[P_RES]
    if abs(v_f) > v_max:
        st[S_LOCK_F] = 0.0
    if abs(v_c) > v_max:
        st[S_LOCK_C] = 0.0
    i = int(st[S_BLOCK_INDEX])
    if st[S_LOCK_F] != 0.0:  # a head that lost lock keeps its last count
        y = x_f + blk[B_NOISE_F, i]
        st[S_Y_F] = np.rint(y / res) * res + 0.0 if res != 0.0 else y  # + 0.0: no -0.0
    if st[S_LOCK_C] != 0.0:
        y = x_c + blk[B_NOISE_C, i]
        st[S_Y_C] = np.rint(y / res) * res + 0.0 if res != 0.0 else y


@njit(cache=True)
def plant_step(ip, fp, st, blk, knots, qpos, qvel, ctrl, qfrc_applied, frictionloss, u_f, u_c):
    """Steps 1-4 of one tick (u_f, u_c in V), then 5 unless the block is used up.

    Returns True when the per-block arrays are used up: the caller refills them (next BLOCK
    ticks, slot 0) and then calls :func:`sample`.
    """
    lsb, vmax = fp[P_DAC_LSB], fp[P_DAC_MAX]
    if lsb != 0.0:  # 1. the 16-bit DACs (round half to even, as Python's round; + 0.0: no -0.0)
        u_f = np.rint(u_f / lsb) * lsb + 0.0
        u_c = np.rint(u_c / lsb) * lsb + 0.0
    # the DAC range; the MJCF ctrlrange adds the drivers' own limits
    ctrl[ip[I_A_FINE]] = vmax if u_f > vmax else (-vmax if u_f < -vmax else u_f)
    ctrl[ip[I_A_COARSE]] = vmax if u_c > vmax else (-vmax if u_c < -vmax else u_c)
    i = int(st[S_BLOCK_INDEX])  # tick n's slot in the current block
    if ip[I_FLOOR]:  # 2. the floor drives the frame through its support
        st[S_X_FLOOR] = blk[B_X_FLOOR, i]
        qfrc_applied[Q_FRAME] = blk[B_FORCE, i]
    if ip[I_LENS_FORCE]:  # a replayed disturbance force on the lens (between lens and carriage)
        qfrc_applied[Q_FINE] = blk[B_LENS_FORCE, i]
    if ip[I_FRICTION]:
        # 3. static -> Coulomb (Sec. 3.4): F_s (r + (1 - r) exp(-(v/v_s)^2)) at the slip speed v
        w = st[S_V_SLIP] * fp[P_INV_V_STRIBECK]
        frictionloss[Q_SLIP] = breakaway(fp, knots, st[S_X_C]) * (
            fp[P_COULOMB] + fp[P_STATIC_EXCESS] * np.exp(-w * w))
    if fp[P_COGGING_N] != 0.0:
        # the motor's cogging between forcer and magnet track: a force on x_c reacting on the frame
        f = st[S_PUSH] + fp[P_COGGING_N] * np.sin(fp[P_COGGING_WAVENUMBER] * st[S_X_C])
        qfrc_applied[Q_SLIP] = f
        qfrc_applied[Q_PS] = f
    for _ in range(ip[I_SUBSTEPS]):  # 4. MuJoCo
        mjc.mj_step(ip[I_MODEL], ip[I_DATA])
    i += 1
    st[S_BLOCK_INDEX] = i
    if i == blk.shape[1]:
        return True
    sample(fp, st, blk, qpos, qvel)  # 5.
    return False


class PlantError(RuntimeError):
    """The simulation reached a state it cannot continue from (MuJoCo warning, instability)."""


def build_model(rig: RigParams, path: Path = MODEL_PATH) -> mujoco.MjModel:
    """Compile the MJCF and write ``rig`` into it (so TOML overrides reach the physics)."""
    m = mujoco.MjModel.from_xml_path(str(path))
    m.opt.timestep = rig.timestep_s
    f, c, fr = rig.fine, rig.coarse, rig.frame
    for body, mass in (("frame", fr.m_kg), ("bristle", c.m_bristle_kg), ("carriage", c.m_carriage_kg),
                       ("lens", f.m_lens_kg), ("appendage", f.m_appendage_kg)):
        m.body_mass[m.body(body).id] = mass
    for joint, k, damping in (("frame_x", fr.k_N_per_m, fr.c_N_s_per_m),
                              ("bearing_presliding", c.k_presliding_N_per_m, c.c_presliding_N_s_per_m),
                              ("fine", f.k_N_per_m, f.c_N_s_per_m),
                              ("lens_flex", f.k_flex_N_per_m, f.c_flex_N_s_per_m)):
        j = m.joint(joint)
        m.jnt_stiffness[j.id] = k
        m.dof_damping[j.dofadr[0]] = damping
    m.jnt_range[m.joint("fine").id] = (-f.stroke_m, f.stroke_m)
    fine, coarse = m.actuator("fine_coil").id, m.actuator("coarse_motor").id
    m.actuator_gainprm[fine, 0] = f.K_af_N_per_V
    m.actuator_dynprm[fine, 0] = f.tau_coil_s
    m.actuator_ctrlrange[fine] = (-f.u_max_V, f.u_max_V)
    m.actuator_gainprm[coarse, 0] = c.K_ac_N_per_V
    m.actuator_forcerange[coarse] = (-c.F_max_N, c.F_max_N)
    m.actuator_ctrlrange[coarse] = (-c.u_max_V, c.u_max_V)
    return m


class Plant:
    """The MuJoCo DSA rig at fs = 20 kHz. Units: m, m/s, V, N, s.

    ``Plant(rig, seed)``: ``rig`` defaults to models/dsa.xml; ``seed`` fixes the friction map, the
    floor vibration and the sensor noise (three independent streams).
    """

    def __init__(self, rig: RigParams | None = None, seed: int = 0, options: PlantOptions | None = None):
        self.rig = rig or RigParams.default()
        self.seed = seed
        self.options = options or PlantOptions()
        self.fs = self.rig.fs_hz
        self.ts = self.rig.ts_s
        self.model = build_model(self.rig)
        self.data = mujoco.MjData(self.model)
        mjc.disable_profiler_clock()  # MjData() installed it; the rig reads no timer durations
        m = self.model
        if m.nq != len(SLIDES) or [int(m.joint(n).qposadr[0]) for n in SLIDES] != list(range(len(SLIDES))):
            raise PlantError(f"models/dsa.xml must hold exactly the slides {SLIDES}, in this order")
        self._i_frame, self._i_slip, self._i_ps, self._i_fine = Q_FRAME, Q_SLIP, Q_PS, Q_FINE
        self._a_fine = int(m.actuator("fine_coil").id)
        self._a_coarse = int(m.actuator("coarse_motor").id)
        self._K_af = self.rig.fine.K_af_N_per_V
        self._stroke_touch = self.rig.fine.stroke_m * (1 - 1e-6)
        self._act_fine = int(m.actuator_actadr[self._a_fine])
        self._k_frame = float(m.jnt_stiffness[m.joint("frame_x").id])
        self._c_frame = float(m.dof_damping[self._i_frame])
        # the kernel's parameters, resolved once (no name look-ups per tick)
        ip = np.zeros(N_IPARAM, dtype=np.int64)
        ip[I_MODEL], ip[I_DATA] = m._address, self.data._address
        ip[I_SUBSTEPS] = self.rig.substeps
        ip[I_FLOOR], ip[I_FRICTION] = self.options.floor, self.options.friction
        ip[I_A_FINE], ip[I_A_COARSE] = self._a_fine, self._a_coarse
        self._lens_force = load_lens_force(self.rig.disturbance, self.fs)  # None: no replay
        ip[I_LENS_FORCE] = self._lens_force is not None
        self._lens_force_at = 0  # the tick the next block of the replay starts at
        fp = np.zeros(N_PARAM)
        fr = self.rig.friction
        fp[P_COULOMB], fp[P_STATIC_EXCESS] = fr.coulomb_ratio, 1.0 - fr.coulomb_ratio
        fp[P_INV_V_STRIBECK] = 1.0 / fr.stribeck_velocity_m_per_s
        fp[P_DAC_LSB] = self.rig.dac.lsb_V if self.options.quantise else 0.0
        fp[P_DAC_MAX] = self.rig.dac.range_V
        fp[P_RES] = self.rig.sensor.resolution_m if self.options.quantise else 0.0
        fp[P_V_MAX] = self.rig.sensor.v_max_m_per_s
        fp[P_COGGING_N] = self.rig.coarse.cogging_N
        fp[P_COGGING_WAVENUMBER] = 2 * math.pi / self.rig.coarse.cogging_pitch_m
        self._ip, self._fp = ip, fp
        self._st = np.zeros(N_STATE)
        self._blk = np.zeros((5, BLOCK))
        # views into MuJoCo's arrays (the kernel writes through them)
        self._qpos, self._qvel, self._ctrl = self.data.qpos, self.data.qvel, self.data.ctrl
        self._qfrc_applied = self.data.qfrc_applied
        self._frictionloss = m.dof_frictionloss
        self._meas = Measurement()
        self._truth = Truth()
        self.tick = 0
        self.reset()

    # -- Rig interface ---------------------------------------------------------------------
    def reset(self, x_c0: float = 0.0) -> Measurement:
        """At rest, carriage at x_c0 (m), lens centred, tick 0; new seeded processes; y[0]."""
        ss = np.random.SeedSequence(self.seed)
        rng_friction, rng_floor, rng_noise = (np.random.default_rng(s) for s in ss.spawn(3))
        self.friction_map = FrictionMap(self.rig.friction, rng_friction)
        self._knots = np.ascontiguousarray(self.friction_map.F_knots, dtype=float)
        self._fp[P_KNOT_X0] = self.friction_map.x_knots[0]
        self._fp[P_KNOT_DX] = self.friction_map.dx
        floor_on = self.options.floor
        self._floor = FloorVibration(self.rig.floor, self.fs, rng_floor, BLOCK) if floor_on else None
        std = self.rig.sensor.noise_std_m if self.options.sensor_noise else 0.0
        self._noise_f = GaussianNoise(std, rng_noise, BLOCK)
        self._noise_c = GaussianNoise(std, rng_noise, BLOCK)
        self._st[:] = 0.0
        self._lens_force_at = 0
        self._refill()
        mujoco.mj_resetData(self.model, self.data)
        self._qpos[self._i_slip] = x_c0
        self._frictionloss[self._i_slip] = (
            self.friction_map.breakaway_N(x_c0) if self.options.friction else 0.0)
        mujoco.mj_forward(self.model, self.data)
        self.tick = 0
        self.rehome()
        return self._meas

    def _refill(self) -> None:
        """The next BLOCK ticks of floor force on the frame and of interferometer noise."""
        blk = self._blk
        if self._floor is not None:
            x_g, v_g = self._floor.block()
            blk[B_X_FLOOR] = x_g
            # the floor drives the frame through its support: k (x_g - x_fr) + c (v_g - v_fr)
            blk[B_FORCE] = self._k_frame * x_g + self._c_frame * v_g
        blk[B_NOISE_F] = self._noise_f.block()
        blk[B_NOISE_C] = self._noise_c.block()
        if self._lens_force is not None:  # the replay from tick _lens_force_at on, 0 N after its end
            part = self._lens_force[self._lens_force_at:self._lens_force_at + BLOCK]
            blk[B_LENS_FORCE, :part.size] = part
            blk[B_LENS_FORCE, part.size:] = 0.0
            self._lens_force_at += BLOCK
        self._st[S_BLOCK_INDEX] = 0.0

    def step(self, u_f: float, u_c: float) -> Measurement:
        """Apply u[n] = (u_f, u_c) V over one tick, return y[n+1] (the object is reused).

        Raises ValueError for a non-finite command (a DAC has no code for it).
        """
        if not (math.isfinite(u_f) and math.isfinite(u_c)):
            raise ValueError(f"plant command at tick {self.tick} is not finite: u_f={u_f!r}, u_c={u_c!r}")
        self.ensure_sampled()
        if plant_step(self._ip, self._fp, self._st, self._blk, self._knots, self._qpos, self._qvel,
                      self._ctrl, self._qfrc_applied, self._frictionloss, u_f, u_c):
            self._refill()
            sample(self._fp, self._st, self._blk, self._qpos, self._qvel)
        self.tick += 1
        return self.measurement()

    def measurement(self) -> Measurement:
        """y at the current tick: the kernel's last sample in the Measurement object (reused)."""
        meas, st = self._meas, self._st
        meas.tick = self.tick
        meas.x_f, meas.x_c = st.item(S_Y_F), st.item(S_Y_C)
        meas.lock_f, meas.lock_c = st.item(S_LOCK_F) != 0.0, st.item(S_LOCK_C) != 0.0
        return meas

    def rehome(self) -> None:
        """Re-establish interferometer lock; counts restart from the true positions."""
        self._st[S_LOCK_F] = self._st[S_LOCK_C] = 1.0
        sample(self._fp, self._st, self._blk, self._qpos, self._qvel)
        self.measurement()

    def close(self) -> None:
        """Zero the outputs."""
        self._ctrl[:] = 0.0

    # -- kernel access (dsa_mj/fastloop.py) --------------------------------------------------
    def kernel_args(self) -> tuple:
        """The arrays :func:`plant_step` runs on, in its argument order (after them: u_f, u_c)."""
        return (self._ip, self._fp, self._st, self._blk, self._knots, self._qpos, self._qvel, self._ctrl,
                self._qfrc_applied, self._frictionloss)

    def refill_and_sample(self) -> None:
        """What the caller of :func:`plant_step` does when it returns True."""
        self._refill()
        sample(self._fp, self._st, self._blk, self._qpos, self._qvel)

    def ensure_sampled(self) -> None:
        """Finish a refill that an interrupt (Ctrl-C) cut short, before the kernel indexes the block."""
        if self._st[S_BLOCK_INDEX] >= self._blk.shape[1]:
            self.refill_and_sample()

    # -- sensors and truth ------------------------------------------------------------------
    def true_positions(self) -> tuple[float, float]:
        """(x_f, x_c) true at the current tick, m: the cheap part of ``truth`` for the loop."""
        return self._st.item(S_X_F), self._st.item(S_X_C)

    @property
    def truth(self) -> Truth:
        """Ground truth at the current tick (the object is reused)."""
        d, t, st = self.data, self._truth, self._st
        qpos, qvel = self._qpos, self._qvel
        t.tick = self.tick
        t.x_c, t.x_f = st.item(S_X_C), st.item(S_X_F)
        t.v_c = float(qvel[self._i_slip] + qvel[self._i_ps])
        t.v_f = t.v_c + float(qvel[self._i_fine])
        t.F_f = self._K_af * float(d.act[self._act_fine])  # coil force now (lag state)
        t.F_c = float(d.actuator_force[self._a_coarse])
        t.d_c = float(d.qfrc_constraint[self._i_slip])
        t.x_frame = float(qpos[self._i_frame])
        t.x_floor = st.item(S_X_FLOOR)
        t.u_f = float(self._ctrl[self._a_fine])
        t.u_c = float(self._ctrl[self._a_coarse])
        return t

    @classmethod
    def is_original(cls) -> bool:
        """The methods the compiled loop bypasses are the ones defined here (none monkeypatched)."""
        return all(getattr(cls, name) is original for name, original in _ORIGINAL_METHODS.items())

    @property
    def fine_at_end_stop(self) -> bool:
        """The lens touches its +-stroke end stop (Sec. 2)."""
        return abs(self._st.item(S_Q_FINE)) >= self._stroke_touch

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far (name -> count); empty when all is well."""
        out = {}
        for i, w in enumerate(self.data.warning):
            if w.number:
                out[mujoco.mjtWarning(i).name] = int(w.number)
        return out

    def check_healthy(self) -> None:
        """Raise PlantError on a MuJoCo warning or a non-finite state."""
        warn = self.warnings()
        if warn:
            raise PlantError(f"MuJoCo warnings at tick {self.tick}: {warn}")
        if not np.all(np.isfinite(self._qpos)) or not np.all(np.isfinite(self._qvel)):
            raise PlantError(f"non-finite state at tick {self.tick}")

    def push(self, force_N: float) -> None:
        """An external force on the carriage (the paper's push test with the motor off), N.

        Held until changed. It is the generalised force on both bearing dofs (the tendon x_c): the
        dofs are relative coordinates, so it pushes the carriage and reacts on the frame, like the
        motor, but bypasses the motor's gain and limit.
        """
        self._st[S_PUSH] = force_N  # the kernel adds the cogging force to it, when there is one
        self._qfrc_applied[self._i_slip] = force_N
        self._qfrc_applied[self._i_ps] = force_N


#: what the compiled loop (dsa_mj/fastloop.py) does in place of these methods (it reads the state)
_ORIGINAL_METHODS = {name: vars(Plant)[name] for name in ("step", "true_positions", "fine_at_end_stop")}
