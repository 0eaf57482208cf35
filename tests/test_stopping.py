"""Stopping a command: real signals sent to the real command line.

SIGINT / SIGTERM end the whole command: no further run starts, the recording keeps every tick up
to the interrupt, result.json says which runs were interrupted and marks their checks "not
evaluated", the previous complete run stays in place, an armed rig is disarmed at 0 V, exit 130 /
143. SIGKILL leaves the previous complete run and a partial run clearly marked as such.

Before (measured on the same commands): SIGINT during control_comparison's first run ended only
that run; the lead-lag run started, the command exited 0 and result.json's checks of the partial
SMC run said PASS; SIGTERM killed it outright (exit -15, no result.json, the recording cut off in
OUT/NAME beside the old result.json); `fast_positioning --rig --arm` went on to Tr2 after SIGINT and
after SIGTERM left the target armed until its link watchdog fired; reproduce went on with its other
jobs; a SIGKILLed re-run left the old result.json beside a new partial recording."""

from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from cli_process import Command, free_udp_port

from dsa_mj.record import read_events, read_recording
from hw.auth import write_key_file

OLD_RUN = {"tag": "the previous complete run"}


def _previous_complete_run(out: Path, name: str) -> Path:
    """OUT/NAME as a previous complete run left it (its content is all the run folder looks at)."""
    folder = out / name
    folder.mkdir(parents=True)
    (folder / "result.json").write_text(json.dumps(OLD_RUN))
    (folder / "recording.rrd").write_bytes(b"old recording")
    return folder


def _unchanged(folder: Path) -> bool:
    return (json.loads((folder / "result.json").read_text()) == OLD_RUN
            and (folder / "recording.rrd").read_bytes() == b"old recording"
            and sorted(p.name for p in folder.iterdir()) == ["recording.rrd", "result.json"])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_the_first_run_of_control_comparison_ends_the_command(tmp_path, sig):
    out = tmp_path / "runs"
    old = _previous_complete_run(out, "control_comparison")
    cmd = Command("dsa_mj.cli", "run", "control_comparison", "--out", out)  # the full 6 s horizon
    cmd.wait_for("SMC (proposed)")
    cmd.wait_for("t = 0.50 / 6.00 s")  # half a second into the first of its two runs
    cmd.signal(sig)
    code = cmd.finish()
    err = cmd.text()
    assert code == 128 + sig  # 130 / 143
    assert err.splitlines()[-1] == f"dsa-mj: interrupted by {signal.Signals(sig).name}"
    assert "Traceback" not in err
    assert "lead-lag (benchmark)" not in err  # the second run never started
    assert _unchanged(old)  # the previous complete run stays
    kept = out / "control_comparison.interrupted"
    result = json.loads((kept / "result.json").read_text())
    assert result["status"] == "interrupted"
    assert result["interrupted"] == {"signal": signal.Signals(sig).name, "runs": ["smc"]}
    assert result["runs"] == {"smc": "interrupted", "leadlag": "not started"}
    checks = result["checks"]
    assert checks and all(c["pass"] is None and c["status"] == "not evaluated" for c in checks)
    assert (kept / "PARTIAL").is_file()  # marked, also for someone who only looks at the folder
    # every tick up to the interrupt: 0 .. N-1 without a gap, N at least the 0.5 s seen, short of 6 s
    rec = read_recording(kept)
    ticks = rec["smc/tick"]
    assert np.array_equal(ticks, np.arange(ticks.size)) and 10_000 <= ticks.size < 120_000
    assert np.all(np.isfinite(rec["smc/e"]))
    assert not any(k.startswith("leadlag/") for k in rec)
    events = [e for e in read_events(kept) if e.run == "smc"]
    assert any(e.text.startswith("interrupted") and e.tick == ticks[-1] for e in events)
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no staging folder left


def test_sigkill_mid_recording_leaves_the_previous_run_and_a_marked_partial_one(tmp_path):
    """SIGKILL: no cleanup at all. OUT/NAME is still the previous complete run; the killed run is
    a staging folder marked PARTIAL whose recording has no footer: it exports with a one-line
    warning; the next run of NAME removes it and replaces OUT/NAME whole."""
    out = tmp_path / "runs"
    old = _previous_complete_run(out, "control_comparison")
    cmd = Command("dsa_mj.cli", "run", "control_comparison", "--out", out)
    cmd.wait_for("t = 3.00 / 6.00 s")  # recording blocks (1 s of ticks each) have gone to the file
    cmd.signal(signal.SIGKILL)
    assert cmd.finish() == -signal.SIGKILL
    assert _unchanged(old)
    (partial,) = [p for p in out.iterdir() if p.name.startswith(".control_comparison.partial-")]
    assert (partial / "PARTIAL").is_file() and not (partial / "result.json").exists()
    export = Command("dsa_mj.cli", "export", partial, "--output", tmp_path / "killed.npz")
    assert export.finish() == 0, export.text()
    warning = [line for line in export.lines["err"] if line.startswith("export: warning:")]
    assert len(warning) == 1 and "Traceback" not in export.text(), export.text()
    assert "no footer" in warning[0] and "smc: ticks 0-" in warning[0], warning
    data = np.load(tmp_path / "killed.npz")
    ticks = data["smc/tick"]
    assert ticks.size >= 20_000 and np.array_equal(ticks, np.arange(ticks.size)), (ticks.size, warning)
    rerun = Command("dsa_mj.cli", "run", "control_comparison", "--smoke", "--rerun", "off", "--quiet",
                    "--out", out)
    assert rerun.finish() == 0, rerun.text()
    assert sorted(p.name for p in out.iterdir()) == ["control_comparison"]  # partial gone, no lock left
    assert json.loads((out / "control_comparison" / "result.json").read_text())["status"] == "complete"


def _emulator(tmp_path: Path) -> tuple[Command, str]:
    port = free_udp_port()
    write_key_file(tmp_path / "rig.key")
    em = Command("dsa_mj.cli", "rig", "emulate", "--plant", "linear", "--port", port, "--mode", "lockstep",
                 "--key", tmp_path / "rig.key", "--stats-json")
    em.wait_for("listening", stream="out")
    return em, f"127.0.0.1:{port}"


def test_sigterm_during_tr1_on_an_armed_rig_disarms_it_and_tr2_never_starts(tmp_path):
    em, address = _emulator(tmp_path)
    try:
        cmd = Command("dsa_mj.cli", "run", "fast_positioning", "--rig", address, "--arm",
                      "--rig-timeout", "2", "--rig-key", tmp_path / "rig.key", "--rerun", "off",
                      "--out", tmp_path / "runs")
        cmd.wait_for("Tr1:")
        cmd.wait_for("t = 0.50 / ")  # in Tr1, armed and moving
        cmd.signal(signal.SIGTERM)
        code = cmd.finish()
    finally:
        cmd.kill()
        em.signal(signal.SIGTERM)
    assert em.finish() == 0
    stats = json.loads(em.lines["out"][-1])
    err = cmd.text()
    assert code == 143 and "Traceback" not in err
    assert "Tr2:" not in err  # Tr2 never started
    assert stats["sessions"] == 1  # ... not even its RESET reached the rig
    assert stats["armed"] is False and stats["applied_V"] == [0.0, 0.0]  # disarmed at 0 V ...
    assert stats["link_watchdog"] == 0  # ... by the host, not by the target's watchdog
    result = json.loads((tmp_path / "runs" / "fast_positioning.interrupted" / "result.json").read_text())
    assert result["runs"] == {"tr1": "interrupted", "tr2": "not started"}


def _children(pid: int) -> set[int]:
    """The processes whose parent is ``pid`` (Linux /proc)."""
    kids = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.add(int(stat.parent.name))
    return kids


def _gone(pid: int, timeout_s: float = 10.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def _running_job(out: Path, timeout_s: float = 120.0) -> None:
    """Wait until a job's run has started on a worker (its staging folder is there)."""
    t_end = time.monotonic() + timeout_s
    while not (out.is_dir() and any(".partial-" in p.name for p in out.iterdir())):
        assert time.monotonic() < t_end, "no job started"
        time.sleep(0.05)
    time.sleep(0.3)  # into its run


def test_sigterm_stops_reproduce_its_workers_and_every_job_not_started(tmp_path):
    out = tmp_path / "repro"
    cmd = Command("dsa_mj.cli", "reproduce", "--smoke", "--rerun", "off", "--out", out)
    line = cmd.wait_for("runs in 2 processes")
    n_jobs = int(line.split("]")[1].split()[0])
    _running_job(out)
    workers = _children(cmd.proc.pid)
    cmd.signal(signal.SIGTERM)
    code = cmd.finish()
    err = cmd.text()
    assert code == 143 and "Traceback" not in err, err[-3000:]
    assert workers and all(_gone(pid) for pid in workers)  # no run goes on
    stop = re.search(r"interrupted by SIGTERM: stopping (\d+) run\(s\) handed to the workers, "
                     r"(\d+) not started", err)
    handed, not_started = int(stop[1]), int(stop[2])
    ended = dict(re.findall(r"\d+/\d+ (\w+) \(seed 0\): (.*) \(", err))  # job -> how it ended
    interrupted = {name for name, how in ended.items() if how == "interrupted (SIGTERM)"}
    done = {name for name, how in ended.items() if how == "ok"}  # finished before the signal
    # a job handed to a worker that had not begun it yet ends "not started" (it never ran)
    unstarted = {name for name, how in ended.items() if how == "not started"}
    assert 1 <= len(interrupted) and len(interrupted | unstarted) == handed <= 2
    assert len(ended) == len(interrupted | done | unstarted)
    assert len(done) + handed + not_started == n_jobs  # after the signal no job started
    folders = {p.name for p in out.iterdir() if p.is_dir()}
    assert folders == done | {f"{name}.interrupted" for name in interrupted}
    for name in interrupted:
        result = json.loads((out / f"{name}.interrupted" / "result.json").read_text())
        assert result["status"] == "interrupted"
    report = json.loads((out / "report.json").read_text())
    for row in report["rows"]:
        if row["experiment"] == "design":
            assert row["status"] == "agrees"  # the design's row, computed in the process
        elif row["experiment"] not in done:  # interrupted, or never started
            assert row["status"] == "not evaluated (interrupted)" and row["passed"] is None, row
    assert "not evaluated (interrupted)" in (out / "report.md").read_text()
    assert not (out / "reproduce.lock").exists()


def test_a_killed_reproduce_leaves_no_worker_running(tmp_path):
    """SIGKILL of reproduce: its worker processes lose their scheduler (in the killed process)
    and exit; their runs are left as staging folders marked PARTIAL (no cleanup ran), never as a
    complete-looking OUT/NAME. Before: nothing marked a run folder partial."""
    out = tmp_path / "repro"
    cmd = Command("dsa_mj.cli", "reproduce", "--smoke", "--rerun", "off", "--out", out)
    cmd.wait_for("runs in 2 processes")
    _running_job(out)
    workers = _children(cmd.proc.pid)
    cmd.signal(signal.SIGKILL)
    assert cmd.proc.wait(timeout=30) == -signal.SIGKILL
    assert workers and all(_gone(pid, timeout_s=30.0) for pid in workers)
    partial = [p for p in out.iterdir() if ".partial-" in p.name]
    assert partial and all((p / "PARTIAL").is_file() and not (p / "result.json").exists() for p in partial)
    for p in out.iterdir():  # whatever is complete finished before the kill
        if p.is_dir() and not p.name.startswith("."):
            assert json.loads((p / "result.json").read_text())["status"] == "complete"
