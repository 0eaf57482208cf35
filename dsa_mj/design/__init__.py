"""Continuous-time design of the paper's control system (Sec. 4.1-4.5) and its discretisation.

Every number is derived from the controller's nominal model of the rig (:class:`NominalModel`,
Table 1), the paper's design constants (:class:`DesignParams`, Sec. 4; both in
:mod:`~dsa_mj.design.params`) and the rig (:class:`RigParams`: fs, the coil lag, the friction
bound, the actuator limits). Units are SI throughout: m, s, V, N; frequencies
are stated in Hz where a name ends in ``_hz`` and in rad/s otherwise.

What is designed here, with the paper's equation numbers:

* fine loop: the tamed PID (12) on K_af P_f (4), discretised by Tustin prewarped at the crossover;
  margins and sensitivities of the continuous design and of the sampled-data loop (ZOH + coil lag
  + the command delay d of the timing contract, dsa_mj/rig.py; and without d, for comparison);
* observer: model (8)-(9), observability (10), the Kalman filter of MATLAB ``kalmd`` for noise (11),
  on the plant behind the delayed hold;
* coarse loop: augmented model (17)-(18) with the LPF (15)-(16), sliding surface (22), equivalent
  control (20), sliding dynamics (21), the switching-gain bound (26) and the smoothed switching
  law (24); the shaping filter G_ffc (Sec. 4.4);
* benchmark: the lead-lag compensator on K_ac P_c (5) (Sec. 4.5).

:func:`make_design` collects the discrete-time coefficients the 20 kHz blocks in
:mod:`dsa_mj.control` need into one frozen :class:`Design`. :func:`print_design` is ``dsa-mj design``.

The package, by job: :mod:`~dsa_mj.design.params` (what a design is made from),
:mod:`~dsa_mj.design.lti` (frequency responses, margins, the plant model
(2)-(10)), :mod:`~dsa_mj.design.pid` (tamed PID (12)), :mod:`~dsa_mj.design.kalman` (kalmd),
:mod:`~dsa_mj.design.decoupling` (the fine loop as implemented, Sec. 4.4),
:mod:`~dsa_mj.design.smc` (sliding mode, (13)-(26)), :mod:`~dsa_mj.design.shaping` (G_ffc),
:mod:`~dsa_mj.design.leadlag` (the benchmark, Sec. 4.5), :mod:`~dsa_mj.design.full_design`
(:func:`make_design`), :mod:`~dsa_mj.design.failure` (:class:`DesignError`: parameters no design
can be made from, one line naming them) and :mod:`~dsa_mj.design.summary` (:func:`print_design`).
Every public name is importable from :mod:`dsa_mj.design`.
"""

from dsa_mj.design.decoupling import (
    DecouplingDesign,
    decoupling_pole,
    design_decoupling,
    implemented_fine_controller,
    implemented_fine_sensitivity,
)
from dsa_mj.design.failure import (
    DesignError,
)
from dsa_mj.design.full_design import (
    Design,
    make_design,
)
from dsa_mj.design.kalman import (
    KalmanDesign,
    design_kalman,
    kalman_gain_filterpy,
    van_loan,
)
from dsa_mj.design.leadlag import (
    LeadLagDesign,
    design_leadlag,
    leadlag_complementary_sensitivity,
    leadlag_tf,
)
from dsa_mj.design.lti import (
    TWO_PI,
    coarse_plant_tf,
    dsa_state_space,
    fine_plant_sampled,
    fine_plant_tf,
    freq_response,
    observability_determinant,
    sample_with_delay,
    zoh_with_delay,
)
from dsa_mj.design.params import (
    DesignParams,
    NominalModel,
)
from dsa_mj.design.pid import (
    SENSITIVITY_CHECK_HZ,
    PIDDesign,
    design_pid,
    pid_discrete_tf,
    tamed_pid_tf,
)
from dsa_mj.design.shaping import (
    GFFC_CHECK_BAND_HZ,
    ShapingDesign,
    design_shaping,
    shaping_tf,
)
from dsa_mj.design.smc import (
    AugmentedModel,
    SMCDesign,
    augmented_model,
    design_smc,
    sliding_dynamics,
    sliding_tf,
    switching_control,
)
from dsa_mj.design.summary import (
    print_design,
)

__all__ = [
    "GFFC_CHECK_BAND_HZ",
    "SENSITIVITY_CHECK_HZ",
    "TWO_PI",
    "AugmentedModel",
    "DecouplingDesign",
    "Design",
    "DesignError",
    "DesignParams",
    "KalmanDesign",
    "LeadLagDesign",
    "NominalModel",
    "PIDDesign",
    "SMCDesign",
    "ShapingDesign",
    "augmented_model",
    "coarse_plant_tf",
    "decoupling_pole",
    "design_decoupling",
    "design_kalman",
    "design_leadlag",
    "design_pid",
    "design_shaping",
    "design_smc",
    "dsa_state_space",
    "fine_plant_sampled",
    "fine_plant_tf",
    "freq_response",
    "implemented_fine_controller",
    "implemented_fine_sensitivity",
    "kalman_gain_filterpy",
    "leadlag_complementary_sensitivity",
    "leadlag_tf",
    "make_design",
    "observability_determinant",
    "pid_discrete_tf",
    "print_design",
    "sample_with_delay",
    "shaping_tf",
    "sliding_dynamics",
    "sliding_tf",
    "switching_control",
    "tamed_pid_tf",
    "van_loan",
    "zoh_with_delay",
]
