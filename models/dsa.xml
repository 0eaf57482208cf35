<!--
  dsa-mj: the low-stiffness dual stage actuator (DSA) of the paper as an MJCF rig.

  This file is the single source of truth for the rig's physics: every mass, stiffness, damping,
  gain and limit is here, in SI units, and dsa_mj/params.py reads its defaults from it.
  Section numbers refer to the paper (shared/seed), "Table 1" to its identified parameters.
  A value marked "calibrated" is not in the paper; the comment says what it was fitted to.

  Kinematic tree (all joints are slides along x; gravity is along z and irrelevant):
    world
    └ frame        machine frame: motor stator + interferometer heads; 240 Hz mode to the floor
      └ bristle    rolling elements of the roller bearings: carry the Coulomb friction
        └ carriage coarse carriage on the elastic pre-sliding contact of the bearings
          └ lens   fine mover (coil former + cube-corner retroreflector) on the wire suspension
            └ appendage  a small flexible part of the mover: the ~6 kHz second mode

  x_c (what the evaluation interferometer sees) = bearing_slip + bearing_presliding, measured from
  the frame; x_f (what the control interferometer sees) = x_c + fine, also measured from the frame.
  The motor acts on the tendon coarse_travel (= x_c), so its reaction force acts on the frame.
-->
<mujoco model="dsa">
  <!-- timestep = Ts / 2 = 1/(20 kHz) / 2: the substep count is chosen by the fidelity test
       (tests/test_plant.py, benchmarks/bench_fidelity.py: 2 substeps hold u_f -> x_f within
       0.06 dB / 2.5 deg of the exact sampled-data model to 2 kHz; 1 substep does not).
       noslip removes the soft-constraint creep of MuJoCo's dry friction (stick must be stick). -->
  <!-- Speed (benchmarks/bench_loop.py), checked against the previous settings over 2.5 s Tr1/Tr2
       closed-loop runs, seeds 0-1, both controllers:
       * Euler (with MuJoCo's implicit joint damping) instead of implicitfast: bit-identical here
         (all damping is diagonal joint damping and no actuator depends on velocity), 0.5 us/tick less;
       * PGS instead of Newton: the same constraint solution for the one or two scalar constraints
         (the bearing's dry friction, the end stop when touched): true positions within 1e-14 m,
         every measured signal bit-identical; 1.7 us/tick less;
       * no geoms, so no collision detection, and no island discovery for one constraint chain:
         bit-identical, 5.1 -> 4.5 us per mj_step. -->
  <option timestep="2.5e-05" integrator="Euler" solver="PGS" gravity="0 0 0"
          noslip_iterations="10" noslip_tolerance="1e-10">
    <flag contact="disable" island="disable"/>
  </option>

  <custom>
    <!-- Sec. 2: rapid-prototyping target, fs = 20 kHz -->
    <numeric name="sample_rate_hz" data="20000"/>
    <!-- command delay d / Ts: u[n] is applied Ts/2 (one physics step) after y[n] is sampled -->
    <numeric name="command_delay_ticks" data="0.5"/>
    <!-- Sec. 2 (DS2102): 16-bit DACs over +-10 V drive the voltage amplifier and the servo driver -->
    <numeric name="dac_bits" data="16"/>
    <numeric name="dac_range_V" data="10"/>
    <!-- Sec. 2: interferometer resolution 1.25 nm, lock lost above 0.40 m/s.
         noise: calibrated, 0.3 nm rms electronic noise before quantisation; with it the static
         error stays in +-2 LSB (Sec. 5.2). The Kalman design's n = 1 nm^2 (11) is a design bound. -->
    <numeric name="interferometer_resolution_m" data="1.25e-09"/>
    <numeric name="interferometer_noise_std_m" data="3.0e-10"/>
    <numeric name="interferometer_v_max_m_per_s" data="0.40"/>
    <!-- Sec. 3.4, Fig. 6: breakaway friction of the roller bearings over 200 positions.
         The friction map along the rail is a seeded random field whose knot values are the
         quantiles of a Beta law with exactly these bounds, mean and std (dsa_mj/friction.py). -->
    <numeric name="friction_min_N" data="7.7"/>
    <numeric name="friction_max_N" data="40.2"/>
    <numeric name="friction_mean_N" data="19.0"/>
    <numeric name="friction_std_N" data="6.1"/>
    <!-- rail covered by the map, knot count and spatial correlation length (assumed) -->
    <numeric name="friction_rail_min_m" data="-0.01"/>
    <numeric name="friction_rail_max_m" data="0.11"/>
    <numeric name="friction_knots" data="200"/>
    <numeric name="friction_correlation_m" data="0.002"/>
    <!-- Sec. 3.4 models friction as "static, Coulomb and viscous" (viscous not dominant): the
         sliding (Coulomb) level is this fraction of the breakaway (static) force, reached above
         the Stribeck velocity: F = F_s (r + (1 - r) exp(-(v/v_s)^2)). The paper gives no ratio;
         1 (pure Coulomb) is the default. Tried r = 0.8, v_s = 0.3 mm/s (seeds 0-4): Tr1's
         +-10 nm settling 23-371 ms (stick-slip micro-events after its hard stop on 1 seed of 5,
         Tr2 never), but u_c not flat on that seed and the lead-lag's x_f - x_c 0.33-0.45 mm
         (less friction lag): not adopted; set it in a config file to explore. -->
    <numeric name="friction_coulomb_ratio" data="1.0"/>
    <!-- Sec. 4.1 names "friction and cogging force" as the coarse disturbances (q2 = 0.465 V^2).
         Cogging of the linear motor, F = A sin(2 pi x_c / pitch) between forcer and magnet track,
         0 (off) by default. Tried (seeds 0-4, pitch 10 mm): A = 14 N puts the lead-lag's Tr3
         x_f - x_c at 0.67-0.94 mm (Fig. 13: "close to the stroke limit"; 0.41-0.53 mm without),
         SMC reduction 86-91 %, errors in motion Tr1 33-51 nm (28 without), u_c flat and static
         precision kept; Table 2 unchanged (Tr1 +-10 nm 16-28 ms). 20 N sends the lead-lag into its
         end stop. Not the default: Sec. 3.4's push tests (motor off) read friction plus cogging, so
         Fig. 6's std of 6.1 N bounds the amplitude to 6.1 sqrt(2) = 8.6 N even with no friction
         variation at all (10 N: 0.58-0.83 mm, u_c not flat on seed 0); q2's 0.465 V^2 (~35 N rms)
         is not a static force ripple then. -->
    <numeric name="cogging_N" data="0"/>
    <numeric name="cogging_pitch_m" data="0.01"/>
    <numeric name="friction_stribeck_velocity_m_per_s" data="3e-4"/>
    <!-- Sec. 3.3, Fig. 5: floor vibration. Floor displacement x_g = white noise shaped by a
         resonant low-pass (building floor mode) and a high-pass (no drift). Its rms is calibrated
         so that, with both actuators off, x_f stays within about +-130 nm (Fig. 5): the half range of
         a 4 s record averages 131 nm over seeds 0-7 (spread 111-153 nm). -->
    <numeric name="floor_mode_hz" data="20"/>
    <numeric name="floor_zeta" data="0.3"/>
    <numeric name="floor_highpass_hz" data="2"/>
    <numeric name="floor_rms_m" data="2.4e-08"/>
  </custom>

  <default>
    <joint type="slide" axis="1 0 0" armature="0"/>
  </default>

  <worldbody>
    <!-- Machine frame (Sec. 3.2, 5.3): carries the motor stator and the interferometer heads.
         Its lightly damped mode at ~240 Hz is the resonance of Fig. 4(d), excited by the motor's
         reaction force; floor vibration enters through its support.
         stiffness = mass (2 pi 240 Hz)^2 (Sec. 3.2); damping = 2 zeta sqrt(k m).
         mass 25 kg, zeta 0.01: calibrated (issue 4; neither is in the paper). Target: Table 2 and
         Fig. 14 (Tr1 slow to +-10 nm, Tr2 in +-30 nm on arrival, errors in motion ~500 nm).
         Procedure: experiments.fast_positioning over m = 3-25 kg, zeta = 0.0013-0.05, seeds 0-4,
         under the limits: frequency_response's K_ac fit within 5 % (15 kg: -3.8 %), a stable loop
         at rest, tests/test_plant.py's no-creep test. Findings: zeta and the frequency (234-252 Hz)
         hardly change the settling times (the loop, not the frame's damping, sets the decay);
         from 15 to 25 kg the errors in motion are the same (Tr1 30-50 nm, Tr1 +-10 nm settling
         20-55 ms); below ~12 kg the frame, the stuck carriage (pre-sliding) and the SMC/Kalman
         loop limit-cycle at rest (110-135 Hz, 30-250 nm pp: static precision lost) before the
         errors reach ~100 nm (3 kg: ~270 nm). These sweeps used a stiff 2 um pre-sliding contact;
         with the calibrated 20 um pre-rolling below, 5-8 kg (zeta 0.002) are stable but still give
         Tr1 +-10 nm settling of ~30 ms and 60-75 nm errors in motion, and 3 kg oscillates
         (~2 um). The frame's own damping never limited: the pre-rolling damper below sets zeta
         ~0.017 with the controller off, and the Kalman/SMC loop adds ~0.025 (heads' motion enters
         xhat_c amplified by m_f w^2/k ~ 38 at 240 Hz; a study of other mode locations - fine
         stator mount, motor forcer mount - gave the same, or limit cycles at rest).
         The paper's pattern is not reached with this mode: 25 kg keeps every margin
         (K_ac fit, stability at rest) at the same dynamic result as any stable lighter frame;
         zeta 1 %, a bolted steel frame. -->
    <body name="frame">
      <joint name="frame_x" stiffness="5.6849e+07" damping="753.98"/>
      <inertial pos="0 0 0" mass="25" diaginertia="1 1 1"/>

      <!-- Rolling elements of the roller bearings (Sec. 3.4). Coulomb friction acts here; its
           breakaway force (frictionloss, 0 here) is written every tick from the position-dependent
           friction map (dsa_mj/friction.py, from the statistics in <custom> above).
           mass: a numerical device of the elasto-plastic friction model, part of m_c. -->
      <body name="bristle">
        <joint name="bearing_slip" frictionloss="0" solreffriction="5e-05 1"
               solimpfriction="0.99 0.999 1e-06 0.5 2"/>
        <inertial pos="0 0 0" mass="0.2" diaginertia="1e-3 1e-3 1e-3"/>

        <!-- Coarse carriage (Sec. 3.1): m_c = 8.5 kg in all = this body + the bristle (0.2 kg).
             Elastic pre-sliding (pre-rolling) of the bearing contact: calibrated to Fig. 14(k)(l),
             u_c flat at rest: 20 um at the mean breakaway force, stiffness 19.0 N / 20 um =
             9.5e5 N/m, damping ratio 0.2 on m_c. Rolling-element guides pre-roll over tens of um;
             with a stiffer 2 um contact the carriage stops 10-20 um short of r_c, cannot close the
             gap elastically, and the SMC's integral ramps u_c by 0.1-0.3 V per second at rest. -->
        <body name="carriage">
          <joint name="bearing_presliding" stiffness="9.5e+05" damping="1136.7"/>
          <inertial pos="0 0 0" mass="8.3" diaginertia="0.1 0.1 0.1"/>

          <!-- Fine mover (Sec. 2, 3.1, Table 1): m_f = 0.7 g = lens + appendage, wire suspension
               k = 42 N/m, c = 3.5e-2 N s/m, stroke +-1 mm with a hard end stop. -->
          <body name="lens">
            <joint name="fine" stiffness="42" damping="0.035" limited="true" range="-0.001 0.001"
                   solreflimit="5e-05 1" solimplimit="0.99 0.999 1e-06 0.5 2"/>
            <inertial pos="0 0 0" mass="6.5411e-04" diaginertia="1e-8 1e-8 1e-8"/>

            <!-- Second mode of the fine mover (Sec. 3.2, Fig. 4(a)): resonance 6.0 kHz with an
                 anti-resonance at 5.8 kHz, damping ratio 0.03 (assumed: the paper gives only
                 "around 6 kHz"). mass = 0.7 g (1 - 1/(6.0/5.8)^2); stiffness = mass (2 pi 5.8 kHz)^2. -->
            <body name="appendage">
              <joint name="lens_flex" stiffness="6.0943e+04" damping="0.10034"/>
              <inertial pos="0 0 0" mass="4.5889e-05" diaginertia="1e-10 1e-10 1e-10"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- x_c: carriage position measured from the frame -->
    <fixed name="coarse_travel">
      <joint joint="bearing_slip" coef="1"/>
      <joint joint="bearing_presliding" coef="1"/>
    </fixed>
  </tendon>

  <actuator>
    <!-- Fine actuator (Sec. 2, Table 1): voltage amplifier into the coil, F_f = K_af u_f (1),
         K_af = 2.59e-2 N/V, electrical lag tau = L/R = 71 uH / 4.8 ohm = 1.479e-5 s. -->
    <general name="fine_coil" joint="fine" dyntype="filterexact" dynprm="1.4792e-05"
             gainprm="0.0259" ctrllimited="true" ctrlrange="-10 10"/>
    <!-- Coarse actuator (Sec. 2, Table 1): servo driver in force mode, F_c = K_ac u_c (1),
         K_ac = 51 N/V, force limited to +-250 N by software. -->
    <general name="coarse_motor" tendon="coarse_travel" gainprm="51" ctrllimited="true"
             ctrlrange="-10 10" forcelimited="true" forcerange="-250 250"/>
  </actuator>
</mujoco>
