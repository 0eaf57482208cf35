"""SIGINT and SIGTERM end the whole command, with real signals sent to child
processes.

Before: SIGTERM killed a command outright (no cleanup: exit status -15, an armed rig left holding
its command); SIGINT ended only the run in progress, because the loop catches KeyboardInterrupt
as an "interrupted" stop, and the next run started (control_comparison, fast_positioning --rig).
dsa_mj.runtime.interrupts did not exist, so these tests fail there."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from dsa_mj.runtime.interrupts import (
    EXIT_CODES,
    Interrupted,
    Interrupts,
    exit_code_for,
    interrupt_requested,
    shielded,
)

# A long command of several runs. Each run works until interrupted, catches the KeyboardInterrupt
# itself (as run_loop does: "interrupted" is a stop reason) and returns; the command asks
# interrupt_requested() before starting the next one.
COMMAND = r"""
import sys, time
from dsa_mj.runtime.interrupts import interrupt_requested, run_command, shielded

def one_run(k):
    try:
        print(f"run {k} started", flush=True)
        t_end = time.monotonic() + 20.0
        while time.monotonic() < t_end:
            sum(range(1000))  # busy, in the interpreter
        return "completed"
    except KeyboardInterrupt:
        with shielded():  # cleanup that must not be cut short (disarm, close the recording)
            print(f"run {k} cleanup", flush=True)
            time.sleep(float(sys.argv[1]))
            print(f"run {k} cleanup done", flush=True)
        return "interrupted"

def main():
    for k in range(3):
        if interrupt_requested():
            print("no further run", flush=True)
            break
        print(f"run {k}: {one_run(k)}", flush=True)
    return 0

sys.exit(run_command(main))
"""


def _sigint_default() -> None:
    """In a child before it runs: SIGINT's default disposition, also when the suite was started
    with SIGINT ignored (``trap "" INT``), which the child would otherwise keep."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _sigint_ignored() -> None:
    """In a child before it runs: SIGINT ignored, as in a background job of a script or ``nohup``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _command(cleanup_s: float = 0.0, started=_sigint_default) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", COMMAND, str(cleanup_s)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=os.environ.copy(), preexec_fn=started)


@pytest.fixture
def sigint_handled():
    """Python's own SIGINT handler for the test (the suite may run with SIGINT ignored), restored after."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


@pytest.fixture
def sigint_ignored():
    """SIGINT ignored for the test, as if the suite were started with ``trap "" INT``; restored after."""
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    yield
    signal.signal(signal.SIGINT, before)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_the_whole_command_with_its_exit_code(sig):
    p = _command()
    assert p.stdout.readline().strip() == "run 0 started"
    p.send_signal(sig)
    out, err = p.communicate(timeout=30)
    assert p.returncode == EXIT_CODES[sig] == 128 + sig  # 130 / 143, an exit status, not a kill
    assert out.splitlines() == ["run 0 cleanup", "run 0 cleanup done", "run 0: interrupted", "no further run"]
    assert err == f"dsa-mj: interrupted by {signal.Signals(sig).name}\n"  # one line, no traceback


def test_a_command_started_with_sigint_ignored_keeps_it_ignored():
    """A background job of a script, ``nohup``, ``trap "" INT``: SIGINT is ignored when the command
    starts, and it stays so (POSIX); SIGTERM still ends it as always."""
    p = _command(started=_sigint_ignored)
    assert p.stdout.readline().strip() == "run 0 started"
    p.send_signal(signal.SIGINT)
    try:
        p.wait(timeout=0.5)
    except subprocess.TimeoutExpired:
        pass
    assert p.poll() is None  # goes on
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 143 and out.splitlines()[:2] == ["run 0 cleanup", "run 0 cleanup done"]
    assert err == "dsa-mj: interrupted by SIGTERM\n"


def test_an_inherited_sig_ign_is_kept_in_and_after_a_block(sigint_ignored):
    with Interrupts() as interrupts:
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        signal.raise_signal(signal.SIGINT)  # nothing happens
        with shielded():
            signal.raise_signal(signal.SIGINT)
        assert not interrupts.requested
        assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL  # handled as always
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_a_second_signal_does_not_cut_the_cleanup_short():
    """SIGTERM during the shielded cleanup of a SIGINT: the cleanup finishes and the run ends as
    interrupted (the command is stopping already); the exit code is the first signal's."""
    p = _command(cleanup_s=0.5)
    assert p.stdout.readline().strip() == "run 0 started"
    p.send_signal(signal.SIGINT)
    assert p.stdout.readline().strip() == "run 0 cleanup"
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=30)
    assert out.splitlines() == ["run 0 cleanup done", "run 0: interrupted", "no further run"]
    assert p.returncode == 130 and "Traceback" not in err


def test_sigterm_without_the_handlers_kills_outright():
    """The behaviour the module changes, shown on the same command without it: no cleanup line."""
    code = COMMAND.replace("sys.exit(run_command(main))", "sys.exit(main())").replace(
        "with shielded():", "if True:")
    p = subprocess.Popen([sys.executable, "-c", code, "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=os.environ.copy())
    assert p.stdout.readline().strip() == "run 0 started"
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=30)
    assert p.returncode == -signal.SIGTERM and out == ""


def test_handlers_are_restored_and_state_is_shared_by_nested_blocks(sigint_handled):
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with Interrupts() as outer:
        assert not outer.requested and outer.exit_code is None and not interrupt_requested()
        with Interrupts() as inner:
            assert inner is outer
            with pytest.raises(Interrupted) as e:
                signal.raise_signal(signal.SIGTERM)
            assert e.value.signum == signal.SIGTERM and e.value.exit_code == 143
        assert outer.requested and interrupt_requested() and outer.exit_code == 143
        with pytest.raises(Interrupted, match="SIGTERM"):
            outer.check()
        assert signal.getsignal(signal.SIGINT) is not before[signal.SIGINT]  # still installed
    assert {s: signal.getsignal(s) for s in before} == before and not interrupt_requested()
    assert exit_code_for(signal.SIGINT) == 130


def test_shielded_holds_a_signal_outside_an_interrupts_block_too(sigint_handled):
    ran = []
    with pytest.raises(Interrupted) as e:
        with shielded():
            signal.raise_signal(signal.SIGINT)
            ran.append("after the signal")
    assert ran == ["after the signal"] and e.value.signum == signal.SIGINT
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_an_interrupt_held_during_a_failing_cleanup_still_wins():
    with Interrupts(), pytest.raises(Interrupted) as e, shielded():
        signal.raise_signal(signal.SIGTERM)
        raise OSError("the link is gone")
    assert isinstance(e.value.__cause__, OSError)


def test_a_stop_requested_without_a_signal_stops_a_loop_in_another_thread():
    """What reproduce does in a dask worker, whose task runs in a thread no signal reaches: the
    loop polls the request before each tick and stops "interrupted"; nothing further starts."""
    import threading

    from dsa_mj.loop import LoopLimits, StopReason, run_loop
    from dsa_mj.params import RigParams
    from dsa_mj.runtime.interrupts import check_interrupt, request_stop
    from dsa_mj.sim.plant import Plant
    from dsa_mj.trajectory.moves import tr2

    rig = RigParams.default()

    class Holding:
        r_c = sigma = xhat_c = 0.0
        n = 0

        def reset(self, x_f0=0.0):
            self.n = 0

        def step(self, x_f, r, r_d, r_dd):
            self.n += 1
            if self.n == 100:
                request_stop(signal.SIGTERM)
            return 0.0, 0.0

    out = {}

    def work():
        out["result"] = run_loop(Plant(rig, seed=0), Holding(), tr2(t0_s=1.0), 0.02, LoopLimits.from_rig(rig),
                                 engine="python")
        try:
            check_interrupt()
        except Interrupted as e:
            out["next"] = e.signum

    try:
        t = threading.Thread(target=work)
        t.start()
        t.join(timeout=60)
        assert out["result"].reason is StopReason.INTERRUPTED and out["result"].ticks == 100
        assert out["next"] == signal.SIGTERM and interrupt_requested()
    finally:
        request_stop(None)
    assert not interrupt_requested()


def test_an_interrupt_listener_hears_a_signal_the_moment_it_arrives_and_a_stop_request(sigint_handled):
    """on_interrupt: the callback runs in the signal handler (before the shield holds the signal),
    and for a stop another thread requests; not after its block."""
    from dsa_mj.runtime.interrupts import on_interrupt, request_stop

    heard = []
    with pytest.raises(Interrupted), shielded(), on_interrupt(heard.append):
        signal.raise_signal(signal.SIGINT)
        assert heard == [signal.SIGINT]  # held by the shield, heard already
    try:
        with on_interrupt(heard.append):
            request_stop(signal.SIGTERM)
        request_stop(signal.SIGTERM)  # outside the block: not heard
    finally:
        request_stop(None)
    assert heard == [signal.SIGINT, signal.SIGTERM]
