"""`dsa-mj rig emulate` and `python -m hw.emulator`: one argument set, every flag in both, served alike."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

import hw.emulator
from dsa_mj.cli import main as cli

# every option with a value that is not its default (the config file, relative: run where it is)
CONFIG_NAME = "served.toml"
ARGV = ["--host", "127.0.0.1", "--port", "0", "--mode", "wallclock", "--seed", "3", "--plant", "linear",
        "--config", CONFIG_NAME, "--duration", "0.25", "--deadline-us", "20", "--miss-limit", "7",
        "--stats-json"]


def _flags(help_text: str) -> set[str]:
    return set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", help_text)) - {"--help"}


def _help(main, argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    return capsys.readouterr().out


def test_both_entry_points_list_the_same_flags(capsys):
    ours = _flags(_help(hw.emulator.main, ["--help"], capsys))
    theirs = _flags(_help(cli.main, ["rig", "emulate", "--help"], capsys))
    assert ours == theirs
    assert ours == _flags(" ".join(ARGV))  # ARGV below exercises every one of them


def test_both_entry_points_parse_the_same_options(monkeypatch):
    seen = []
    monkeypatch.setattr(hw.emulator, "serve_from_args", lambda args: seen.append(vars(args)) or 0)
    assert hw.emulator.main(ARGV) == 0
    assert cli.main(["rig", "emulate", *ARGV]) == 0
    ours, theirs = seen
    assert {k: theirs[k] for k in ours} == ours
    assert ours["deadline_us"] == 20.0 and ours["miss_limit"] == 7 and ours["stats_json"] is True


def test_rig_emulate_serves_with_every_option_and_reports_them(tmp_path):
    (tmp_path / CONFIG_NAME).write_text("[fine]\nk_N_per_m = 47.0\n")
    out = subprocess.run([sys.executable, "-m", "dsa_mj.cli", "rig", "emulate", *ARGV],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    first, last = out.stdout.strip().splitlines()
    assert re.fullmatch(r"dsa-mj rig emulator: wallclock mode, linear plant from served\.toml, fs = \S+ Hz, "
                        r"listening on 127\.0\.0\.1:\d+", first), first
    stats = json.loads(last)
    assert stats["sessions"] == 0 and stats["ticks"] == 0  # nobody connected within --duration
    # the target's counters and its final state (issue 12, item 4; before: neither was printed)
    counters = ("foreign", "reset_refused", "out_of_range", "link_watchdog")
    assert {k: stats[k] for k in counters} == dict.fromkeys(counters, 0)
    reasons = ("length", "magic", "version", "type", "crc", "flags", "value")
    assert stats["rejected"] == dict.fromkeys(reasons, 0)
    assert stats["armed"] is False and stats["applied_V"] == [0.0, 0.0]


@pytest.mark.parametrize("bad, match", [(["--miss-limit", "0"], "miss_limit"),
                                        (["--deadline-us", "80"], "deadline_s"),
                                        (["--host", "0.0.0.0"], "wildcard"),
                                        (["--config", "no-such-rig.toml"], "not found")])
def test_bad_options_fail_in_one_line(bad, match, capsys):
    assert hw.emulator.main(["--plant", "linear", "--port", "0", *bad]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err and err.startswith("dsa-mj rig emulate:")


def test_the_emulator_serves_the_configured_rig(tmp_path, monkeypatch):
    """--config FILE: the served rig has FILE's parameters (the MuJoCo plant and the linear one)."""
    (tmp_path / "rig.toml").write_text("[fine]\nk_N_per_m = 47.5\n[coarse]\nK_ac_N_per_V = 44.0\n")
    served = []
    monkeypatch.setattr(hw.emulator.Emulator, "serve", lambda self, stop, duration: served.append(self.rig))
    monkeypatch.setattr(hw.emulator.signal, "signal", lambda *args: None)  # keep pytest's handlers
    config = str(tmp_path / "rig.toml")
    for plant in ("linear", "mujoco"):
        assert hw.emulator.main(["--plant", plant, "--port", "0", "--config", config]) == 0
    for rig in served:
        assert rig.params.fine.k_N_per_m == 47.5 and rig.params.coarse.K_ac_N_per_V == 44.0
