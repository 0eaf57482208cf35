"""Fixtures shared by the test files: the nominal rig's parameters, its controller design and loop
limits (built once per session; all three are immutable), a free UDP port on the loopback, and
SIGINT handled as usual also when the suite was started with it ignored."""

from __future__ import annotations

import os
import signal
import socket
from pathlib import Path

import pytest

from dsa_mj.design import Design, make_design
from dsa_mj.loop import LoopLimits
from dsa_mj.params import RigParams


@pytest.fixture(scope="session", autouse=True)
def sigint_as_usual():
    """A suite started with SIGINT ignored (``trap "" INT``, a background job) would pass SIG_IGN to
    every command a test starts, and they keep it (dsa_mj/runtime/interrupts.py): the tests that
    send them SIGINT expect Ctrl-C's usual effect. Python's own handler for the session (a handler,
    unlike SIG_IGN, does not pass to a child); the tests of SIG_IGN itself set it."""
    before = signal.getsignal(signal.SIGINT)
    if before is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


@pytest.fixture(autouse=True, scope="session")
def own_config_home(tmp_path_factory) -> Path:
    """The default rig key's folder (hw/auth.py, default_key_path: $DSA_MJ_RIG_KEY) for every test and
    the processes it starts: one of the test run's, never the user's ~/.config. (Not XDG_CONFIG_HOME:
    rerun keeps its own configuration there and greets a fresh one with a banner on stderr.)"""
    home = tmp_path_factory.mktemp("config")
    os.environ["DSA_MJ_RIG_KEY"] = str(home / "dsa-mj" / "rig.key")
    return home


@pytest.fixture
def rig_key_file(tmp_path) -> Path:
    """A fresh rig key file (hw/auth.py) for an emulator (--key) and its host (--rig-key)."""
    from hw.auth import write_key_file

    path = tmp_path / "rig.key"
    write_key_file(path)
    return path


@pytest.fixture(scope="session")
def params() -> RigParams:
    """The nominal rig (models/dsa.xml)."""
    return RigParams.default()


@pytest.fixture(scope="session")
def design(params) -> Design:
    """The paper's controller design (Sec. 4) for the nominal rig."""
    return make_design(params=params)


@pytest.fixture(scope="session")
def limits(params) -> LoopLimits:
    """The loop's stop limits for the nominal rig."""
    return LoopLimits.from_rig(params)


@pytest.fixture
def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to (the OS's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def strict_rerun():
    """A wrong rerun call raises instead of dropping data with a warning (the recording tests)."""
    import rerun as rr

    before = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(before)
