"""The simulated rig: models/dsa.xml stepped by MuJoCo at 20 kHz (implements :class:`dsa_mj.rig.Rig`).

Per tick n -> n+1 (the timing contract, dsa_mj/rig.py):

1. the commands u_f, u_c (V) pass the 16-bit DACs (quantised, +-range) and the drivers' limits
   (fine amplifier +-u_max; coarse servo force +-F_max, in the MJCF);
2. the floor displacement x_g[n] drives the frame through its support spring and damper (and a
   configured ``[disturbance]`` replays its recorded force on the lens, dsa_mj/sim/replay.py);
3. the bearing's breakaway force is set from the friction map at the carriage position;
4. MuJoCo advances ``substeps`` physics steps: the first ``delay_substeps`` of them (the command
   delay d = ``RigParams.delay_s``) with the DAC still holding u[n-1], the rest with u[n] (the DAC
   code of step 1 is written to ``mjData.ctrl`` at n Ts + d);
5. the interferometers sample x_f and x_c (noise, 1.25 nm quantisation, lock check).

"Over tick n" therefore means [n Ts, (n+1) Ts) with the DAC switching from u[n-1] to u[n] at
n Ts + d. Everything the plant reports about a tick is still one value: ``Truth.u_f, u_c`` are the
DAC outputs at the end of the tick, i.e. u[n] as quantised and limited (applied over
[n Ts + d, (n+1) Ts + d)); the coil lag (the actuator's activation) integrates whatever the DAC
holds, substep by substep. With ``delay_ticks = 0`` the plant is exactly the d = 0 plant.

Measured positions are relative to the frame, where the interferometer heads sit (Sec. 2):
x_c = bearing_slip + bearing_presliding, x_f = x_c + fine. Ground truth for evaluation is in
``Plant.truth`` (never used by a controller).

Steps 1-5 are one compiled kernel, :func:`plant_step` (numba, MuJoCo's C ``mj_step`` called
directly): ``Plant.step`` calls it for the per-tick loop, and the compiled loop
(dsa_mj/loop/compiled.py) calls it inline. Its parameters and state live in float arrays whose
slots are the layouts below (:mod:`dsa_mj.kernels.slots`); the Plant's attributes read them.

Compiled-loop contract: :meth:`Plant.kernel_arrays` declares that the compiled loop may run this
plant's kernel in place of the methods in :data:`Plant.COMPILED_LOOP_BYPASSES`. A subclass that
changes any of them (say, adds a disturbance in ``step``) must declare what the compiled loop may
do: define ``kernel_arrays`` returning None (it then runs on the Python engine), or returning
``super().kernel_arrays()`` if the compiled loop may ignore the change. Defining such a subclass
without that declaration raises TypeError. Replacing one of those methods on an instance or on the
class at run time is not seen by the compiled loop: run ``engine="python"`` then.

The plant knows nothing about controllers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from numba import njit

from dsa_mj.kernels.cache import flush_if_stale
from dsa_mj.kernels.slots import Slots
from dsa_mj.params import MODEL_PATH, RigParams
from dsa_mj.rig import Measurement, Truth
from dsa_mj.sim import mjc
from dsa_mj.sim.disturbance import FloorVibration, GaussianNoise
from dsa_mj.sim.friction import FrictionMap
from dsa_mj.sim.replay import load_lens_force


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


class PlantDof(Slots):
    """qpos / qvel addresses of the five slides (Plant.__init__ checks models/dsa.xml against them)."""

    FRAME_X = "the machine frame on its floor support, m"
    BEARING_SLIP = "the bearing's rolling (slip) motion, the friction dof, m"
    BEARING_PRESLIDING = "the bearing's elastic pre-sliding contact, m"
    FINE = "the lens on its wire suspension relative to the carriage (+-stroke end stop), m"
    LENS_FLEX = "the lens's second mode (~6 kHz), m"


SLIDES = tuple(d.name.lower() for d in PlantDof)  #: the MJCF joint names, in qpos order


class PlantIntParam(Slots):
    """``ip``: the kernel's integer parameters."""

    MODEL = "address of the mjModel"
    DATA = "address of the mjData"
    SUBSTEPS = "mj_step calls per tick"
    FLOOR_ON = "floor vibration on (1) or off (0)"
    FRICTION_ON = "bearing friction on (1) or off (0)"
    ACT_FINE = "actuator index of the fine coil"
    ACT_COARSE = "actuator index of the coarse motor"
    LENS_FORCE_ON = "a replayed force on the lens ([disturbance], dsa_mj/sim/replay.py) on (1) or off (0)"
    DELAY_SUBSTEPS = "physics steps of each tick that still apply u[n-1] (the command delay d)"


class PlantParam(Slots):
    """``fp``: the kernel's float parameters."""

    DAC_LSB = "DAC step, V (0: no quantisation)"
    DAC_MAX = "DAC range, +-V"
    FRICTION_COULOMB = "Coulomb / static friction ratio r"
    FRICTION_STATIC_EXCESS = "1 - r"
    FRICTION_INV_V_STRIBECK = "1 / Stribeck velocity, s/m"
    MAP_X0 = "the friction map's first knot, m"
    MAP_DX = "the friction map's knot spacing, m"
    SENSOR_RES = "interferometer resolution, m (0: no quantisation)"
    SENSOR_V_MAX = "interferometer lock speed, m/s"
    COGGING_N = "motor cogging amplitude, N"
    COGGING_WAVENUMBER = "2 pi / cogging pitch, 1/m"


class PlantState(Slots):
    """``st``: the kernel's state (true values at the last sample, then the sensors' outputs)."""

    BLOCK_INDEX = "the tick's slot in the current per-block arrays"
    X_FLOOR = "floor displacement x_g, m"
    X_C = "true x_c, m"
    X_F = "true x_f, m"
    Q_FINE = "true fine deflection x_f - x_c, m"
    V_SLIP = "bearing slip speed, m/s"
    LOCK_F = "x_f interferometer locked (1) or not (0)"
    LOCK_C = "x_c interferometer locked (1) or not (0)"
    Y_F = "measured x_f, m"
    Y_C = "measured x_c, m"
    PUSH_N = "external push force on the carriage, N"


class PlantBlockRow(Slots):
    """``blk``: rows of the per-block arrays (BLOCK ticks each)."""

    FLOOR_X = "floor displacement, m"
    FLOOR_FORCE = "floor force on the frame through its support, N"
    NOISE_F = "x_f interferometer noise, m"
    NOISE_C = "x_c interferometer noise, m"
    LENS_FORCE = "the replayed force on the lens, N (0 without a [disturbance])"


# the slots interpreted code reads every tick, as plain ints (see dsa_mj.kernels.slots)
_BLOCK_INDEX, _X_FLOOR, _X_C, _X_F, _Q_FINE, _LOCK_F, _LOCK_C, _Y_F, _Y_C = (int(s) for s in (
    PlantState.BLOCK_INDEX, PlantState.X_FLOOR, PlantState.X_C, PlantState.X_F, PlantState.Q_FINE,
    PlantState.LOCK_F, PlantState.LOCK_C, PlantState.Y_F, PlantState.Y_C))


@njit(cache=True)
def breakaway(fp, knots, x_c):
    """F_s(x_c) of the friction map (N): linear between knots, end values beyond the rail."""
    t = (x_c - fp[PlantParam.MAP_X0]) / fp[PlantParam.MAP_DX]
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
    x_c = qpos[PlantDof.BEARING_SLIP] + qpos[PlantDof.BEARING_PRESLIDING]
    x_f = x_c + qpos[PlantDof.FINE]
    v_c = qvel[PlantDof.BEARING_SLIP] + qvel[PlantDof.BEARING_PRESLIDING]
    v_f = v_c + qvel[PlantDof.FINE]
    (st[PlantState.X_C], st[PlantState.X_F], st[PlantState.Q_FINE],
     st[PlantState.V_SLIP]) = x_c, x_f, qpos[PlantDof.FINE], qvel[PlantDof.BEARING_SLIP]
    v_max, res = fp[PlantParam.SENSOR_V_MAX], fp[PlantParam.SENSOR_RES]
    if abs(v_f) > v_max:
        st[PlantState.LOCK_F] = 0.0
    if abs(v_c) > v_max:
        st[PlantState.LOCK_C] = 0.0
    i = int(st[PlantState.BLOCK_INDEX])
    if st[PlantState.LOCK_F] != 0.0:  # a head that lost lock keeps its last count
        y = x_f + blk[PlantBlockRow.NOISE_F, i]
        st[PlantState.Y_F] = np.rint(y / res) * res + 0.0 if res != 0.0 else y  # + 0.0: no -0.0
    if st[PlantState.LOCK_C] != 0.0:
        y = x_c + blk[PlantBlockRow.NOISE_C, i]
        st[PlantState.Y_C] = np.rint(y / res) * res + 0.0 if res != 0.0 else y


@njit(cache=True)
def plant_step(ip, fp, st, blk, knots, qpos, qvel, ctrl, qfrc_applied, frictionloss, u_f, u_c):
    """Steps 1-4 of one tick (u_f, u_c in V), then 5 unless the block is used up.

    ``ctrl`` holds u[n-1] on entry (the DAC's code since (n-1) Ts + d; zero after a reset) and u[n]
    on return. Returns True when the per-block arrays are used up: the caller refills them (next BLOCK
    ticks, slot 0) and then calls :func:`sample`.
    """
    lsb, vmax = fp[PlantParam.DAC_LSB], fp[PlantParam.DAC_MAX]
    if lsb != 0.0:  # 1. the 16-bit DACs (round half to even, as Python's round; + 0.0: no -0.0)
        u_f = np.rint(u_f / lsb) * lsb + 0.0
        u_c = np.rint(u_c / lsb) * lsb + 0.0
    # the DAC range; the MJCF ctrlrange adds the drivers' own limits
    dac_f = vmax if u_f > vmax else (-vmax if u_f < -vmax else u_f)
    dac_c = vmax if u_c > vmax else (-vmax if u_c < -vmax else u_c)
    i = int(st[PlantState.BLOCK_INDEX])  # tick n's slot in the current block
    if ip[PlantIntParam.FLOOR_ON]:  # 2. the floor drives the frame through its support
        st[PlantState.X_FLOOR] = blk[PlantBlockRow.FLOOR_X, i]
        qfrc_applied[PlantDof.FRAME_X] = blk[PlantBlockRow.FLOOR_FORCE, i]
    if ip[PlantIntParam.LENS_FORCE_ON]:  # a replayed disturbance force on the lens (lens - carriage)
        qfrc_applied[PlantDof.FINE] = blk[PlantBlockRow.LENS_FORCE, i]
    if ip[PlantIntParam.FRICTION_ON]:
        # 3. static -> Coulomb (Sec. 3.4): F_s (r + (1 - r) exp(-(v/v_s)^2)) at the slip speed v
        w = st[PlantState.V_SLIP] * fp[PlantParam.FRICTION_INV_V_STRIBECK]
        frictionloss[PlantDof.BEARING_SLIP] = breakaway(fp, knots, st[PlantState.X_C]) * (
            fp[PlantParam.FRICTION_COULOMB] + fp[PlantParam.FRICTION_STATIC_EXCESS] * np.exp(-w * w))
    if fp[PlantParam.COGGING_N] != 0.0:
        # the motor's cogging between forcer and magnet track: a force on x_c reacting on the frame
        f = st[PlantState.PUSH_N] + fp[PlantParam.COGGING_N] * np.sin(
            fp[PlantParam.COGGING_WAVENUMBER] * st[PlantState.X_C])
        qfrc_applied[PlantDof.BEARING_SLIP] = f
        qfrc_applied[PlantDof.BEARING_PRESLIDING] = f
    # 4. MuJoCo: for d = delay_substeps physics steps the DAC still holds u[n-1], then u[n]
    n_delay = ip[PlantIntParam.DELAY_SUBSTEPS]
    for _ in range(n_delay):
        mjc.mj_step(ip[PlantIntParam.MODEL], ip[PlantIntParam.DATA])
    ctrl[ip[PlantIntParam.ACT_FINE]] = dac_f
    ctrl[ip[PlantIntParam.ACT_COARSE]] = dac_c
    for _ in range(ip[PlantIntParam.SUBSTEPS] - n_delay):
        mjc.mj_step(ip[PlantIntParam.MODEL], ip[PlantIntParam.DATA])
    i += 1
    st[PlantState.BLOCK_INDEX] = i
    if i == blk.shape[1]:
        return True
    sample(fp, st, blk, qpos, qvel)  # 5.
    return False


# the kernels above compile in mjc.py's mj_step and slots.py's numbering (dsa_mj.kernels.cache)
flush_if_stale([breakaway, sample, plant_step], ("sim/plant.py", "sim/mjc.py", "kernels/slots.py"),
               "plant.inlined.sha256")


class PlantError(RuntimeError):
    """The simulation reached a state it cannot continue from (MuJoCo warning, instability)."""


def build_model(params: RigParams, path: Path = MODEL_PATH) -> mujoco.MjModel:
    """Compile the MJCF and write ``params`` into it (so TOML overrides reach the physics)."""
    m = mujoco.MjModel.from_xml_path(str(path))
    m.opt.timestep = params.timestep_s
    f, c, fr = params.fine, params.coarse, params.frame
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


def trial_streams(seed: int, trial: int) -> tuple[np.random.SeedSequence, ...]:
    """The seed sequences of the friction map (the rig's: ``seed`` only), the floor and the sensor
    noise (the trial's: ``seed`` and ``trial``; trial 0 keeps the streams ``seed`` always had)."""
    if trial < 0:
        raise ValueError(f"trial must be >= 0, got {trial}")
    friction, floor, noise = np.random.SeedSequence(seed).spawn(3)
    if trial:  # spawn keys (3, trial) are none of the children 0..2 of SeedSequence(seed)
        floor, noise = np.random.SeedSequence(seed, spawn_key=(3, trial)).spawn(2)
    return friction, floor, noise


class Plant:
    """The MuJoCo DSA rig at fs = 20 kHz. Units: m, m/s, V, N, s.

    ``Plant(rig, seed)``: ``rig`` defaults to models/dsa.xml; ``seed`` fixes the friction map, the
    floor vibration and the sensor noise (three independent streams). ``trial`` (default 0, may be
    set between runs) draws the floor and the noise afresh while the friction map stays: ``seed`` is
    the rig's identity, ``trial`` one move's randomness ("the same rig, another trial"); trial 0 is
    the streams of ``seed`` alone.

    Implements :class:`dsa_mj.rig.SimulatedRig` (ground truth, the end-stop flag) and the
    compiled loop's kernel (:meth:`kernel_arrays`; see the module docstring for the contract).
    ``slip_dof``: the qpos / qvel index of the bearing's slip dof (``PlantDof.BEARING_SLIP``).
    ``stroke_touch_m``: the |fine deflection| at which the lens touches its end stop, m.
    """

    #: the per-tick methods the compiled loop does not call: it does their work on the kernel state
    COMPILED_LOOP_BYPASSES = ("step", "measurement", "true_positions", "fine_at_end_stop")

    def __init_subclass__(cls, **kwargs) -> None:
        """A subclass that changes a bypassed method must declare ``kernel_arrays`` itself."""
        super().__init_subclass__(**kwargs)
        changed = [name for name in Plant.COMPILED_LOOP_BYPASSES if name in vars(cls)]
        if changed and "kernel_arrays" not in vars(cls):
            raise TypeError(f"{cls.__name__} overrides {', '.join(changed)}, "
                            "which the compiled loop bypasses: "
                            "define kernel_arrays() too (return None to run on the Python engine, or "
                            "super().kernel_arrays() if the compiled loop may ignore the change)")

    def __init__(self, params: RigParams | None = None, seed: int = 0, options: PlantOptions | None = None,
                 trial: int = 0):
        self.params = params or RigParams.default()
        self.seed = seed
        self.trial = trial
        self.options = options or PlantOptions()
        self.fs = self.params.fs_hz
        self.ts = self.params.ts_s
        self.model = build_model(self.params)
        self.data = mujoco.MjData(self.model)
        mjc.disable_profiler_clock()  # MjData() installed it; the rig reads no timer durations
        m = self.model
        if m.nq != len(SLIDES) or [int(m.joint(n).qposadr[0]) for n in SLIDES] != list(range(len(SLIDES))):
            raise PlantError(f"models/dsa.xml must hold exactly the slides {SLIDES}, in this order")
        self._i_frame, self._i_fine = int(PlantDof.FRAME_X), int(PlantDof.FINE)
        self._i_ps = int(PlantDof.BEARING_PRESLIDING)
        self.slip_dof = self._i_slip = int(PlantDof.BEARING_SLIP)
        self._a_fine = int(m.actuator("fine_coil").id)
        self._a_coarse = int(m.actuator("coarse_motor").id)
        self._K_af = self.params.fine.K_af_N_per_V
        self.stroke_touch_m = self.params.fine.stroke_m * (1 - 1e-6)
        self._act_fine = int(m.actuator_actadr[self._a_fine])
        self._k_frame = float(m.jnt_stiffness[m.joint("frame_x").id])
        self._c_frame = float(m.dof_damping[self._i_frame])
        # the kernel's parameters, resolved once (no name look-ups per tick)
        ip = np.zeros(len(PlantIntParam), dtype=np.int64)
        ip[PlantIntParam.MODEL], ip[PlantIntParam.DATA] = m._address, self.data._address
        ip[PlantIntParam.SUBSTEPS] = self.params.substeps
        if not 0 <= self.params.delay_substeps < self.params.substeps:
            raise ValueError(f"the command delay must be 0 <= d < Ts, got {self.params.delay_substeps} of "
                             f"{self.params.substeps} physics steps")
        ip[PlantIntParam.DELAY_SUBSTEPS] = self.params.delay_substeps
        ip[PlantIntParam.FLOOR_ON] = self.options.floor
        ip[PlantIntParam.FRICTION_ON] = self.options.friction
        ip[PlantIntParam.ACT_FINE], ip[PlantIntParam.ACT_COARSE] = self._a_fine, self._a_coarse
        self._lens_force = load_lens_force(self.params.disturbance, self.fs)  # None: no replay
        ip[PlantIntParam.LENS_FORCE_ON] = self._lens_force is not None
        self._lens_force_at = 0  # the tick the next block of the replay starts at
        fp = np.zeros(len(PlantParam))
        fr = self.params.friction
        fp[PlantParam.FRICTION_COULOMB] = fr.coulomb_ratio
        fp[PlantParam.FRICTION_STATIC_EXCESS] = 1.0 - fr.coulomb_ratio
        fp[PlantParam.FRICTION_INV_V_STRIBECK] = 1.0 / fr.stribeck_velocity_m_per_s
        fp[PlantParam.DAC_LSB] = self.params.dac.lsb_V if self.options.quantise else 0.0
        fp[PlantParam.DAC_MAX] = self.params.dac.range_V
        fp[PlantParam.SENSOR_RES] = self.params.sensor.resolution_m if self.options.quantise else 0.0
        fp[PlantParam.SENSOR_V_MAX] = self.params.sensor.v_max_m_per_s
        fp[PlantParam.COGGING_N] = self.params.coarse.cogging_N
        fp[PlantParam.COGGING_WAVENUMBER] = 2 * math.pi / self.params.coarse.cogging_pitch_m
        self._ip, self._fp = ip, fp
        self._st = np.zeros(len(PlantState))
        self._blk = np.zeros((len(PlantBlockRow), BLOCK))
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
        """At rest, carriage at x_c0 (m), lens centred, tick 0; new seeded processes (those of
        :attr:`trial`); y[0]."""
        streams = trial_streams(self.seed, self.trial)
        rng_friction, rng_floor, rng_noise = (np.random.default_rng(s) for s in streams)
        self.friction_map = FrictionMap(self.params.friction, rng_friction)
        self._knots = np.ascontiguousarray(self.friction_map.F_knots, dtype=float)
        self._fp[PlantParam.MAP_X0] = self.friction_map.x_knots[0]
        self._fp[PlantParam.MAP_DX] = self.friction_map.dx
        floor_on = self.options.floor
        self._floor = FloorVibration(self.params.floor, self.fs, rng_floor, BLOCK) if floor_on else None
        std = self.params.sensor.noise_std_m if self.options.sensor_noise else 0.0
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
            blk[PlantBlockRow.FLOOR_X] = x_g
            # the floor drives the frame through its support: k (x_g - x_fr) + c (v_g - v_fr)
            blk[PlantBlockRow.FLOOR_FORCE] = self._k_frame * x_g + self._c_frame * v_g
        blk[PlantBlockRow.NOISE_F] = self._noise_f.block()
        blk[PlantBlockRow.NOISE_C] = self._noise_c.block()
        if self._lens_force is not None:  # the replay from tick _lens_force_at on, 0 N after its end
            part = self._lens_force[self._lens_force_at:self._lens_force_at + BLOCK]
            blk[PlantBlockRow.LENS_FORCE, :part.size] = part
            blk[PlantBlockRow.LENS_FORCE, part.size:] = 0.0
            self._lens_force_at += BLOCK
        self._st[PlantState.BLOCK_INDEX] = 0.0

    def step(self, u_f: float, u_c: float) -> Measurement:
        """Apply u[n] = (u_f, u_c) V from n Ts + d on, return y[n+1] (the object is reused).

        The first d of the tick (``RigParams.delay_s``) the DAC still holds u[n-1].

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
        meas.x_f, meas.x_c = st.item(_Y_F), st.item(_Y_C)
        meas.lock_f, meas.lock_c = st.item(_LOCK_F) != 0.0, st.item(_LOCK_C) != 0.0
        return meas

    def rehome(self) -> None:
        """Re-establish interferometer lock; counts restart from the true positions."""
        self._st[PlantState.LOCK_F] = self._st[PlantState.LOCK_C] = 1.0
        sample(self._fp, self._st, self._blk, self._qpos, self._qvel)
        self.measurement()

    def close(self) -> None:
        """Zero the outputs."""
        self._ctrl[:] = 0.0

    # -- the compiled loop's kernel (dsa_mj/loop/compiled.py) --------------------------------
    def kernel_arrays(self) -> tuple[np.ndarray, ...] | None:
        """The arrays :func:`plant_step` runs on, in its argument order (after them: u_f, u_c).

        The plant's declaration that the compiled loop may run :func:`plant_step` on them in place
        of :data:`COMPILED_LOOP_BYPASSES`; a subclass returns None when it must not (module docstring).
        """
        return (self._ip, self._fp, self._st, self._blk, self._knots, self._qpos, self._qvel, self._ctrl,
                self._qfrc_applied, self._frictionloss)

    def refill_and_sample(self) -> None:
        """What the caller of :func:`plant_step` does when it returns True."""
        self._refill()
        sample(self._fp, self._st, self._blk, self._qpos, self._qvel)

    def ensure_sampled(self) -> None:
        """Finish a refill that an interrupt (Ctrl-C) cut short, before the kernel indexes the block."""
        if self._st.item(_BLOCK_INDEX) >= self._blk.shape[1]:
            self.refill_and_sample()

    # -- sensors and truth ------------------------------------------------------------------
    def true_positions(self) -> tuple[float, float]:
        """(x_f, x_c) true at the current tick, m: the cheap part of ``truth`` for the loop."""
        return self._st.item(_X_F), self._st.item(_X_C)

    @property
    def truth(self) -> Truth:
        """Ground truth at the current tick (the object is reused)."""
        d, t, st = self.data, self._truth, self._st
        qpos, qvel = self._qpos, self._qvel
        t.tick = self.tick
        t.x_c, t.x_f = st.item(_X_C), st.item(_X_F)
        t.v_c = float(qvel[self._i_slip] + qvel[self._i_ps])
        t.v_f = t.v_c + float(qvel[self._i_fine])
        t.F_f = self._K_af * float(d.act[self._act_fine])  # coil force now (lag state)
        t.F_c = float(d.actuator_force[self._a_coarse])
        t.d_c = float(d.qfrc_constraint[self._i_slip])
        t.x_frame = float(qpos[self._i_frame])
        t.x_floor = st.item(_X_FLOOR)
        t.u_f = float(self._ctrl[self._a_fine])  # the DAC now: the last command (since d into the tick)
        t.u_c = float(self._ctrl[self._a_coarse])
        return t

    @property
    def fine_at_end_stop(self) -> bool:
        """The lens touches its +-stroke end stop (Sec. 2)."""
        return abs(self._st.item(_Q_FINE)) >= self.stroke_touch_m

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
        self._st[PlantState.PUSH_N] = force_N  # the kernel adds the cogging force to it, if any
        self._qfrc_applied[self._i_slip] = force_N
        self._qfrc_applied[self._i_ps] = force_N

