"""``run_loop`` disarms what it armed, at 0 V, on every way out, read on the
target's side: the rig emulator in lock-step (in this process, its own thread) behind the UDP
driver and the safety supervisor.

Before: the loop armed the rig and left it so. After a controller exception or an interrupt the
target kept applying the last command until the host closed the rig (a caller that did not, or
could not, left it to the target's link watchdog, 1 s later), so these tests failed: the
emulator was still armed, applying the last command, when the loop had returned or raised."""

from __future__ import annotations

import signal
from time import perf_counter, sleep

import pytest

from dsa_mj.loop import LoopLimits, StopReason, run_loop
from dsa_mj.params import RigParams
from dsa_mj.runtime.interrupts import Interrupted, Interrupts
from dsa_mj.sim.linear_rig import LinearRig
from dsa_mj.trajectory.moves import tr2
from hw.driver import UdpRig
from hw.emulator import Emulator
from hw.safety import SupervisedRig

RIG = RigParams.default()
COMMAND = (0.3, 0.2)  # V: what the controller asks for every tick (well inside the limits)
FAIL_AT = 200  # the tick whose step fails
HOLD = tr2(t0_s=10.0)  # r = 0 throughout the short runs below


class Scripted:
    """A controller that commands COMMAND and, at tick ``fail_at``, raises ``error`` (if any)."""

    r_c = sigma = xhat_c = 0.0

    def __init__(self, error: BaseException | None = None, fail_at: int = FAIL_AT, on_fail=None):
        self.error, self.fail_at, self.on_fail, self.n = error, fail_at, on_fail, 0

    def reset(self, x_f0: float = 0.0) -> None:
        self.n = 0

    def step(self, x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
        if self.n == self.fail_at:
            if self.on_fail is not None:
                self.on_fail()
            if self.error is not None:
                raise self.error
        self.n += 1
        return COMMAND


def _disarmed_within(em: Emulator, timeout_s: float = 0.2) -> bool:
    """The target is disarmed at 0 V within ``timeout_s`` (well below its 1 s link watchdog)."""
    t_end = perf_counter() + timeout_s
    while perf_counter() < t_end:
        if not em.armed and em.applied == (0.0, 0.0):
            return True
        sleep(1e-3)
    return False


_OPEN: list[SupervisedRig] = []  # closed after each test: closing disarms, so only after the checks


def _run(em: Emulator, controller: Scripted, duration_s: float = 0.05):
    rig = SupervisedRig(UdpRig(*em.address, key=em.key, params=RIG, allow_arm=True, timeout_s=2.0))
    _OPEN.append(rig)
    return run_loop(rig, controller, HOLD, duration_s, LoopLimits.from_rig(RIG), arm=True)


@pytest.fixture
def emulator():
    with Emulator(LinearRig(RIG, seed=3), mode="lockstep") as em:
        yield em
        while _OPEN:
            _OPEN.pop().close()


def _armed_at_fail(em: Emulator, seen: list) -> None:
    seen.append((em.armed, em.applied, em.tick))


def test_a_controller_exception_leaves_the_target_disarmed_at_0v(emulator):
    seen: list = []
    ctrl = Scripted(RuntimeError("controller bug"), on_fail=lambda: _armed_at_fail(emulator, seen))
    with pytest.raises(RuntimeError, match="controller bug"):
        _run(emulator, ctrl)
    assert seen == [(True, COMMAND, FAIL_AT)]  # it was armed and applying the command when it failed
    assert _disarmed_within(emulator)
    assert emulator.tick - FAIL_AT <= 1  # within a tick: the DISARM went out of sequence, at once
    assert emulator.stats.link_watchdog == 0  # the host disarmed it, not the target's watchdog


def test_an_interrupt_leaves_the_target_disarmed_at_0v(emulator):
    seen: list = []
    ctrl = Scripted(KeyboardInterrupt(), on_fail=lambda: _armed_at_fail(emulator, seen))
    res = _run(emulator, ctrl)
    assert res.reason is StopReason.INTERRUPTED and res.ticks == FAIL_AT
    assert seen == [(True, COMMAND, FAIL_AT)]
    assert _disarmed_within(emulator) and emulator.tick - FAIL_AT <= 1
    assert emulator.stats.link_watchdog == 0


def test_a_real_signal_mid_run_stops_between_ticks_and_disarms(emulator):
    """SIGTERM (held while the loop runs, asked for before each tick): the run stops
    "interrupted" at the next tick, the target is disarmed, and no further run starts."""
    with Interrupts() as interrupts:
        ctrl = Scripted(fail_at=FAIL_AT, on_fail=lambda: signal.raise_signal(signal.SIGTERM))
        res = _run(emulator, ctrl)
        assert interrupts.signum == signal.SIGTERM
        assert res.reason is StopReason.INTERRUPTED and res.ticks == FAIL_AT + 1  # tick FAIL_AT completed
        assert _disarmed_within(emulator) and emulator.stats.link_watchdog == 0
        ticks = emulator.tick
        with pytest.raises(Interrupted):  # no further run starts: not even the RESET goes out
            _run(emulator, Scripted())
        assert emulator.tick == ticks and emulator.stats.sessions == 1


def test_a_completed_run_leaves_the_target_disarmed_too(emulator):
    res = _run(emulator, Scripted(fail_at=-1), duration_s=0.02)
    assert res.reason is StopReason.COMPLETED
    assert _disarmed_within(emulator) and emulator.stats.link_watchdog == 0
