"""The paper's numbers that the experiments' checks compare with, in SI units, with where it says so.

Only what the paper *reports* lives here: its measurements, tables and stated results. What the
simulated rig is made of lives in models/dsa.xml (read by :mod:`dsa_mj.params`), the controller
design constants the paper gives in :class:`dsa_mj.design.params.DesignParams`, and the tolerances the
simulation is held to (docs/design.md §6) beside the checks that apply them.
"""

from __future__ import annotations

# -- Sec. 2: the setup -------------------------------------------------------------------------
FINE_STROKE_M = 1e-3  # "the actuation range of the fine actuator is limited to approximately +-1 mm"

# -- Sec. 3.2, Fig. 4, Table 1: the identified plant -------------------------------------------
#: Table 1: the parameters fitted to the measured frequency responses
TABLE1: dict[str, float] = {"k_N_per_m": 42.0, "c_N_s_per_m": 3.5e-2, "K_af_N_per_V": 2.59e-2,
                            "K_ac_N_per_V": 51.0}
COARSE_MODE_HZ = 240.0  # the frame mode seen in u_c -> x_c (Sec. 3.2)
FINE_MODE2_HZ = 6000.0  # the fine mover's second mode, "around 6 kHz" (Sec. 3.2)

# -- Sec. 3.3, 5.2, Fig. 5: the fine position with both actuators off ----------------------------
OPEN_LOOP_HALF_RANGE_M = 130e-9  # "x_f fluctuates between +-130 nm" (Sec. 5.2)
OPEN_LOOP_BAND_HZ = 80.0  # "major frequency components ... below 80 Hz" (Sec. 3.3)

# -- Sec. 3.4, Fig. 6: breakaway friction of the roller bearings ---------------------------------
FRICTION_STATS: dict[str, float] = {"n": 200, "min_N": 7.7, "max_N": 40.2, "mean_N": 19.0, "std_N": 6.1}

# -- Sec. 4.2, Figs. 7 and 8: the fine loop ------------------------------------------------------
CROSSOVER_HZ = 1000.0
PHASE_MARGIN_DEG = 48.0
#: |S| bound (dB) up to each frequency (Hz): "more than 60 dB up to 40 Hz, 40 dB up to 80 Hz"
SENSITIVITY_DB: dict[float, float] = {40.0: -60.0, 80.0: -40.0}

# -- Sec. 4.3, Figs. 10 and 11: the sliding mode controller --------------------------------------
SWITCHING_BOUND_V = 1.27  # (26) with d_c_max = 40.2 N for the paper's S (docs/design.md §3)
SLIDING_POLE_REAL_HZ = -10.0  # "real parts smaller than -2 pi 10"
SLIDING_ATTENUATION_HZ = 15.0  # "starts to attenuate at around 15 Hz"

# -- Sec. 5.2, Fig. 13: slow positioning (Tr3), SMC vs lead-lag ----------------------------------
TR3_ERROR_BOUND_M = 100e-9  # "less than +-100 nm even during motion"
TR3_REL_REDUCTION = 0.80  # x_f - x_c "reduced by almost 80 %" with the SMC

# -- Sec. 5.2, 5.3, Figs. 14-16, Table 2: fast positioning (Tr1, Tr2) ------------------------------
#: Table 2 (settling and positioning times to +-30 nm and +-10 nm, s) and the peak speeds of Sec. 5.2
TABLE2: dict[str, dict[str, float]] = {
    "tr1": {"settling_30nm_s": 11e-3, "positioning_30nm_s": 411e-3, "settling_10nm_s": 571e-3,
            "positioning_10nm_s": 971e-3, "max_speed_m_per_s": 0.33},
    "tr2": {"settling_30nm_s": 0.0, "positioning_30nm_s": 550e-3, "settling_10nm_s": 45e-3,
            "positioning_10nm_s": 595e-3, "max_speed_m_per_s": 0.34},
}
STATIC_PP_M = 5e-9  # "+-2.5 nm_pp" at rest: within +-2.5 nm
ERROR_MOTION_M = 500e-9  # "up to about +-500 nm even during motion"
DISTURBANCE_REDUCTION = 0.98  # the loop at rest against the open-loop +-130 nm
KF_STATIC_M = 1e-6  # the Kalman estimate of x_c: "(sub) micrometer accuracy" at rest
KF_MOTION_M = 30e-6  # "during motion of the DSA, the error increases to several tens of micrometers"
