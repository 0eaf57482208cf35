"""The simulated rig: models/dsa.xml stepped by MuJoCo at 20 kHz (implements :class:`dsa_mj.rig.Rig`).

Per tick n -> n+1 (the timing contract of dsa_mj/rig.py):

1. the commands u_f, u_c (V) pass the 16-bit DACs (quantised, +-range) and the drivers' limits
   (fine amplifier +-u_max; coarse servo force +-F_max, in the MJCF);
2. the floor displacement x_g[n] drives the frame through its support spring and damper;
3. the bearing's breakaway force is set from the friction map at the carriage position;
4. MuJoCo advances ``substeps`` physics steps (one batched ``mj_step`` call);
5. the interferometers sample x_f and x_c (noise, 1.25 nm quantisation, lock check).

Measured positions are relative to the frame, where the interferometer heads sit (Sec. 2):
x_c = bearing_slip + bearing_presliding, x_f = x_c + fine. Ground truth for evaluation is in
``Plant.truth`` (never used by a controller).

The plant knows nothing about controllers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from dsa_mj.disturbance import FloorVibration, GaussianNoise
from dsa_mj.friction import FrictionMap
from dsa_mj.params import MODEL_PATH, RigParams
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
        m = self.model
        # _sample unpacks qpos/qvel in one call: it relies on this order of the five slides
        order = ("frame_x", "bearing_slip", "bearing_presliding", "fine", "lens_flex")
        if m.nq != len(order) or [int(m.joint(n).qposadr[0]) for n in order] != list(range(len(order))):
            raise PlantError(f"models/dsa.xml must hold exactly the slides {order}, in this order")
        self._i_frame, self._i_slip, self._i_ps, self._i_fine = range(4)  # qpos = qvel address
        self._a_fine = int(m.actuator("fine_coil").id)
        self._a_coarse = int(m.actuator("coarse_motor").id)
        self._substeps = self.rig.substeps
        self._mj_step = mujoco.mj_step
        self._K_af = self.rig.fine.K_af_N_per_V
        self._stroke_touch = self.rig.fine.stroke_m * (1 - 1e-6)
        self._friction_on = self.options.friction
        fr = self.rig.friction
        self._coulomb, self._static_excess = fr.coulomb_ratio, 1.0 - fr.coulomb_ratio
        self._inv_v_stribeck = 1.0 / fr.stribeck_velocity_m_per_s
        self._act_fine = int(m.actuator_actadr[self._a_fine])
        self._k_frame = float(m.jnt_stiffness[m.joint("frame_x").id])
        self._c_frame = float(m.dof_damping[self._i_frame])
        dac = self.rig.dac
        self._dac_lsb = dac.lsb_V if self.options.quantise else 0.0
        self._dac_max = dac.range_V
        s = self.rig.sensor
        self._res = s.resolution_m if self.options.quantise else 0.0
        self._v_max = s.v_max_m_per_s
        # views into MuJoCo's arrays, resolved once (no name look-ups per tick)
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
        self._breakaway = self.friction_map.breakaway_N
        floor_on = self.options.floor
        self._floor = FloorVibration(self.rig.floor, self.fs, rng_floor, BLOCK) if floor_on else None
        std = self.rig.sensor.noise_std_m if self.options.sensor_noise else 0.0
        self._noise_f = GaussianNoise(std, rng_noise, BLOCK)
        self._noise_c = GaussianNoise(std, rng_noise, BLOCK)
        self._refill()
        mujoco.mj_resetData(self.model, self.data)
        self._qpos[self._i_slip] = x_c0
        self._frictionloss[self._i_slip] = (
            self.friction_map.breakaway_N(x_c0) if self.options.friction else 0.0)
        mujoco.mj_forward(self.model, self.data)
        self.tick = 0
        self._x_floor = 0.0
        self._meas.lock_f = True
        self._meas.lock_c = True
        self._sample()
        return self._meas

    def _refill(self) -> None:
        """The next BLOCK ticks of floor force on the frame and of interferometer noise."""
        if self._floor is not None:
            x_g, v_g = self._floor.block()
            self._blk_x_floor = x_g.tolist()
            # the floor drives the frame through its support: k (x_g - x_fr) + c (v_g - v_fr)
            self._blk_force = (self._k_frame * x_g + self._c_frame * v_g).tolist()
        self._blk_noise_f = self._noise_f.block().tolist()
        self._blk_noise_c = self._noise_c.block().tolist()
        self._bi = 0

    def step(self, u_f: float, u_c: float) -> Measurement:
        """Apply u[n] = (u_f, u_c) V over one tick, return y[n+1] (the object is reused)."""
        lsb, vmax = self._dac_lsb, self._dac_max
        if lsb:
            u_f = round(u_f / lsb) * lsb
            u_c = round(u_c / lsb) * lsb
        # the DAC range; the MJCF ctrlrange adds the drivers' own limits
        ctrl = self._ctrl
        ctrl[self._a_fine] = vmax if u_f > vmax else (-vmax if u_f < -vmax else u_f)
        ctrl[self._a_coarse] = vmax if u_c > vmax else (-vmax if u_c < -vmax else u_c)
        i = self._bi  # tick n's slot in the current block
        if self._floor is not None:
            self._x_floor = self._blk_x_floor[i]
            self._qfrc_applied[self._i_frame] = self._blk_force[i]
        if self._friction_on:
            # static -> Coulomb (Sec. 3.4): F_s (r + (1 - r) exp(-(v/v_s)^2)) at the slip speed v
            w = self._v_slip * self._inv_v_stribeck
            self._frictionloss[self._i_slip] = self._breakaway(self._x_c) * (
                self._coulomb + self._static_excess * math.exp(-w * w))
        self._mj_step(self.model, self.data, self._substeps)  # positional: pybind11 keywords cost 0.5 us
        self.tick += 1
        i += 1
        if i == BLOCK:
            self._refill()
        else:
            self._bi = i
        self._sample()
        return self._meas

    def rehome(self) -> None:
        """Re-establish interferometer lock; counts restart from the true positions."""
        self._meas.lock_f = True
        self._meas.lock_c = True
        self._sample()

    def close(self) -> None:
        """Zero the outputs."""
        self._ctrl[:] = 0.0

    # -- sensors and truth ------------------------------------------------------------------
    def _sample(self) -> None:
        """Interferometers at the current tick (Sec. 2): noise, quantisation, lock (|v| <= v_max)."""
        meas, res = self._meas, self._res
        _, q_slip, q_ps, q_fine, _ = self._qpos.tolist()  # Python floats: cheap arithmetic below
        _, v_slip, v_ps, v_fine, _ = self._qvel.tolist()
        x_c = q_slip + q_ps
        x_f = x_c + q_fine
        v_c = v_slip + v_ps
        v_f = v_c + v_fine
        self._x_c, self._x_f, self._q_fine, self._v_slip = x_c, x_f, q_fine, v_slip
        meas.tick = self.tick
        if abs(v_f) > self._v_max:
            meas.lock_f = False
        if abs(v_c) > self._v_max:
            meas.lock_c = False
        i = self._bi
        if meas.lock_f:  # a head that lost lock keeps its last count
            y = x_f + self._blk_noise_f[i]
            meas.x_f = round(y / res) * res if res else y
        if meas.lock_c:
            y = x_c + self._blk_noise_c[i]
            meas.x_c = round(y / res) * res if res else y

    def true_positions(self) -> tuple[float, float]:
        """(x_f, x_c) true at the current tick, m: the cheap part of ``truth`` for the loop."""
        return self._x_f, self._x_c

    @property
    def truth(self) -> Truth:
        """Ground truth at the current tick (the object is reused)."""
        d, t = self.data, self._truth
        qpos, qvel = self._qpos, self._qvel
        t.tick = self.tick
        t.x_c, t.x_f = self._x_c, self._x_f
        t.v_c = float(qvel[self._i_slip] + qvel[self._i_ps])
        t.v_f = t.v_c + float(qvel[self._i_fine])
        t.F_f = self._K_af * float(d.act[self._act_fine])  # coil force now (lag state)
        t.F_c = float(d.actuator_force[self._a_coarse])
        t.d_c = float(d.qfrc_constraint[self._i_slip])
        t.x_frame = float(qpos[self._i_frame])
        t.x_floor = self._x_floor
        t.u_f = float(self._ctrl[self._a_fine])
        t.u_c = float(self._ctrl[self._a_coarse])
        return t

    @property
    def fine_at_end_stop(self) -> bool:
        """The lens touches its +-stroke end stop (Sec. 2)."""
        return abs(self._q_fine) >= self._stroke_touch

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
        self._qfrc_applied[self._i_slip] = force_N
        self._qfrc_applied[self._i_ps] = force_N
