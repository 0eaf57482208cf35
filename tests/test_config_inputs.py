"""A config file is read once, bounded, in bounded time (dsa_mj/runtime/inputs.py).

Before: ``--config /dev/stdin`` (or ``<(...)``) was read twice, by the argument's check and by the
load, and the load got nothing: the defaults ran, exit 0, with the empty input's hash in the
provenance; a FIFO nobody writes to blocked forever; ``/dev/zero`` exhausted memory."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time

import pytest

from dsa_mj.cli.options import config_file
from dsa_mj.params import ConfigError, load_rig_config
from dsa_mj.runtime.inputs import MAX_INPUT_BYTES, InputError, read_input

TEXT = b"[frame]\nm_kg = 50.0\n"


def test_a_pipe_is_read_once_and_the_bytes_parsed_are_the_bytes_hashed():
    r, w = os.pipe()
    os.write(w, TEXT)
    os.close(w)
    try:
        path = config_file(f"/dev/fd/{r}")  # the argument's check reads it ...
        config = load_rig_config(path)  # ... and the load gets the same bytes
    finally:
        os.close(r)
    assert config.params.frame.m_kg == 50.0
    assert config.sha256 == hashlib.sha256(TEXT).hexdigest()
    assert str(config.path) == f"/dev/fd/{r}"


def test_config_from_stdin_on_the_command_line():
    out = subprocess.run([sys.executable, "-m", "dsa_mj.cli", "design", "--json", "--config", "/dev/stdin"],
                         input=b"[fine]\nk_N_per_m = 48.0\n", capture_output=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["model"]["k"] == 48.0  # not the default 42


def test_dev_zero_is_refused_at_the_limit():
    with pytest.raises(ConfigError, match=f"more than the limit of {MAX_INPUT_BYTES} bytes"):
        load_rig_config("/dev/zero")


def test_a_file_larger_than_the_limit_is_refused_before_it_is_read(tmp_path):
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (MAX_INPUT_BYTES + 1))
    with pytest.raises(ConfigError, match=f"big.toml is {MAX_INPUT_BYTES + 1} bytes, more than the limit"):
        load_rig_config(big)


def test_a_fifo_nobody_writes_to_is_refused_in_bounded_time(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    t0 = time.monotonic()
    with pytest.raises(InputError, match=r"did not end within 0\.2 s"):
        read_input(fifo, "config", timeout_s=0.2)
    assert time.monotonic() - t0 < 5


def test_a_fifo_on_the_command_line_is_one_line_and_exit_2(tmp_path):
    """The argument's check refuses it (10 s: the default wait, :data:`STREAM_TIMEOUT_S`)."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    code = ("import sys; from dsa_mj.runtime import inputs; inputs.read_input.__defaults__ = ('input', 0.3); "
            f"from dsa_mj.cli.main import main; sys.exit(main(['design', '--config', {str(fifo)!r}]))")
    out = subprocess.run([sys.executable, "-c", code],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert len(out.stderr.splitlines()) == 1 and "did not end within 0.3 s" in out.stderr
