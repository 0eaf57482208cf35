"""`dsa-mj rig check-host` (dsa_mj/cli/check_host.py) and the floor it measures (hw/pingpong.py):
the host's facts read from fake /sys and /proc trees (missing entries read "unknown"), the verdict
against its declared thresholds, a short real round trip, and bad input refused in one line."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys

import numpy as np
import pytest

import hw.pingpong
from dsa_mj.cli import check_host as ch
from dsa_mj.cli import main as cli
from hw.pingpong import RoundTrip, measure_round_trip, summarize
from hw.safety import MAX_MISSED_RUN

FS = 20e3  # the rig's rate (models/dsa.xml), Hz
DEADLINE, STUDY = 25e-6, 45e-6  # Ts / 2 and 0.9 Ts at 20 kHz, s


def _tree(root, files: dict[str, str]) -> ch.HostRoots:
    """A fake host: ``files`` {"sys/kernel/realtime": "1\\n", "proc/cmdline": ..., ...} under ``root``."""
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    (root / "sys").mkdir(exist_ok=True)
    (root / "proc").mkdir(exist_ok=True)
    return ch.HostRoots(sys=root / "sys", proc=root / "proc")


GRANTED = ch.SchedulingProbe("ok (priority 50)", "ok", "99", "unlimited")
REFUSED = ch.SchedulingProbe("not permitted (Operation not permitted)",
                             "not permitted (Cannot allocate memory)", "0", "8388608")

LAB = {  # a host prepared as docs/hardware.md asks
    "sys/kernel/realtime": "1\n",
    "sys/devices/system/cpu/isolated": "3\n",
    "proc/cmdline": "BOOT_IMAGE=/vmlinuz root=/dev/sda1 isolcpus=3 nohz_full=3 rcu_nocbs=3\n",
    "proc/sys/kernel/sched_rt_runtime_us": "-1\n",
    "proc/sys/kernel/sched_rt_period_us": "1000000\n",
    "proc/self/timerslack_ns": "1\n",
    **{f"sys/devices/system/cpu/cpu{i}/cpufreq/scaling_governor": "performance\n" for i in range(4)},
}
VM = {  # this project's machine: a VM without cpufreq
    "sys/devices/system/cpu/isolated": "\n",
    "proc/cmdline": "console=ttyS0 quiet reboot=k panic=1\n",
    "proc/sys/kernel/sched_rt_runtime_us": "950000\n",
    "proc/sys/kernel/sched_rt_period_us": "1000000\n",
    "proc/self/timerslack_ns": "50000\n",
}


def _by_name(report: ch.HostReport) -> dict[str, ch.Finding]:
    return {f.name: f for f in report.findings}


def test_a_lab_host_reads_ready_in_every_finding(tmp_path):
    roots = _tree(tmp_path, LAB)
    found = _by_name(ch.read_host(roots, uname_version="#1 SMP PREEMPT_RT Mon", cpu_count=4, usable_cpus=4,
                                  scheduling_probe=lambda: GRANTED))
    assert {n: f.ok for n, f in found.items()} == {
        "real-time kernel": True, "isolated cores": True, "CPUs": True, "scheduling permission": True,
        "RT throttling": True, "CPU frequency governor": True, "timer slack": True}
    assert found["isolated cores"].value == "cpus 3 (isolcpus=3, nohz_full=3)"
    assert found["CPU frequency governor"].value == "performance (4 CPUs)"
    assert found["RT throttling"].value == "off"
    assert found["timer slack"].value == "1 ns"
    assert ch.rt_pause_s(roots) == 0.0


def test_a_vm_reads_what_it_lacks(tmp_path):
    roots = _tree(tmp_path, VM)
    found = _by_name(ch.read_host(roots, uname_version="#1 SMP PREEMPT_DYNAMIC @0", cpu_count=2,
                                  usable_cpus=2, scheduling_probe=lambda: REFUSED))
    assert found["real-time kernel"].ok is False and "PREEMPT_DYNAMIC" in found["real-time kernel"].value
    assert (found["isolated cores"].value, found["isolated cores"].ok) == ("none", False)
    assert found["scheduling permission"].ok is False
    assert "limits.conf" in found["scheduling permission"].meaning
    assert "RLIMIT_RTPRIO 0" in found["scheduling permission"].value
    assert (found["RT throttling"].value, found["RT throttling"].ok) == ("on: 950 ms of every 1000 ms", False)
    assert "50 ms" in found["RT throttling"].meaning and "1000 ticks" in found["RT throttling"].meaning
    assert math.isclose(ch.rt_pause_s(roots), 0.05)
    assert (found["CPU frequency governor"].value, found["CPU frequency governor"].ok) == (ch.UNKNOWN, None)
    assert found["timer slack"].value == "50 us"
    assert "100% of a 50 us tick" in found["timer slack"].meaning


def test_missing_or_garbled_entries_read_unknown(tmp_path):
    roots = _tree(tmp_path, {"proc/self/timerslack_ns": "\xff garbage",
                             "proc/sys/kernel/sched_rt_runtime_us": "lots"})
    (tmp_path / "sys" / "kernel" / "realtime").mkdir(parents=True)  # a folder where a file should be
    found = _by_name(ch.read_host(roots, uname_version="", scheduling_probe=None))
    for name in ("real-time kernel", "isolated cores", "scheduling permission", "RT throttling",
                 "CPU frequency governor", "timer slack"):
        assert (found[name].value, found[name].ok) == (ch.UNKNOWN, None), name
    assert (ch.cpus(None, None).value, ch.cpus(None, None).ok) == (ch.UNKNOWN, None)
    assert ch.rt_pause_s(roots) is None
    assert json.loads(json.dumps(ch.HostReport(tuple(found.values())).as_dict()))  # JSON-ready


def test_kernel_command_line_isolation_without_sysfs_and_mixed_governors(tmp_path):
    roots = _tree(tmp_path, {
        "proc/cmdline": "ro nohz_full=2-3 quiet",
        "sys/devices/system/cpu/cpu0/cpufreq/scaling_governor": "performance",
        "sys/devices/system/cpu/cpu1/cpufreq/scaling_governor": "powersave",
        "sys/devices/system/cpu/cpu2/cpufreq/scaling_governor": "powersave"})
    assert ch.isolated_cores(roots) == ch.Finding(
        "isolated cores", "none in sysfs (nohz_full=2-3)", ch.isolated_cores(roots).meaning, True)
    gov = ch.governor(roots)
    assert (gov.value, gov.ok) == ("performance (1 CPU), powersave (2 CPUs)", False)
    assert ch.realtime_kernel(roots, "#1 SMP PREEMPT_RT").ok is True  # uname alone tells
    assert ch.cpus(1, 1).ok is False and ch.cpus(8, 2).value == "8 (2 usable here)"


# ---- the verdict ------------------------------------------------------------------------------------
def test_the_thresholds_in_closed_form():
    assert ch.deadlines_s(FS) == pytest.approx((DEADLINE, STUDY), rel=1e-12)
    assert ch.deadlines_s(FS) == pytest.approx(hw.pingpong.DEFAULT_DEADLINES_S, rel=1e-12)  # in step
    assert ch.ready_max_stall_s(FS) == pytest.approx(MAX_MISSED_RUN / FS, rel=1e-12)
    assert ch.thresholds(FS) == pytest.approx({
        "deadline_s": DEADLINE, "ready_on_time": 0.9999, "ready_max_round_trip_s": MAX_MISSED_RUN / FS,
        "study_deadline_s": STUDY, "study_on_time": 0.999})


def test_ready_at_the_thresholds_and_not_a_hair_beyond():
    stall = MAX_MISSED_RUN / FS
    v = ch.verdict(FS, 0.9999, 1.0, 30e-6, stall)
    assert v.level == "ready"
    assert v.text == ("verdict: ready for 20 kHz: 99.990 % of round trips within 25 us (p99.9 30 us, "
                      "longest 250 us)")
    assert ch.verdict(FS, 0.99989, 1.0, 30e-6, stall).level == "studies"
    stalled = ch.verdict(FS, 1.0, 1.0, 30e-6, 5.2e-3)
    assert stalled.level == "studies" and "a 5.2 ms stall (longer than 250 us" in stalled.text


def test_the_example_verdicts():
    v = ch.verdict(FS, 0.986, 0.999, 44e-6, 3e-3)
    assert v == ch.Verdict("studies", "verdict: not a real-time host: 1.4 % of round trips exceed 25 us "
                                      "(p99.9 44 us); fine for lock-step and for wallclock studies with "
                                      "--deadline-us 45")
    v = ch.verdict(FS, 0.94, 0.95, 50e-3, 51e-3)
    assert v.level == "lockstep"
    assert v.text.endswith("fine for lock-step only (5 % exceed even 45 us)")
    assert "6 % of round trips exceed 25 us (p99.9 50 ms)" in v.text
    v = ch.verdict(FS, 0.0, 0.0, math.nan, math.nan)  # no answer at all
    assert v.text == ("verdict: not a real-time host: 100 % of round trips exceed 25 us (p99.9 n/a); "
                      "fine for lock-step only (100 % exceed even 45 us)")
    assert ch.verdict(FS, 0.99989, 1.0, 30e-6, 1e-4).text.startswith(
        "verdict: not a real-time host: 0.011 % of round trips exceed 25 us")


# ---- the floor's figures -------------------------------------------------------------------------------
def test_summarize_in_closed_form():
    rtt = np.array([10_000] * 6 + [25_000, 30_000, 45_000, -1], dtype=np.int64)  # ns; the last unanswered
    late = np.array([0] * 9 + [60_000], dtype=np.int64)
    rt = summarize(rtt, late, seconds=0.5e-3, fs_hz=FS, deadlines_s=(DEADLINE, STUDY), overruns=1)
    assert (rt.ticks, rt.answered, rt.lost, rt.overruns) == (10, 9, 1, 1)
    assert rt.median_s == pytest.approx(10e-6) and rt.max_s == pytest.approx(45e-6)
    assert rt.on_time_fraction(DEADLINE) == pytest.approx(0.7)  # 25 us itself is on time; the lost one not
    assert rt.on_time_fraction(STUDY) == pytest.approx(0.9)
    assert rt.late_fraction(STUDY) == pytest.approx(0.1)
    with pytest.raises(KeyError, match="10 us was not measured"):
        rt.on_time_fraction(10e-6)
    d = json.loads(json.dumps(rt.as_dict()))
    assert d["lost"] == 1 and d["on_time"] == [{"deadline_s": DEADLINE, "fraction": 0.7},
                                               {"deadline_s": STUDY, "fraction": 0.9}]
    none = summarize(np.full(3, -1), np.zeros(3), seconds=1, fs_hz=FS, deadlines_s=(DEADLINE,), overruns=0)
    assert none.answered == 0 and math.isnan(none.median_s) and none.on_time_fraction(DEADLINE) == 0.0
    assert "n/a" in none.summary()
    assert json.loads(json.dumps(none.as_dict(), allow_nan=False))["median_s"] is None


@pytest.mark.parametrize("kwargs", [{"seconds": 0}, {"seconds": math.inf}, {"seconds": 1, "deadlines_s": ()},
                                    {"seconds": 1, "deadlines_s": (-1e-6,)}, {"seconds": 1, "cpus": (0, 0)},
                                    {"seconds": 1, "fs_hz": 0.0}])
def test_the_floor_refuses_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        measure_round_trip(**kwargs)


def test_a_short_real_round_trip_gives_sane_figures():
    seen: list[float] = []
    rt = measure_round_trip(0.3, progress=seen.append)
    assert rt.ticks == round(0.3 * FS)
    assert 0 <= rt.answered <= rt.ticks and rt.lost == rt.ticks - rt.answered
    assert rt.answered > 0 and rt.send_errors == 0
    assert 0 < rt.median_s <= rt.p99_s <= rt.p999_s <= rt.max_s
    fractions = [f for _, f in rt.on_time]
    assert [d for d, _ in rt.on_time] == [DEADLINE, STUDY] and 0 <= fractions[0] <= fractions[1] <= 1
    assert 0 <= rt.overruns <= rt.ticks
    assert rt.cpus == hw.pingpong.default_cpus()
    assert set(rt.target_scheduling) == set(rt.host_scheduling) == {"sched_fifo", "mlockall", "cpu"}
    assert seen and seen[-1] == 1.0 and all(0 <= f <= 1 for f in seen)
    assert json.loads(json.dumps(rt.as_dict()))["ticks"] == rt.ticks


def test_an_interrupt_propagates_and_leaves_no_host_process():
    import multiprocessing

    def interrupt(fraction):
        raise KeyboardInterrupt  # as Ctrl-C in the calling thread (dsa_mj.runtime.interrupts)

    with pytest.raises(KeyboardInterrupt):
        measure_round_trip(2.0, progress=interrupt)
    assert multiprocessing.active_children() == []


# ---- the command ------------------------------------------------------------------------------------
def _fake_round_trip(max_s: float = 3e-3, fifo: str = "ok (priority 50)") -> RoundTrip:
    rtt = np.array([10_000] * 9_860 + [30_000] * 130 + [int(max_s * 1e9)] * 10, dtype=np.int64)
    sched = {"sched_fifo": fifo, "mlockall": "ok", "cpu": "ok (cpu 0)"}
    return summarize(rtt, np.zeros(rtt.size), seconds=0.5, fs_hz=FS, deadlines_s=(DEADLINE, STUDY),
                     overruns=0, cpus=(0, 1), target_scheduling=sched, host_scheduling=sched)


def test_the_report_in_text_and_json(tmp_path, monkeypatch):
    roots = _tree(tmp_path, VM)
    asked = []

    def measure(seconds, deadlines, realtime, progress):
        asked.append((seconds, deadlines, realtime))
        progress(1.0)
        return _fake_round_trip()

    monkeypatch.setattr(hw.pingpong, "measure_round_trip", measure)
    out, err = io.StringIO(), io.StringIO()
    assert ch.check_host(ch.CheckHostOptions(seconds=0.5), roots=roots, scheduling_probe=lambda: GRANTED,
                         out=out, err=err) == 0
    assert asked == [(0.5, pytest.approx((DEADLINE, STUDY)), True)]
    text = out.getvalue().splitlines()
    assert text[0].startswith("dsa-mj rig check-host: what this host offers a 20 kHz loop")
    assert "  [?   ] CPU frequency governor unknown" in text
    # p99.9 of the fake: 0.001 of the way from the 9990th value (30 us) to the next (3 ms): 33 us
    assert text[-1] == ("verdict: not a real-time host: 1.4 % of round trips exceed 25 us (p99.9 33 us); "
                        "fine for lock-step and for wallclock studies with --deadline-us 45")
    assert "round-trip test = 0.5 / 0.5 s" in err.getvalue()

    out = io.StringIO()
    assert ch.check_host(ch.CheckHostOptions(seconds=0.5, json=True, realtime=False), roots=roots,
                         scheduling_probe=lambda: GRANTED, out=out, err=io.StringIO()) == 0
    report = json.loads(out.getvalue())
    assert asked[-1][2] is False
    assert report["verdict"]["level"] == "studies" and report["round_trip"]["ticks"] == 10_000
    assert report["host"]["RT throttling"]["ok"] is False and report["thresholds"] == ch.thresholds(FS)


def test_a_stall_like_rt_throttling_is_named(tmp_path, monkeypatch):
    roots = _tree(tmp_path, VM)  # 50 ms pause per second
    assert ch.throttling_note(_fake_round_trip(max_s=51e-3), ch.rt_pause_s(roots)).startswith(
        "note: the longest stall, 51 ms, matches RT throttling's 50 ms pause")
    assert ch.throttling_note(_fake_round_trip(max_s=3e-3), 0.05) == ""
    assert ch.throttling_note(_fake_round_trip(max_s=51e-3, fifo="not asked"), 0.05) == ""
    assert ch.throttling_note(_fake_round_trip(max_s=51e-3), 0.0) == ""


def test_a_round_trip_that_cannot_run_says_so(tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("the ping-pong host process did not start within 120 s")

    monkeypatch.setattr(hw.pingpong, "measure_round_trip", broken)
    out = io.StringIO()
    assert ch.check_host(ch.CheckHostOptions(seconds=0.5), roots=_tree(tmp_path, {}), scheduling_probe=None,
                         out=out, err=io.StringIO()) == 1
    assert out.getvalue().splitlines()[-1] == ("verdict: cannot tell: the round-trip test could not run "
                                               "(the ping-pong host process did not start within 120 s)")


def test_every_option_reaches_check_host(monkeypatch):
    seen = []
    monkeypatch.setattr(ch, "check_host", lambda options: seen.append(options) or 0)
    assert cli.main(["rig", "check-host", "--seconds", "2.5", "--json", "--no-realtime"]) == 0
    assert cli.main(["rig", "check-host"]) == 0
    assert seen == [ch.CheckHostOptions(seconds=2.5, json=True, realtime=False),
                    ch.CheckHostOptions(seconds=10.0, json=False, realtime=True)]


@pytest.mark.parametrize("value", ["0", "-1", "abc", "nan", "inf", "601"])
def test_bad_seconds_is_one_line_and_exit_2(value, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["rig", "check-host", "--seconds", value])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "argument --seconds: must be a number of seconds in (0, 600]" in err


def test_bad_input_from_the_shell(tmp_path):
    p = subprocess.run([sys.executable, "-m", "dsa_mj.cli", "rig", "check-host", "--seconds", "x", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr == ("dsa-mj rig check-host: error: argument --seconds: must be a number of seconds in "
                        "(0, 600], got 'x'\n")
