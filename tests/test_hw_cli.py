"""`dsa-mj rig emulate` (dsa_mj/cli/emulate.py): every option parsed into EmulatorOptions, listed by
--help, refused in one line when the emulator cannot take it, and served as given."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

import hw.emulator
from dsa_mj.cli import emulate
from dsa_mj.cli import main as cli
from dsa_mj.sim.linear_rig import LinearRig
from hw.auth import read_key_file, write_key_file

# every option with a value that is not its default (the config file, relative: run where it is)
CONFIG_NAME, KEY_NAME = "served.toml", "served.key"
ARGV = ["--host", "127.0.0.1", "--port", "0", "--mode", "wallclock", "--seed", "3", "--plant", "linear",
        "--config", CONFIG_NAME, "--duration", "0.25", "--deadline-us", "20", "--miss-limit", "7",
        "--key", KEY_NAME, "--stats-json", "--engine", "compiled", "--cpu", "0", "--vary-trials"]


def _flags(help_text: str) -> set[str]:
    return set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", help_text)) - {"--help"}


def test_the_help_lists_every_option(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["rig", "emulate", "--help"])
    assert e.value.code == 0
    assert _flags(capsys.readouterr().out) == _flags(" ".join(ARGV))  # ARGV exercises every one of them


def test_every_option_reaches_the_emulator_options(monkeypatch):
    seen: list[emulate.EmulatorOptions] = []
    monkeypatch.setattr(emulate, "serve", lambda options: seen.append(options) or 0)
    assert cli.main(["rig", "emulate", *ARGV]) == 0
    assert cli.main(["rig", "emulate"]) == 0
    given, defaults = seen
    assert given == emulate.EmulatorOptions(
        host="127.0.0.1", port=0, mode="wallclock", seed=3, plant="linear", config=Path(CONFIG_NAME),
        duration_s=0.25, deadline_us=20.0, miss_limit=7, key=Path(KEY_NAME), stats_json=True,
        engine="compiled", cpu=0, vary_trials=True)
    assert defaults == emulate.EmulatorOptions()


def test_rig_emulate_serves_with_every_option_and_reports_them(tmp_path):
    (tmp_path / CONFIG_NAME).write_text("[fine]\nk_N_per_m = 47.0\n")
    write_key_file(tmp_path / KEY_NAME)
    out = subprocess.run([sys.executable, "-m", "dsa_mj.cli", "rig", "emulate", *ARGV],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)  # compiles the kernel
    assert out.returncode == 0, out.stderr
    first, last = out.stdout.strip().splitlines()
    assert re.fullmatch(r"dsa-mj rig emulator: wallclock mode \(compiled engine\), linear plant from "
                        r"served\.toml, fs = \S+ Hz, listening on 127\.0\.0\.1:\d+, rig key served\.key; "
                        r"real-time: sched_fifo .+, mlockall .+, cpu (ok \(cpu 0\)|not permitted .+)",
                        first), first
    stats = json.loads(last)
    assert stats["engine"] == "compiled" and stats["deadline_s"] == 20e-6 and stats["miss_limit"] == 7
    assert set(stats["scheduling"]) == {"sched_fifo", "mlockall", "cpu"}
    assert stats["sessions"] == 0 and stats["ticks"] == 0  # nobody connected within --duration
    # the target's counters and its final state (before: neither was printed)
    counters = ("foreign", "reset_refused", "reset_repeated", "unauthenticated", "out_of_range",
                "link_watchdog")
    assert {k: stats[k] for k in counters} == dict.fromkeys(counters, 0)
    reasons = ("length", "magic", "version", "type", "crc", "flags", "value")
    assert stats["rejected"] == dict.fromkeys(reasons, 0)
    assert stats["armed"] is False and stats["applied_V"] == [0.0, 0.0]


@pytest.mark.parametrize("bad, match", [(["--deadline-us", "80"], "deadline_s"),
                                        (["--host", "0.0.0.0"], "wildcard"),
                                        (["--mode", "lockstep", "--engine", "compiled"], "wallclock"),
                                        (["--mode", "wallclock", "--engine", "compiled", "--plant", "mujoco"],
                                         "linear plant"),
                                        (["--config", "no-such-rig.toml"], "not found")])
def test_bad_options_fail_in_one_line(bad, match, capsys):
    assert cli.main(["rig", "emulate", "--plant", "linear", "--port", "0", *bad]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err and err.startswith("dsa-mj rig emulate:")


@pytest.mark.parametrize("limit", ["5000000000", "0", "-3", "many"])
def test_a_miss_limit_the_info_frame_cannot_carry_is_refused_at_parse_time(limit, capsys):
    """Before: --miss-limit 5000000000 started the emulator, which died on the first RESET (the INFO
    frame's u32 could not carry it)."""
    with pytest.raises(SystemExit) as e:
        cli.main(["rig", "emulate", "--plant", "linear", "--port", "0", "--miss-limit", limit])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "1..4294967295" in err, err
    with pytest.raises(ValueError, match="miss_limit"):
        hw.emulator.Emulator(LinearRig(), miss_limit=2**32)


def test_without_key_the_emulator_makes_the_default_one_and_says_where(own_config_home):
    """A lab's first start: no --key, no key yet: the default one is made (0600) and named; the next
    start takes the same (hosts on this machine find it by default)."""
    path = own_config_home / "dsa-mj" / "rig.key"
    path.unlink(missing_ok=True)
    argv = [sys.executable, "-m", "dsa_mj.cli", "rig", "emulate", "--plant", "linear", "--port", "0",
            "--duration", "0.1"]
    first = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert first.returncode == 0 and first.stdout.rstrip().endswith(f"rig key {path} (made now)"), first
    key = read_key_file(path)
    again = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert again.stdout.rstrip().endswith(f"rig key {path}") and read_key_file(path) == key


def test_the_emulator_serves_the_configured_rig(tmp_path, monkeypatch):
    """--config FILE: the served rig has FILE's parameters (the MuJoCo plant and the linear one)."""
    (tmp_path / "rig.toml").write_text("[fine]\nk_N_per_m = 47.5\n[coarse]\nK_ac_N_per_V = 44.0\n")
    served = []
    monkeypatch.setattr(hw.emulator.Emulator, "serve", lambda self, stop, duration: served.append(self.rig))
    monkeypatch.setattr(emulate.signal, "signal", lambda *args: None)  # keep pytest's handlers
    config = str(tmp_path / "rig.toml")
    for plant in ("linear", "mujoco"):
        assert cli.main(["rig", "emulate", "--plant", plant, "--port", "0", "--config", config]) == 0
    for rig in served:
        assert rig.params.fine.k_N_per_m == 47.5 and rig.params.coarse.K_ac_N_per_V == 44.0
