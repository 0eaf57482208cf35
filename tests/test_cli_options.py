"""The command line's options, each declared once (dsa_mj/cli/options.py): a flag that several commands
take reads the same in each one's --help and fills the same field with the same value and default,
unless the command declares an option of its own under that name (listed here, with why).

Before: run / reproduce declared their options in experiments/common.py and calibrate repeated
--rig --arm --rig-timeout --config --out --seed --rerun, each with its own help and default (the
link timeout 0.05 s written five times), each mapped to its options object by hand."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest

from dsa_mj.cli import calibrate, reproduce
from dsa_mj.cli import main as cli
from dsa_mj.cli.options import Option, add_options
from experiments import run as run_layer
from experiments.common import CommandOptions, RunOptions
from experiments.rigs import RigOptions
from hw.driver import UdpRig
from hw.protocol import HOST_LINK_TIMEOUT_S

#: (flag, command): an option of that command's own that shares its flag with another command's
DISTINCT = {
    ("--config", "calibrate"): "the simulated rig to calibrate, instead of --rig; run's overrides the rig's "
                               "parameters, a lab rig's too",
    ("--config", "design"): "the rig the design is made from (no run)",
    ("--config", "rig emulate"): "the rig the emulator serves (one the host does not know)",
    ("--rerun", "calibrate"): "the twin check's recording, no native viewer to spawn",
    ("--out", "sweep"): "the sweep's results folder, one per spec by default",
    ("--port", "view"): "the web viewer page's port",
    ("--port", "rig emulate"): "the emulator's UDP port",
    ("--host", "view"): "the web viewer's bind address",
    ("--host", "rig emulate"): "the emulator's bind address",
}
#: the groups every command that drives a rig takes whole
SHARED_BY_RIG_COMMANDS = ("--rig", "--arm", "--rig-timeout", "--rig-key", "--web-port", "--web-host",
                          "--keep-serving", "--seed", "--out", "--quiet")
RIG_COMMANDS = ("run", "reproduce", "calibrate")


def _entries(help_text: str) -> dict[str, str]:
    """{flag: its --help entry, whitespace collapsed} (the flag, its metavar, its help)."""
    entries: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in help_text.splitlines():
        if line.startswith("  -"):
            flag = line.split()[0].rstrip(",")
            current = entries.setdefault(flag, [])
            current.append(line)
        elif current is not None and line.startswith("   "):
            current.append(line)
        else:
            current = None
    return {flag: " ".join(" ".join(lines).split()) for flag, lines in entries.items() if flag != "-h"}


def test_a_flag_of_several_commands_reads_the_same_in_each_unless_declared_apart():
    _, commands = cli.parser()
    helps = {name: _entries(p.format_help()) for name, p in commands.items()}
    by_flag: dict[str, dict[str, str]] = {}
    for name, entries in helps.items():
        for flag, entry in entries.items():
            by_flag.setdefault(flag, {})[name] = entry
    shared = {flag: seen for flag, seen in by_flag.items() if len(seen) > 1}
    for flag, seen in shared.items():
        common = {name: entry for name, entry in seen.items() if (flag, name) not in DISTINCT}
        assert len(set(common.values())) <= 1, (flag, common)
        for name, entry in seen.items():
            if (flag, name) in DISTINCT:  # its own option: it must differ from every other command's
                assert all(entry != other for n, other in seen.items() if n != name), (flag, name, seen)
    assert {key for key in DISTINCT if key[0] in shared and key[1] in shared[key[0]]} == set(DISTINCT)
    for flag in SHARED_BY_RIG_COMMANDS:
        assert all(flag in helps[name] for name in RIG_COMMANDS), flag
    assert f"(default {HOST_LINK_TIMEOUT_S:g};" in by_flag["--rig-timeout"]["calibrate"]


def _parsed(monkeypatch, argv: list[str]) -> list[CommandOptions]:
    """The options objects ``dsa-mj run friction``, ``reproduce``, ``calibrate`` and ``python -m
    experiments.friction`` build from ``argv`` (nothing runs)."""
    seen: list[CommandOptions] = []
    monkeypatch.setattr(run_layer, "run_experiment", lambda name, options: seen.append(options))
    monkeypatch.setattr(reproduce, "reproduce", lambda options, seeds: seen.append(options) or 0)
    monkeypatch.setattr(calibrate, "run_calibration", lambda options: seen.append(options) or 0)
    assert cli.main(["run", "friction", *argv]) == 0
    assert cli.main(["reproduce", *argv]) == 0
    assert cli.main(["calibrate", *argv]) == 0
    assert cli.run_module("friction", argv) == 0
    assert [type(o) for o in seen] == [RunOptions, RunOptions, calibrate.CalibrateOptions, RunOptions]
    return seen


SHARED_FIELDS = ("rig", "arm", "rig_timeout_s", "rig_key", "seed", "out", "rerun", "web_port", "web_host",
                 "keep_serving", "quiet")


def test_the_shared_options_fill_the_same_fields_in_every_command(monkeypatch, tmp_path):
    argv = ["--rig", "127.0.0.1:9870", "--arm", "--rig-timeout", "5", "--rig-key", "lab.key", "--seed", "4",
            "--out", str(tmp_path),
            "--rerun", "web", "--web-port", "9100", "--web-host", "::1", "--keep-serving", "--quiet"]
    given = _parsed(monkeypatch, argv)
    values = {tuple(getattr(o, f) for f in SHARED_FIELDS) for o in given}
    assert values == {("127.0.0.1:9870", True, 5.0, Path("lab.key"), 4, tmp_path, "web", 9100, "::1", True,
                       True)}
    defaults = _parsed(monkeypatch, [])
    assert {tuple(getattr(o, f) for f in SHARED_FIELDS) for o in defaults} == {
        tuple(getattr(CommandOptions(), f) for f in SHARED_FIELDS)}
    assert defaults[0] == RunOptions() and defaults[2] == calibrate.CalibrateOptions()
    # one link timeout: the protocol's, the driver's default and the rig options'
    assert RigOptions().rig_timeout_s == HOST_LINK_TIMEOUT_S
    assert inspect.signature(UdpRig).parameters["timeout_s"].default == HOST_LINK_TIMEOUT_S


@pytest.mark.parametrize("command", [["run", "friction"], ["reproduce"], ["calibrate"]])
def test_a_web_option_without_rerun_web_is_refused_in_one_line(command, capsys):
    assert cli.main([*command, "--web-port", "9100", "--keep-serving", "--rerun", "save"]) == 2
    assert capsys.readouterr().err == "dsa-mj: --web-port, --keep-serving: go with --rerun web\n"


def test_an_option_needs_a_field_to_fill():
    import argparse

    with pytest.raises(TypeError, match="RigOptions has no field 'seeds' for --seeds"):
        add_options(argparse.ArgumentParser(), RigOptions, [Option("--seeds", "seeds", "seeds")])
