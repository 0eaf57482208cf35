"""User errors are one line on stderr and exit code 2, no traceback: the
argparse types of dsa_mj/cli/options.py, and each case driven through the real command line.

Before (measured on the same commands): a negative seed, a binary or folder --config, an --out that
is a file, --rig localhost:0, a negative --rig-timeout and an unreachable rig each ended in a
traceback with exit code 1; --rig :99999 printed one line but exited 1."""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from dsa_mj.cli.options import (
    OneLineParser,
    config_file,
    output_folder,
    port,
    positive_seconds,
    rig_address,
    seed,
)
from experiments.rigs import parse_rig_address


def _unwritable_folder(tmp_path: Path) -> Path:
    """A folder this process cannot write into (root writes through mode bits, not into /proc/1)."""
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    if not os.access(d, os.W_OK):
        return d
    if Path("/proc/1").is_dir() and not os.access("/proc/1", os.W_OK):
        return Path("/proc/1")
    pytest.skip("no folder here is unwritable for this user")


# -- the types, one by one ---------------------------------------------------------------------------
def test_seed():
    assert seed("0") == 0 and seed("12345678901234567890") == 12345678901234567890
    for bad in ("-1", "1.5", "x", ""):
        with pytest.raises(argparse.ArgumentTypeError, match="seed"):
            seed(bad)


def test_positive_seconds():
    assert positive_seconds("0.5") == 0.5
    for bad in ("0", "-1", "nan", "inf", "soon"):
        with pytest.raises(argparse.ArgumentTypeError, match="seconds"):
            positive_seconds(bad)


def test_config_file(tmp_path):
    good = tmp_path / "rig.toml"
    good.write_text("[frame]\nm_kg = 50.0\n")
    assert config_file(str(good)) == good
    binary = tmp_path / "rig.bin"
    binary.write_bytes(b"\xff\x00\xfe")
    broken = tmp_path / "broken.toml"
    broken.write_text("[frame\n")
    for path, why in ((tmp_path / "missing.toml", "not found"), (tmp_path, "is a folder"),
                      (binary, "not a text"), (broken, "not valid TOML")):
        with pytest.raises(argparse.ArgumentTypeError, match=why):
            config_file(str(path))


def test_output_folder(tmp_path):
    assert output_folder(str(tmp_path)) == tmp_path
    assert output_folder(str(tmp_path / "new" / "deeper")) == tmp_path / "new" / "deeper"  # made later
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(argparse.ArgumentTypeError, match="is a file"):
        output_folder(str(f))
    with pytest.raises(argparse.ArgumentTypeError, match="which is a file"):
        output_folder(str(f / "runs"))
    with pytest.raises(argparse.ArgumentTypeError, match="not writable"):
        output_folder(str(_unwritable_folder(tmp_path) / "runs"))
    with pytest.raises(argparse.ArgumentTypeError, match="empty"):
        output_folder("")


def test_rig_address():
    assert parse_rig_address("127.0.0.1:9870") == ("127.0.0.1", 9870)
    assert parse_rig_address("[::1]:1") == ("::1", 1)
    assert parse_rig_address("rig.lab:65535") == ("rig.lab", 65535)
    assert rig_address("localhost:9870") == "localhost:9870"
    for bad, why in (("localhost:0", "1..65535"), (":99999", "HOST:PORT"), ("host:65536", "1..65535"),
                     ("localhost", "HOST:PORT"), ("localhost:", "HOST:PORT"), ("a:b", "HOST:PORT"),
                     ("[]:9870", "HOST:PORT")):
        with pytest.raises(argparse.ArgumentTypeError, match=re.escape(why)):
            rig_address(bad)


def test_port():
    assert port("0") == 0 and port("65535") == 65535
    for bad in ("-1", "65536", "http"):
        with pytest.raises(argparse.ArgumentTypeError, match=r"0\.\.65535"):
            port(bad)


def test_one_line_parser(capsys):
    p = OneLineParser(prog="dsa-mj")
    p.add_argument("--seed", type=seed)
    with pytest.raises(SystemExit) as e:
        p.parse_args(["--seed", "-3"])
    assert e.value.code == 2
    assert capsys.readouterr().err == "dsa-mj: error: argument --seed: seed must be >= 0, got -3\n"


# -- through the command line -------------------------------------------------------------------------
def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cases(tmp_path: Path) -> list[tuple[list[str], str]]:
    binary = tmp_path / "rig.toml"
    binary.write_bytes(b"\xff\xfe\x00binary")
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    nobody = f"127.0.0.1:{_free_udp_port()}"  # nothing listens: the kernel refuses the datagrams
    return [
        (["run", "friction", "--seed", "-1"], "seed must be >= 0"),
        (["reproduce", "--seeds", "0", "-2"], "seed must be >= 0"),
        (["run", "friction", "--config", str(binary)], "not a text"),
        (["run", "friction", "--config", str(tmp_path)], "is a folder"),
        (["run", "friction", "--out", str(a_file)], "is a file"),
        (["run", "friction", "--out", str(_unwritable_folder(tmp_path) / "runs")], "not writable"),
        (["run", "fast_positioning", "--rig", "localhost:0"], "1..65535"),
        (["run", "fast_positioning", "--rig", ":99999"], "HOST:PORT"),
        (["run", "fast_positioning", "--rig", nobody, "--rig-timeout", "-1"], "seconds > 0"),
        (["rig", "emulate", "--port", "70000"], "0..65535"),
        (["run", "fast_positioning", "--rig", nobody, "--arm", "--smoke", "--rerun", "off", "--rig-key",
          str(_key_file(tmp_path))], "no answer to RESET"),
        (["run", "fast_positioning", "--rig", nobody, "--arm", "--smoke", "--rerun", "off", "--rig-key",
          str(tmp_path / "no.key")], "no rig key at"),
        (["run", "fast_positioning", "--rig", nobody, "--smoke", "--rerun", "off"],
         "add --arm to allow that"),
    ]


def _key_file(tmp_path: Path) -> Path:
    from hw.auth import write_key_file

    write_key_file(tmp_path / "rig.key")
    return tmp_path / "rig.key"


def test_every_user_error_is_one_line_and_exit_2(tmp_path):
    cases = [([*argv, "--quiet"] + ([] if "--out" in argv else ["--out", str(tmp_path / f"out{i}")])
              if argv[0] != "rig" else argv, needle) for i, (argv, needle) in enumerate(_cases(tmp_path))]
    _all_one_line_exit_2(cases, tmp_path)


# -- phase 2: what only shows once a run starts ---------------------------
def _write(path: Path, text: str | bytes) -> Path:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def _one_line_exit_2(argv: list[str], needle: str, cwd: Path) -> None:
    p = subprocess.run([sys.executable, "-m", "dsa_mj.cli", *map(str, argv)], capture_output=True, text=True,
                       timeout=300, env=os.environ.copy(), cwd=cwd)
    assert p.returncode == 2, (argv, p.returncode, p.stderr[-800:])
    assert "Traceback" not in p.stderr and p.stderr.count("\n") == 1, (argv, p.stderr)
    assert needle in p.stderr, (argv, p.stderr)


def _all_one_line_exit_2(cases: list[tuple[list, str]], cwd: Path) -> None:
    """:func:`_one_line_exit_2` for each (argv, needle), three commands at a time (each is a process
    of its own that is refused before it writes anything; most of their time is Python's start)."""
    with ThreadPoolExecutor(max_workers=3) as pool:
        for done in [pool.submit(_one_line_exit_2, argv, needle, cwd) for argv, needle in cases]:
            done.result()


def test_content_design_folder_and_recording_errors_are_one_line_and_exit_2(tmp_path):
    """Before: a design the parameters cannot give (`[fine] K_af_N_per_V = 1.0`) raised
    ValueError("the fine loop with decoupling is unstable") as a traceback, also through
    --design-config; `export` / `view` of a file that is not a recording, or a damaged one,
    raised RuntimeError tracebacks from rerun's reader (view started the viewer on it)."""
    outs = [tmp_path / f"out{i}" for i in range(7)]  # one per run: the cases run side by side

    def run(i: int) -> list:
        return ["run", "sliding_mode", "--smoke", "--quiet", "--rerun", "off", "--out", outs[i]]

    unstable = _write(tmp_path / "unstable.toml", "[fine]\nK_af_N_per_V = 1.0\n")
    not_a_recording = _write(tmp_path / "junk.rrd", b"a text file named .rrd")
    empty = _write(tmp_path / "empty.rrd", b"RRF2 and nothing after it")
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    _write(damaged / "recording.rrd", b"RRF2\x00)\x00\x00\x01\x02\x00\x00" + bytes(16) + b"\x02" + bytes(40))
    cases = [
        ([*run(0), "--config", _write(tmp_path / "bad.toml", "[fine\nk = 1\n")], "not valid TOML"),
        ([*run(1), "--config", _write(tmp_path / "unknown.toml", "[fine]\nstiffness = 1.0\n")], "stiffness"),
        ([*run(2), "--config", _write(tmp_path / "range.toml", "[fine]\nk_N_per_m = -5.0\n")], "k_N_per_m"),
        ([*run(3), "--config", _write(tmp_path / "min.toml", "[friction]\nmin_N = 41.0\n")], "min_N"),
        ([*run(4), "--config", _write(tmp_path / "mix.toml", "[rig.fine]\nk_N_per_m = 4.0\n[frame]")],
         "[rig]"),
        ([*run(5), "--config", unstable], "cannot be designed"),
        ([*run(6), "--design-config", unstable], "cannot be designed"),
        (["export", tmp_path / "nowhere"], "no recording"),
        (["export", not_a_recording], "not a rerun recording"),
        (["export", empty], "nothing of the run survived"),
        (["view", damaged], "damaged recording"),
        (["view", tmp_path / "nowhere"], "no recording"),
    ]
    _all_one_line_exit_2(cases, tmp_path)
    for out in outs:
        assert not (out / "sliding_mode").exists() and not (out / "sliding_mode.lock").exists()
        assert not (list(out.iterdir()) if out.exists() else [])  # a refused run leaves no staging folder


def test_a_run_folder_in_use_is_refused_in_one_line(tmp_path):
    """Before: a second run into the same folder silently overwrote the first one's files."""
    from dsa_mj.runtime.runfolder import FolderLock

    out = tmp_path / "out"
    out.mkdir()
    with FolderLock(out / "sliding_mode.lock", str(out / "sliding_mode")):  # held by "another run"
        _one_line_exit_2(["run", "sliding_mode", "--smoke", "--quiet", "--rerun", "off", "--out", out],
                         f"is in use by another run (pid {os.getpid()}", tmp_path)
    with FolderLock(out / "reproduce.lock", f"{out} (reproduce)"):
        _one_line_exit_2(["reproduce", "--smoke", "--quiet", "--rerun", "off", "--out", out], "in use by",
                         tmp_path)
    assert not (out / "sliding_mode").exists()


# -- parameters the controllers cannot be designed from (dsa_mj/design/failure.py) ----------------------
def test_design_failures_name_the_parameter_in_one_line(tmp_path):
    """Before: `dsa-mj design` took no --config; `run --config` said "loop gain has no crossover" or
    "Failed to find a finite solution." without naming a parameter, and fastest_move (which designs
    through make_design, not the run context) raised a traceback."""
    k0 = _write(tmp_path / "k0.toml", "[fine]\nk_N_per_m = 0.0\n")
    fast = _write(tmp_path / "fast.toml", "[fine]\nm_lens_kg = 2.35e-5\nK_af_N_per_V = 1.0\n")
    def run(i: int) -> list:  # each case into a folder of its own: they run side by side
        return ["--smoke", "--quiet", "--rerun", "off", "--out", tmp_path / f"out{i}"]

    cannot = "the controllers cannot be designed from"
    cases = [
        (["design", "--config", k0],
         f"dsa-mj: {k0}: {cannot} fine.k_N_per_m = 0 N/m (nominal 42 N/m): the Kalman filter (11)"),
        (["run", "fine_loop", *run(0), "--config", fast], f"dsa-mj: {fast}: {cannot} fine.m_lens_kg"),
        (["run", "fine_loop", *run(1), "--design-config", k0], f"dsa-mj: {k0}: {cannot} fine.k_N_per_m"),
        (["run", "fastest_move", *run(2), "--config", k0], f"dsa-mj: {k0}: {cannot} fine.k_N_per_m"),
    ]
    _all_one_line_exit_2(cases, tmp_path)
    tau = _write(tmp_path / "tau.toml", "[fine]\ntau_coil_s = 1e-7\n")  # was "no crossover": designs now
    p = subprocess.run([sys.executable, "-m", "dsa_mj.cli", "design", "--config", str(tau), "--json"],
                       capture_output=True, text=True, timeout=300, env=os.environ.copy(), cwd=tmp_path)
    assert p.returncode == 0 and json.loads(p.stdout)["pid"]["tau_coil_s"] == 1e-7, p.stderr[-800:]


# -- python -m experiments.NAME: the same guard as dsa-mj run (dsa_mj/cli/entry.py) ---------------------
#: a Ctrl-C the moment an import reaches matplotlib, installed at startup (site imports sitecustomize
#: from PYTHONPATH) so that `python -m experiments.friction` itself is interrupted
INTERRUPT_AT_IMPORT = r"""
import signal, sys

class InterruptAtImport:
    def find_spec(self, name, path=None, target=None):
        if name == "matplotlib":
            sys.meta_path.remove(self)
            signal.raise_signal(signal.SIGINT)
        return None

sys.meta_path.insert(0, InterruptAtImport())
"""


def test_python_m_experiment_is_guarded_from_its_first_import(tmp_path):
    """Before: the module ran its own imports (matplotlib, MuJoCo, ...: seconds) before its entry
    installed the guard, so a Ctrl-C then printed a KeyboardInterrupt traceback (and SIGTERM
    killed it); `dsa-mj run` imports everything under the guard."""
    (tmp_path / "hook").mkdir()
    _write(tmp_path / "hook" / "sitecustomize.py", INTERRUPT_AT_IMPORT)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(tmp_path / "hook"),
                                                                      os.environ.get("PYTHONPATH")]))}
    p = subprocess.run([sys.executable, "-m", "experiments.friction", "--smoke", "--quiet", "--rerun", "off",
                        "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert p.returncode == 130 and p.stderr == "python -m experiments.friction: interrupted by SIGINT\n", \
        (p.returncode, p.stderr[-800:])


def test_python_m_experiment_user_error_is_one_line(tmp_path):
    k0 = _write(tmp_path / "k0.toml", "[fine]\nk_N_per_m = 0.0\n")
    p = subprocess.run([sys.executable, "-m", "experiments.fine_loop", "--smoke", "--quiet", "--rerun", "off",
                        "--out", str(tmp_path / "out"), "--config", str(k0)],
                       capture_output=True, text=True, timeout=300, env=os.environ.copy(), cwd=tmp_path)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, (p.returncode, p.stderr[-800:])
    assert p.stderr.startswith(f"python -m experiments.fine_loop: {k0}: the controllers cannot be designed "
                               "from fine.k_N_per_m = 0 N/m"), p.stderr


def test_output_into_a_closed_pipe_ends_a_command_quietly():
    """`python -m experiments.NAME | head` raised BrokenPipeError with a traceback when the table was
    printed (exit 1); `dsa-mj` ended quietly with 0. Both run through run_as_command now."""
    code = ("import sys\nfrom dsa_mj.cli.entry import run_as_command\n"
            "sys.exit(run_as_command('prog', lambda: print('x' * 100000, flush=True)))\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env=os.environ.copy())
    p.stdout.close()  # the reader is gone before the command writes
    err = p.stderr.read()
    assert p.wait(timeout=60) == 0 and err == b"", err


# -- input that is read and checked before anything runs ----------------------------------------------
def _main_one_line_exit_2(argv: list, capsys) -> str:
    """``dsa-mj ARGV`` in this process: exit 2 (returned or argparse's SystemExit), one line on stderr,
    no traceback; the line."""
    from dsa_mj.cli.main import main

    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err
    assert code == 2, (argv, code, err)
    assert "Traceback" not in err and err.count("\n") == 1, (argv, err)
    return err


def test_sweep_spec_rig_and_output_errors_are_one_line_and_exit_2(tmp_path, capsys):
    """Before: a binary sweep spec (UnicodeDecodeError), a folder as spec (IsADirectoryError),
    ``sweep --out`` naming a file (at the first write), ``--rig 0.0.0.0:9870`` and ``--rig`` with an
    unresolvable name (socket errors when the run started), ``export --output`` naming a folder or
    inside a file: tracebacks."""
    binary = _write(tmp_path / "binary.toml", b"\xff\xfe\x00\x81binary")
    spec = _write(tmp_path / "s.toml", 'experiment = "floor_disturbance"\nsmoke = true\nseeds = [0]\n')
    a_file = _write(tmp_path / "a_file", "")
    out = tmp_path / "out"
    cases = [
        (["sweep", binary, "--out", out], "binary.toml: not a text (UTF-8 TOML) file"),
        (["sweep", tmp_path, "--out", out], "is a folder, not a file"),
        (["sweep", spec, "--out", a_file], "argument --out: output folder"),
        (["run", "fast_positioning", "--rig", "0.0.0.0:9870"], "0.0.0.0 is not a rig's address"),
        (["run", "fast_positioning", "--rig", "[::]:9870"], ":: is not a rig's address"),
        (["run", "fast_positioning", "--rig", "no-such-rig.invalid:9870"],
         "the rig's host 'no-such-rig.invalid' cannot be resolved"),
        (["export", tmp_path, "--output", tmp_path], "is a folder"),
        (["export", tmp_path, "--output", a_file / "x.npz"], "a_file is a file"),
    ]
    for argv, needle in cases:
        assert needle in _main_one_line_exit_2(argv, capsys), argv
    assert not out.exists()


def test_an_export_that_cannot_be_written_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    """Before: the OSError of the write (a read-only folder, a full disk) was a traceback."""
    import errno

    from dsa_mj.record import CHANNELS, Recorder, reader

    with Recorder(tmp_path, experiment="friction", runs=("r",), fs=20000.0, flush_every=100) as rec:
        writer = rec.run("r")
        for t in range(200):
            writer.append(t, tuple(0.0 for _ in CHANNELS))

    def full(path, write, text=False):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))

    monkeypatch.setattr(reader, "atomic_write", full)
    err = _main_one_line_exit_2(["export", tmp_path, "--output", tmp_path / "x.npz"], capsys)
    assert err == f"dsa-mj: cannot write the export {tmp_path / 'x.npz'}: Read-only file system\n"


@pytest.mark.parametrize("spec, needle", [
    ("seeds = { start = 0, stop = 1000000000000 }", "1000000000000 seeds, more than the limit of 10000"),
    ('seeds = { start = 0, stop = 101 }\n[grid]\n"frame.m_kg" = [' + ", ".join(["10.0"] * 100) + "]",
     "10100 tasks (101 seeds x 100 grid points), more than the limit of 10000"),
])
def test_a_sweep_of_too_many_tasks_is_refused_before_planning(tmp_path, capsys, spec, needle):
    """Before: 10^12 seeds exhausted memory, a grid of 10^6 points planned for minutes."""
    import time

    path = _write(tmp_path / "big.toml", 'experiment = "floor_disturbance"\nsmoke = true\n' + spec + "\n")
    t0 = time.monotonic()
    assert needle in _main_one_line_exit_2(["sweep", path, "--out", tmp_path / "out"], capsys)
    assert time.monotonic() - t0 < 5 and not (tmp_path / "out").exists()


def test_an_os_error_is_one_line_naming_the_file_not_a_raw_errno():
    """Before: the out folder deleted mid-run ended in "dsa-mj: [Errno 2] No such file or directory:
    '/tmp/dd/.fast_positioning.partial-.../figures/fig14.png'" (Python's raw form)."""
    import errno

    from dsa_mj.runtime.usererrors import one_line

    gone = FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), "/tmp/dd/figures/fig14.png")
    assert one_line(gone) == "/tmp/dd/figures/fig14.png: No such file or directory"
    moved = OSError(errno.EXDEV, os.strerror(errno.EXDEV), "a", None, "b")
    assert one_line(moved) == "a -> b: Invalid cross-device link"
    assert one_line(OSError("no file")) == "no file"
