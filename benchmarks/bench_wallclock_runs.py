"""Whole armed runs against a rig that does not wait: ``dsa-mj run fast_positioning --rig --arm``
(Tr1 and Tr2, the compiled rig loop) against ``dsa-mj rig emulate --mode wallclock``, a number of
times, and which of the experiment's checks pass beside a lock-step run against the same emulator.

    python3 benchmarks/bench_wallclock_runs.py [--runs 3] [--placement split|taskset|none]
                                               [--miss-limit N] [--deadline-us 45] [--no-lockstep]

Placements (this is a 2-core machine; on a rig host the loop has an isolated core of its own):

* ``split``: the emulator's target thread on CPU 0 (``rig emulate --cpu 0``), the host's rig loop
  thread on CPU 1 (``run --rig-cpu 1``); each process keeps its other threads off the other's
  real-time CPU;
* ``taskset``: the emulator process on CPU 0, the host process on CPU 1 (``taskset -c``);
* ``none``: nothing pinned.

``--isolate`` (``split`` only; root) does for the runs what ``isolcpus=1`` does at boot on a rig host:
every other task of the machine that may move (not the kernel's per-CPU threads) is moved off CPU 1
for the runs and back after, so that the host's rig loop has CPU 1 to itself but for the kernel's
own per-CPU work.

``--miss-limit N`` raises both sides' consecutive-miss limits (the host's ``--rig-miss-limit``, the
target's ``--miss-limit``) for a timing study; without it the run's defaults (strict) hold. Each run
prints its outcome (completed, or what stopped it), the checks failing, the checks whose verdict
differs from lock-step's, and the emulator's own counters (overruns, re-anchors, missed commands).
The run folders are kept in ``--out`` (default a temporary folder, removed). Timings depend on the
machine and its load: measure on a quiet one.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.emulator_process import start_emulator  # noqa: E402
from benchmarks.isolation import isolated  # noqa: E402

CLI = [sys.executable, "-m", "dsa_mj.cli"]


def start_wallclock_or_lockstep(mode: str, key: Path, deadline_us: float, miss_limit: int | None,
                                placement: str):
    args = ["--mode", mode, "--plant", "linear", "--port", "0", "--key", str(key), "--stats-json"]
    under: list[str] = []
    if mode == "wallclock":
        args += ["--deadline-us", str(deadline_us)]
        if placement == "split":
            args += ["--cpu", "0"]
        if placement == "taskset":
            under = ["taskset", "-c", "0"]
    if miss_limit is not None:
        args += ["--miss-limit", str(miss_limit)]
    proc, _, port, _ = start_emulator(args, under=under, stderr=subprocess.DEVNULL)
    return proc, port


def stop_emulator(proc) -> dict:
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    return json.loads(lines[-1]) if lines else {}


def one_run(mode: str, placement: str, miss_limit: int | None, deadline_us: float, folder: Path) -> dict:
    folder.mkdir(parents=True)
    key = folder / "rig.key"
    subprocess.run([*CLI, "rig", "keygen", "--key", str(key)], cwd=ROOT, check=True, capture_output=True)
    proc, port = start_wallclock_or_lockstep(mode, key, deadline_us, miss_limit, placement)
    cmd = [*CLI, "run", "fast_positioning", "--rig", f"127.0.0.1:{port}", "--arm", "--rerun", "off",
           "--quiet", "--rig-key", str(key), "--out", str(folder / "runs")]
    if mode == "lockstep":
        cmd += ["--rig-timeout", "2"]
    else:
        if miss_limit is not None:
            cmd += ["--rig-miss-limit", str(miss_limit)]
        if placement == "split":
            cmd += ["--rig-cpu", str(LOOP_CPU)]
        if placement == "taskset":
            cmd = ["taskset", "-c", "1", *cmd]
    try:
        done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    finally:
        emu = stop_emulator(proc)
    runs = folder / "runs"
    result = next((f / "result.json" for f in (runs / "fast_positioning", runs / "fast_positioning.stopped")
                   if (f / "result.json").exists()), None)
    if result is None:
        lines = [ln for ln in done.stderr.strip().splitlines() if not ln.startswith("note:")]
        last = (lines or ["no output"])[-1]
        return {"outcome": f"no result (exit {done.returncode}): {last}", "checks": {}, "emulator": emu}
    d = json.loads(result.read_text())
    if d["status"] == "complete":
        outcome = "completed"
    else:  # the move that stopped and why; the checks of a stopped run are not judged here
        outcome = "; ".join(f"{name}: {why}" for name, why in d.get("stopped", {}).items()) or d["status"]
        return {"outcome": outcome, "checks": {}, "emulator": emu}
    return {"outcome": outcome, "checks": {c["name"]: c["status"] for c in d["checks"]}, "emulator": emu}


def summary(run: dict, reference: dict | None) -> str:
    failing = sorted(n for n, s in run["checks"].items() if s == "fail")
    emu = run["emulator"]
    text = run["outcome"][:200]
    if run["checks"]:
        text += f"\n    {len(failing)} of {len(run['checks'])} checks fail"
    text += (f"\n    emulator: {emu.get('overruns', '?')} overruns, {emu.get('reanchored', '?')} re-anchors, "
             f"{emu.get('missed', '?')} ticks without a command on time (armed or not)")
    if reference is not None and run["checks"]:
        ref = reference["checks"]
        worse = sorted(n for n in failing if ref.get(n) == "pass")
        better = sorted(n for n, s in run["checks"].items() if s == "pass" and ref.get(n) == "fail")
        text += f"\n    fail here, pass in lock-step: {worse or 'none'}"
        text += f"\n    pass here, fail in lock-step: {better or 'none'}"
    return text


LOOP_CPU = 1  #: the host's rig loop's CPU in the ``split`` placement


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3, help="wall-clock runs (default 3)")
    p.add_argument("--placement", choices=("split", "taskset", "none"), default="split")
    p.add_argument("--miss-limit", type=int, default=None,
                   help="both sides' consecutive-miss limits (default: the runs' strict defaults)")
    p.add_argument("--deadline-us", type=float, default=45.0, help="the emulator's command deadline (45 us)")
    p.add_argument("--no-lockstep", action="store_true", help="skip the lock-step reference run")
    p.add_argument("--out", type=Path, default=None, help="keep the run folders here")
    p.add_argument("--isolate", action="store_true",
                   help=f"move every other movable task off CPU {LOOP_CPU} for the runs (split; root)")
    a = p.parse_args(argv)
    if a.isolate and a.placement != "split":
        p.error("--isolate goes with --placement split")
    base = a.out or Path(tempfile.mkdtemp(prefix="dsa-mj-wallclock-"))
    with contextlib.ExitStack() as stack:
        if a.isolate:
            stack.enter_context(isolated(LOOP_CPU))
        return _runs(a, base)


def _runs(a, base: Path) -> int:
    try:
        reference = None
        if not a.no_lockstep:
            reference = one_run("lockstep", a.placement, None, a.deadline_us, base / "lockstep")
            print(f"lock-step: {summary(reference, None)}", flush=True)
        completed = 0
        for i in range(a.runs):
            run = one_run("wallclock", a.placement, a.miss_limit, a.deadline_us, base / f"wallclock-{i}")
            completed += run["outcome"] == "completed"
            print(f"wall-clock {i + 1}/{a.runs} ({a.placement}, miss limit "
                  f"{a.miss_limit or 'default'}): {summary(run, reference)}", flush=True)
        print(f"{completed} of {a.runs} wall-clock runs completed")
    finally:
        if a.out is None:
            shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
