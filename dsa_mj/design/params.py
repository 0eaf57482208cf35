"""What the controller design is made from: the controller's nominal model of the rig
(:class:`NominalModel`, Table 1) and the paper's design constants (:class:`DesignParams`, Sec. 4).

The nominal model is taken from the rig's nominal values (``NominalModel.from_rig``), since Table 1
is what the paper identified on the rig; the plant that is simulated or measured may differ from it
(model mismatch: ``dsa-mj sweep`` with ``design = "nominal"``). Units are SI.
"""

from __future__ import annotations

from dataclasses import dataclass

from dsa_mj.params import RigParams


@dataclass(frozen=True)
class NominalModel:
    """The controller's model of the plant, (2), (7), (9): the values of Table 1 and Sec. 3.1.

    Units: m_f, m_c in kg; k in N/m; c in N s/m; K_af, K_ac in N/V.
    """

    m_f: float
    k: float
    c: float
    K_af: float
    m_c: float
    K_ac: float

    @classmethod
    def from_rig(cls, params: RigParams) -> NominalModel:
        """The nominal rig's parameters: the rig was built to Table 1."""
        return cls(
            m_f=params.fine.m_f_kg,
            k=params.fine.k_N_per_m,
            c=params.fine.c_N_s_per_m,
            K_af=params.fine.K_af_N_per_V,
            m_c=params.coarse.m_c_kg,
            K_ac=params.coarse.K_ac_N_per_V,
        )


@dataclass(frozen=True)
class DesignParams:
    """The paper's control design choices (Sec. 4). Units in each comment."""

    # (12) tamed PID: gain (V/m), zeros and pole in Hz
    pid_gain: float = 3.2e6
    pid_zeros_hz: tuple[float, float] = (100.0, 333.0)
    pid_pole_hz: float = 3000.0
    # (11) Kalman noise: q1, q2 in V^2 (injected at u_f, u_c), n in m^2
    kalman_q1_V2: float = 1.53e-6
    kalman_q2_V2: float = 0.465
    kalman_n_m2: float = 1e-18
    # (16) LPF of the SMC, in state-space form
    lpf_A: tuple[tuple[float, float], tuple[float, float]] = ((-284.0, -370.0), (370.0, 0.0))
    lpf_B: tuple[float, float] = (440.0, 0.0)
    lpf_C: tuple[float, float] = (0.0, 0.596)
    # (22) sliding surface S over [e_i, x_c, xdot_c, x_lpf1, x_lpf2]
    S: tuple[float, float, float, float, float] = (-1.70e6, 2.28e4, 225.0, 1.91, 2.71)
    # Sec. 4.4 reference blending
    alpha: float = 0.5
    # Sec. 4.5 lead-lag benchmark open-loop crossover, Hz
    leadlag_crossover_hz: float = 15.0

    # -- choices the paper leaves open (tuned on the simulated rig; see dsa_mj/design/) --------
    # (24) switching gain k_sw1 = margin x the bound (26): 50 % above the friction bound
    smc_switch_margin: float = 1.5
    # (24) slope of the sigmoid at sigma = 0: inside the boundary layer sigma decays at this rate,
    # Hz; below the LPF's cutoff (16); 200 Hz chattered on the rig through the bearing's pre-sliding
    smc_layer_bandwidth_hz: float = 50.0
    # (24) the linear term k_sw2: far from the surface sigma decays at least at this rate, Hz
    smc_reaching_hz: float = 5.0
    # G_ffc: order m of the low-pass (1 + s/w_f)^m that makes the inverse of (21) proper, T G = 1 + O(s^(m+1))
    gffc_order: int = 3
    # G_ffc: its poles, Hz: 4x the fastest sliding-mode pole (~50 Hz), below the 240 Hz frame mode
    gffc_pole_hz: float = 200.0
    # lead-lag (Sec. 4.5): lead pole/zero ratio (10 -> 55 deg of lead at the crossover)
    leadlag_lead_ratio: float = 10.0
    # lead-lag: lag zero a decade below the crossover, its pole this factor lower (DC boost)
    leadlag_lag_zero_ratio: float = 10.0
    leadlag_lag_boost: float = 10.0
    # Decoupling (Sec. 4.4): one-pole low-pass on the estimated coupling force P_d (r - xhat_c), Hz.
    # On the raw Kalman estimates the decoupling is a second feedback path from x_f to u_f that
    # raises the fine loop's peak |S| from 8.5 to 13.6 dB; 200 Hz brings it to 9.0 dB (with the command
    # delay d = Ts/2; without it 5.8, 10.1 and 6.2 dB: docs/design.md §11).
    decoupling_lpf_hz: float = 200.0
