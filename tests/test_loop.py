"""dsa_mj.loop: the timing contract, the stop reasons, determinism, and that every tick is kept."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from dsa_mj.control.dsa import DSAController
from dsa_mj.design import make_design
from dsa_mj.loop import CHUNK, SIGNALS, LoopLimits, StopReason, run_loop
from dsa_mj.params import RigParams
from dsa_mj.rig import Measurement
from dsa_mj.sim.plant import Plant, PlantOptions
from dsa_mj.trajectory.moves import minimum_jerk, tr1

RIG = RigParams.default()
LIMITS = LoopLimits.from_rig(RIG)
FS = RIG.fs_hz
IDEAL = PlantOptions(floor=False, sensor_noise=False, quantise=False)


class FakeRig:
    """A rig whose measurement is a known function of the tick: x_f[n] = y0 + n * 1e-9 m.

    It logs every command it receives with the tick it was applied at; faults can be injected at
    a given tick (NaN measurement, lock loss, end stop).
    """

    fs = FS

    def __init__(self, nan_at: int | None = None, lock_lost_at: int | None = None,
                 end_stop_at: int | None = None):
        self.nan_at, self.lock_lost_at, self.end_stop_at = nan_at, lock_lost_at, end_stop_at
        self.tick = 0
        self.applied: list[tuple[int, float, float]] = []
        self.y0 = 0.0

    def _measure(self) -> Measurement:
        n = self.tick
        x_f = math.nan if n == self.nan_at else self.y0 + n * 1e-9
        lock = self.lock_lost_at is None or n < self.lock_lost_at
        return Measurement(tick=n, x_f=x_f, x_c=self.y0, lock_f=lock, lock_c=True)

    def reset(self, x_c0: float = 0.0) -> Measurement:
        self.tick, self.y0, self.applied = 0, x_c0, []
        return self._measure()

    def step(self, u_f: float, u_c: float) -> Measurement:
        self.applied.append((self.tick, u_f, u_c))  # u[n] held over [n Ts, (n+1) Ts)
        self.tick += 1
        return self._measure()

    @property
    def fine_at_end_stop(self) -> bool:
        return self.end_stop_at is not None and self.tick >= self.end_stop_at

    def rehome(self) -> None:
        pass

    def close(self) -> None:
        pass


class EchoController:
    """u_f[n] = 2 y[n] + r[n], u_c[n] = a constant: the command reveals which sample it came from."""

    def __init__(self, u_c: float = 0.0, raise_at: int | None = None, exc: type[BaseException] = ValueError):
        self.u_c, self.raise_at, self.exc = u_c, raise_at, exc
        self.r_c = self.sigma = self.xhat_c = 0.0
        self.seen: list[tuple[float, float]] = []

    def reset(self, x_f0: float = 0.0) -> None:
        self.seen = []

    def step(self, x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
        if len(self.seen) == self.raise_at:
            raise self.exc("injected")
        if not math.isfinite(x_f):
            raise ValueError(f"non-finite x_f {x_f!r}")
        self.seen.append((x_f, r))
        return 2.0 * x_f + r, self.u_c


class ListRecorder:
    def __init__(self):
        self.ticks: list[int] = []
        self.rows: list[tuple] = []

    def append(self, tick: int, row: tuple) -> None:
        self.ticks.append(tick)
        self.rows.append(row)


class TripAt:
    """A supervisor stub that zeroes the command and trips at tick ``k``."""

    def __init__(self, k: int):
        self.k, self.tripped, self.trip = k, False, ""

    def filter(self, n: int, y: Measurement, u_f: float, u_c: float) -> tuple[float, float]:
        if n >= self.k:
            self.tripped, self.trip = True, f"stub trip at {n}"
            return 0.0, 0.0
        return u_f, u_c


def _assert_kept(res, rec: ListRecorder) -> None:
    """Every tick up to the stop is in the arrays and in the recorder, in order and identical."""
    assert rec.ticks == list(range(res.ticks))
    for name in SIGNALS:
        assert res[name].shape == (res.ticks,)
    rows = np.array(rec.rows, dtype=float).T
    for i, name in enumerate(SIGNALS):
        np.testing.assert_array_equal(res[name], rows[i])


TRAJ = minimum_jerk(distance_m=1e-3, duration_s=0.01, t0_s=0.002)


def test_timing_contract_fake_rig_command_from_same_tick_sample_held_one_tick():
    rig, ctrl, rec = FakeRig(), EchoController(u_c=0.25), ListRecorder()
    res = run_loop(rig, ctrl, TRAJ, 0.02, LIMITS, recorder=rec)
    n = res.ticks
    assert res.completed and n == round(0.02 * FS) == len(rig.applied)
    ticks = np.arange(n)
    y = ticks * 1e-9  # the fake rig's y[n]
    r = TRAJ.evaluate(ticks / FS)[0]  # r at t = n Ts from the integer tick
    np.testing.assert_array_equal(res["x_f_meas"], y)
    np.testing.assert_array_equal(res["r"], r)
    np.testing.assert_array_equal(res["e"], r - y)
    applied = np.array(rig.applied)
    np.testing.assert_array_equal(applied[:, 0], ticks)  # u[n] reaches the rig at tick n ...
    np.testing.assert_array_equal(applied[:, 1], 2 * y + r)  # ... and is computed from y[n], r[n]
    np.testing.assert_array_equal(res["u_f"], applied[:, 1])  # the recorded u[n] is what was applied
    np.testing.assert_array_equal(res["u_c"], applied[:, 2])
    np.testing.assert_array_equal(res.t, ticks / FS)
    _assert_kept(res, rec)


@pytest.mark.parametrize("delay_ticks", [0.0, 0.5])
def test_timing_contract_plant_a_step_at_tick_k_first_shows_in_y_k_plus_1(delay_ticks):
    """u[k] is applied at k Ts + d. MuJoCo's Euler step computes the coil force from the activation
    (the coil lag's state) before integrating it, so a control change becomes force one physics step
    (Ts/2) later: at k Ts + Ts/2 for d = 0 (the lens has moved by y[k+1]), at (k+1) Ts for the
    default d = Ts/2 (it moves from y[k+2] on; y[k+1] is not yet affected)."""
    k = 40

    class StepAtK(EchoController):
        def step(self, x_f, r, r_d, r_dd):
            self.seen.append((x_f, r))
            return (1.0 if len(self.seen) > k else 0.0), 0.0

    rig = replace(RIG, delay_ticks=delay_ticks)
    assert rig.substeps == 2
    plant = Plant(rig, seed=0, options=IDEAL)
    res = run_loop(plant, StepAtK(), minimum_jerk(distance_m=0.0 + 1e-12, duration_s=1.0, t0_s=1.0),
                   0.005, LIMITS, x_c0=0.0)
    x = res["x_f_meas"]
    assert res["u_f"][k] == 1.0 and res["u_f"][k - 1] == 0.0
    first = k + 1 if delay_ticks == 0.0 else k + 2  # the first y the held u[k] has moved
    np.testing.assert_array_equal(x[:first], np.full(first, x[0]))  # not yet affected
    assert x[first] > x[0]


def test_end_stop_stops_the_loop_on_the_plant_and_keeps_every_tick():
    f = RIG.fine
    u_push = 2 * f.k_N_per_m * f.stroke_m / f.K_af_N_per_V  # static deflection 2 mm: twice the stroke

    class PushFine(EchoController):
        def step(self, x_f, r, r_d, r_dd):
            self.seen.append((x_f, r))
            return u_push, 0.0

    plant, rec = Plant(RIG, seed=0), ListRecorder()
    res = run_loop(plant, PushFine(), TRAJ, 0.05, LIMITS, recorder=rec)
    assert res.reason is StopReason.END_STOP
    # undamped step response x = 2 d (1 - cos w t) reaches the stroke d at w t = pi / 3
    t_hit = (math.pi / 3) / math.sqrt(f.k_N_per_m / f.m_f_kg)
    assert res.ticks / FS == pytest.approx(t_hit, rel=0.1)
    assert np.isfinite(res["x_f"]).all()
    _assert_kept(res, rec)


def test_end_stop_flag_of_a_fake_rig():
    rig, rec = FakeRig(end_stop_at=7), ListRecorder()
    res = run_loop(rig, EchoController(), TRAJ, 0.01, LIMITS, recorder=rec)
    assert res.reason is StopReason.END_STOP and res.ticks == 7 and "tick 7" in res.message
    _assert_kept(res, rec)


def test_lock_loss_stops_before_using_the_lost_sample():
    rig, rec = FakeRig(lock_lost_at=12), ListRecorder()
    ctrl = EchoController()
    res = run_loop(rig, ctrl, TRAJ, 0.01, LIMITS, recorder=rec)
    assert res.reason is StopReason.LOCK_LOSS and res.ticks == 12
    assert len(ctrl.seen) == 12  # the controller never saw the sample taken after lock was lost
    _assert_kept(res, rec)


def test_force_saturation_stops_after_the_allowed_time():
    limits = LoopLimits.from_rig(RIG, saturation_s=1e-3)
    u_sat = RIG.coarse.F_max_N / RIG.coarse.K_ac_N_per_V
    rig, rec = FakeRig(), ListRecorder()
    res = run_loop(rig, EchoController(u_c=u_sat), TRAJ, 0.01, limits, recorder=rec)
    allowed = round(1e-3 * FS)
    assert res.reason is StopReason.FORCE_SATURATION
    assert res.ticks == allowed + 1  # the tick that exceeded the bound is recorded, not applied
    assert len(rig.applied) == allowed
    _assert_kept(res, rec)
    # just below the limit the run completes
    res2 = run_loop(FakeRig(), EchoController(u_c=0.999 * u_sat), TRAJ, 0.01, limits)
    assert res2.completed


def test_controller_value_error_on_nan_stops_cleanly_real_controller():
    rig, rec = FakeRig(nan_at=9), ListRecorder()
    ctrl = DSAController(make_design())
    res = run_loop(rig, ctrl, TRAJ, 0.01, LIMITS, recorder=rec)
    assert res.reason is StopReason.NON_FINITE and "not finite" in res.message
    assert res.ticks == 9 and len(rig.applied) == 9
    assert np.isfinite(res["u_f"]).all() and np.isfinite(res["u_c"]).all()
    _assert_kept(res, rec)


def test_supervisor_trip_zeroes_the_command_reaching_the_rig_and_stops():
    rig, rec = FakeRig(), ListRecorder()
    res = run_loop(rig, EchoController(u_c=0.3), TRAJ, 0.01, LIMITS, recorder=rec, supervisor=TripAt(15))
    assert res.reason is StopReason.SUPERVISOR_TRIP and "stub trip at 15" in res.message
    assert res.ticks == 16 and rig.applied[-1] == (15, 0.0, 0.0)
    np.testing.assert_array_equal(res["supervisor_ok"], [1.0] * 15 + [0.0])
    _assert_kept(res, rec)


def test_every_tick_kept_across_the_chunk_boundary():
    k = CHUNK + 5
    rig, rec = FakeRig(), ListRecorder()
    res = run_loop(rig, EchoController(), tr1(), (CHUNK + 100) / FS, LIMITS, recorder=rec,
                   supervisor=TripAt(k))
    assert res.ticks == k + 1
    np.testing.assert_array_equal(res["x_f_meas"], np.arange(k + 1) * 1e-9)
    _assert_kept(res, rec)


def test_interrupt_is_a_clean_stop():
    rig = FakeRig()
    res = run_loop(rig, EchoController(raise_at=5, exc=KeyboardInterrupt), TRAJ, 0.01, LIMITS)
    assert res.reason is StopReason.INTERRUPTED and res.ticks == 5


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_bad_duration_is_rejected(bad):
    with pytest.raises(ValueError, match="duration_s"):
        run_loop(FakeRig(), EchoController(), TRAJ, bad, LIMITS)


def test_identical_seeds_identical_traces_on_the_plant():
    traj = tr1(t0_s=0.0)

    def once(seed: int):
        return run_loop(Plant(RIG, seed=seed), DSAController(make_design()), traj, 0.03, LIMITS)

    a, b, c = once(3), once(3), once(4)
    assert a.completed and b.completed
    for name in SIGNALS:
        np.testing.assert_array_equal(a[name], b[name])
    assert not np.array_equal(a["x_f_meas"], c["x_f_meas"])
