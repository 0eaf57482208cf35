"""The safety supervisor: arming, clamping, every trip reason, and SupervisedRig on a rig."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dsa_mj.params import RigParams
from dsa_mj.rig import Measurement
from dsa_mj.sim.linear_rig import LinearRig
from hw.protocol import Status
from hw.safety import (
    RigFault,
    SafetyLimits,
    SupervisedRig,
    Supervisor,
    TripError,
    TripReason,
)

RIG = RigParams.default()
LIM = SafetyLimits.from_rig(RIG)


def _armed(limits: SafetyLimits = LIM) -> Supervisor:
    sup = Supervisor(limits)
    sup.arm()
    return sup


def _meas(tick=0, x_f=0.0, x_c=0.0, lock_f=True, lock_c=True) -> Measurement:
    return Measurement(tick=tick, x_f=x_f, x_c=x_c, lock_f=lock_f, lock_c=lock_c)


def _is_exact_zero(u: float) -> bool:
    return u == 0.0 and math.copysign(1.0, u) == 1.0


def test_limits_from_the_rig():
    assert LIM.u_f_max_V == RIG.fine.u_max_V == 10.0
    assert LIM.u_c_max_V == pytest.approx(250.0 / 51.0, rel=1e-15)  # F_max / K_ac, Sec. 2 / Table 1
    assert LIM.stroke_limit_m == pytest.approx(0.9e-3, rel=1e-12)  # 1 mm stroke, 10 % margin
    assert LIM.saturation_ticks == 1000 and LIM.stuck_ticks == 40  # 50 ms, 2 ms at 20 kHz


@pytest.mark.parametrize("change", [dict(u_f_max_V=0.0), dict(stroke_margin_m=1e-3),
                                    dict(saturation_ticks=-1), dict(stuck_du_V=math.nan),
                                    dict(max_missed_run=2.5)])
def test_bad_limits_are_refused_by_name(change):
    kwargs = {**LIM.__dict__, **change}
    with pytest.raises(ValueError, match=next(iter(change))):
        SafetyLimits(**kwargs)


# -- arming ------------------------------------------------------------------------------------
@settings(max_examples=100, deadline=None)
@given(st.floats(), st.floats(), st.floats(), st.floats(), st.booleans())
def test_nothing_moves_without_arming(u_f, u_c, x_f, x_c, lock):
    sup = Supervisor(LIM)
    for tick in range(3):
        out = sup.filter(tick, _meas(tick, x_f, x_c, lock, lock), u_f, u_c)
        assert all(_is_exact_zero(u) for u in out)
    assert not sup.armed and not sup.tripped


def test_disarm_zeroes_without_a_trip():
    sup = _armed()
    assert sup.filter(0, _meas(), 1.0, 1.0) == (1.0, 1.0)
    sup.disarm("end of run")
    assert sup.filter(1, _meas(1), 1.0, 1.0) == (0.0, 0.0)
    assert not sup.tripped and sup.disarm_reason == "end of run"


# -- clamping ----------------------------------------------------------------------------------
@settings(max_examples=100, deadline=None)
@given(st.floats(-1e3, 1e3), st.floats(-LIM.u_c_max_V * 3, LIM.u_c_max_V * 3))
def test_commands_are_clamped_to_the_rig_limits(u_f, u_c):
    sup = _armed()
    a, b = sup.filter(0, _meas(), u_f, u_c)
    assert a == min(max(u_f, -LIM.u_f_max_V), LIM.u_f_max_V)
    assert b == min(max(u_c, -LIM.u_c_max_V), LIM.u_c_max_V)
    assert not sup.tripped  # a single saturated tick is within the saturation time


# -- every trip reason -------------------------------------------------------------------------
@pytest.mark.parametrize(("u_f", "u_c"), [(math.nan, 0.0), (0.0, math.inf), (-math.inf, 1.0)])
def test_non_finite_commands_trip(u_f, u_c):
    sup = _armed()
    assert sup.filter(7, _meas(7), u_f, u_c) == (0.0, 0.0)
    assert sup.trip.reason is TripReason.NOT_FINITE and sup.trip.tick == 7


@pytest.mark.parametrize(("lock_f", "lock_c"), [(False, True), (True, False)])
def test_lock_loss_trips(lock_f, lock_c):
    sup = _armed()
    sup.filter(3, _meas(3, lock_f=lock_f, lock_c=lock_c), 0.1, 0.1)
    assert sup.trip.reason is TripReason.LOCK_LOST and sup.trip.tick == 3


def test_stroke_trips_just_beyond_the_margin_not_inside():
    lim = LIM.stroke_limit_m
    sup = _armed()
    inside = math.nextafter(lim, 0.0)
    assert sup.filter(0, _meas(0, x_f=0.05 + inside, x_c=0.05), 0.1, 0.0) == (0.1, 0.0)
    assert not sup.tripped
    sup.filter(1, _meas(1, x_f=0.05 - 1.01 * lim, x_c=0.05), 0.1, 0.0)
    assert sup.trip.reason is TripReason.STROKE and sup.trip.tick == 1


def test_a_nan_position_trips_as_stroke():
    sup = _armed()
    sup.filter(0, _meas(0, x_f=math.nan), 0.0, 0.0)
    assert sup.trip.reason is TripReason.STROKE


def test_coarse_saturation_trips_after_its_time_exactly():
    sup = _armed()
    n_ok = LIM.saturation_ticks
    for n in range(n_ok):
        assert sup.filter(n, _meas(n), 0.0, 100.0) == (0.0, LIM.u_c_max_V)
    assert not sup.tripped
    assert sup.filter(n_ok, _meas(n_ok), 0.0, 100.0) == (0.0, 0.0)
    assert sup.trip.reason is TripReason.SATURATION and sup.trip.tick == n_ok


def test_a_controller_pinned_at_its_own_clamp_trips_saturation():
    """The paper's controllers clamp u_c to F_max/K_ac themselves: a command sitting exactly at
    the limit is saturation too, or the trip could never fire in hardware mode."""
    from dsa_mj.control.dsa import DSAController
    from dsa_mj.design import make_design

    ctrl = DSAController(make_design(params=RIG))
    ctrl.reset(0.0)
    sup = _armed()
    pinned = 0
    for n in range(4 * LIM.saturation_ticks):  # a 50 mm step in r: the SMC asks for full force
        u_f, u_c = ctrl.step(0.0, 0.05, 0.0, 0.0)
        pinned = pinned + 1 if abs(u_c) >= LIM.u_c_max_V else 0
        sup.filter(n, _meas(n), u_f, u_c)
        if sup.tripped:
            break
    assert sup.tripped and sup.trip.reason is TripReason.SATURATION
    assert pinned == LIM.saturation_ticks + 1  # it trips once the command has sat at the clamp too long


def test_saturation_count_restarts_when_the_command_comes_back():
    sup = _armed()
    for n in range(3 * LIM.saturation_ticks):
        sup.filter(n, _meas(n), 0.0, -100.0 if n % LIM.saturation_ticks else 0.0)
    assert not sup.tripped


def test_stuck_sensor_trips_only_when_the_command_swings():
    sup = _armed()
    for n in range(10 * LIM.stuck_ticks):  # constant reading, constant command: at rest, fine
        sup.filter(n, _meas(n, x_f=1e-6), 0.01, 0.0)
    assert not sup.tripped
    sup = _armed()
    du = 2 * LIM.stuck_du_V / LIM.stuck_ticks  # a ramp spanning 2 stuck_du_V over the window
    n = 0
    while not sup.tripped and n < 10 * LIM.stuck_ticks:
        sup.filter(n, _meas(n, x_f=1e-6), n * du, 0.0)
        n += 1
    assert sup.trip.reason is TripReason.STUCK_SENSOR
    assert sup.trip.tick == LIM.stuck_ticks + 1  # the first tick beyond the window


def test_a_moving_reading_never_trips_as_stuck():
    sup = _armed()
    for n in range(5 * LIM.stuck_ticks):
        sup.filter(n, _meas(n, x_f=n * 1.25e-9), (n % 2) * 5.0, 0.0)
    assert not sup.tripped


def test_stale_measurement_trips_as_sequence():
    sup = _armed()
    sup.filter(5, _meas(4), 0.0, 0.0)
    assert sup.trip.reason is TripReason.SEQUENCE


@pytest.mark.parametrize(("status", "missed", "reason"), [
    (int(Status.AMP_FAULT), 0, TripReason.TARGET_FAULT),
    (int(Status.STROKE_SWITCH | Status.ARMED), 0, TripReason.STROKE),
    (int(Status.WATCHDOG), 0, TripReason.DEADLINE),
    (int(Status.ARMED), LIM.max_missed_run + 1, TripReason.DEADLINE),
])
def test_target_alarms_trip(status, missed, reason):
    sup = _armed()
    sup.observe_target(0, int(Status.ARMED), LIM.max_missed_run)  # at the limit: no trip
    assert not sup.tripped
    sup.observe_target(1, status, missed)
    assert sup.trip.reason is reason and sup.trip.tick == 1


def test_a_target_that_disarms_itself_trips():
    sup = _armed()
    sup.observe_target(0, int(Status.OUTPUTS_ZEROED), 0)  # not armed yet: the ARM is on its way
    assert not sup.tripped
    sup.observe_target(1, int(Status.ARMED), 0)
    sup.observe_target(2, int(Status.OUTPUTS_ZEROED), 0)
    assert sup.trip.reason is TripReason.TARGET_FAULT


@pytest.mark.parametrize("reason", [TripReason.BAD_FRAME, TripReason.SEQUENCE, TripReason.LINK_LOST])
def test_faults_reported_from_outside_trip(reason):
    sup = _armed()
    sup.fault(reason, 42, "from the driver")
    assert sup.trip.reason is reason and sup.trip.tick == 42 and "driver" in str(sup.trip)
    assert sup.filter(43, _meas(43), 1.0, 1.0) == (0.0, 0.0)


def test_a_trip_holds_until_rearmed_and_keeps_the_first_cause():
    sup = _armed()
    sup.filter(0, _meas(0, lock_f=False), 1.0, 1.0)
    sup.fault(TripReason.LINK_LOST, 1, "later")
    for n in range(1, 50):  # the condition cleared; still zero
        assert sup.filter(n, _meas(n), 1.0, 1.0) == (0.0, 0.0)
    assert sup.trip.reason is TripReason.LOCK_LOST and len(sup.trips) == 2
    sup.arm()
    assert not sup.tripped and sup.filter(50, _meas(50), 1.0, 1.0) == (1.0, 1.0)
    assert [t.reason for t in sup.trips] == [TripReason.LOCK_LOST, TripReason.LINK_LOST]


# -- SupervisedRig around a simulated rig -------------------------------------------------------
def test_supervised_rig_must_be_reset_before_arming():
    srig = SupervisedRig(LinearRig(RIG))
    with pytest.raises(RuntimeError, match="before reset"):
        srig.arm()
    with pytest.raises(RuntimeError, match="before reset"):
        srig.step(0.0, 0.0)


def test_supervised_rig_does_not_move_unarmed():
    srig = SupervisedRig(LinearRig(RIG, noise=False))
    srig.reset()
    for _ in range(100):
        srig.step(5.0, 2.0)
    t = srig.truth
    assert (t.x_f, t.x_c, t.u_f, t.u_c) == (0.0, 0.0, 0.0, 0.0)


def test_supervised_rig_trips_on_stroke_before_the_end_stop():
    """A 0.9 V step on the fine actuator: static deflection K_af u / k = 0.56 mm; with zeta ~ 0.1
    the overshoot peaks at 0.96 mm, passing 0.9 mm at ~0.1 m/s (below the 0.4 m/s lock limit).
    The supervisor trips there (evaluation interferometer), before the end stop, at 0 V."""
    f = RIG.fine
    u = 0.9
    static = f.K_af_N_per_V * u / f.k_N_per_m
    zeta = f.c_N_s_per_m / (2 * math.sqrt(f.k_N_per_m * f.m_f_kg))
    peak = static * (1 + math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)))  # second-order step
    assert static < LIM.stroke_limit_m < peak < f.stroke_m
    inner = LinearRig(RIG, noise=False)
    srig = SupervisedRig(inner)
    srig.reset()
    srig.arm()
    with pytest.raises(TripError) as e:
        for _ in range(2000):
            srig.step(u, 0.0)
    assert e.value.trip.reason is TripReason.STROKE
    assert inner.truth.u_f == 0.0  # the last tick went out at 0 V
    assert not inner.fine_at_end_stop
    with pytest.raises(TripError):
        srig.step(u, 0.0)  # stays tripped
    assert inner.truth.u_f == 0.0


def test_supervised_rig_turns_a_rig_fault_into_a_trip():
    class Faulty(LinearRig):
        def step(self, u_f, u_c):
            if self.tick == 3:
                raise RigFault(TripReason.LINK_LOST, self.tick, "cable pulled")
            return super().step(u_f, u_c)

    srig = SupervisedRig(Faulty(RIG))
    srig.reset()
    srig.arm()
    with pytest.raises(TripError) as e:
        for _ in range(10):
            srig.step(0.1, 0.0)
    assert e.value.trip.reason is TripReason.LINK_LOST and e.value.trip.tick == 3
    assert "cable pulled" in e.value.trip.message


def test_supervised_rig_without_raising_keeps_stepping_at_zero():
    inner = LinearRig(RIG, noise=False)
    srig = SupervisedRig(inner, raise_on_trip=False)
    srig.reset()
    srig.arm()
    srig.step(0.5, 0.0)
    srig.step(math.nan, 0.0)
    for _ in range(5):
        srig.step(0.5, 0.0)
    assert srig.supervisor.trip.reason is TripReason.NOT_FINITE and srig.supervisor.trip.tick == 1
    assert inner.truth.u_f == 0.0 and srig.tick == 7
