"""The rig a command drives, chosen by its rig options and built here only: the seeded MuJoCo plant,
or with ``--rig HOST:PORT`` the lab rig over UDP (:class:`hw.driver.UdpRig`) behind the safety
supervisor (:class:`hw.safety.SupervisedRig`), which moves only with ``--arm``: without it, a
command that would drive a lab rig is refused in one line before anything is sent
(:meth:`RigOptions.require_arm`, the one place that rule is written).

The run context (experiments/common.py: ``RunContext.make_rig``) and ``dsa-mj calibrate``
(dsa_mj/cli/calibrate.py) both build their rig with :meth:`RigOptions.make_rig`. It lives in
experiments/ because it joins the simulation (dsa_mj/sim) and the lab-rig path (hw/), and hw/ knows
nothing of MuJoCo but its emulator: this is the lowest floor that sees both, and the commands
(dsa_mj/cli) sit above it. Light to import (the command line's types use
:func:`parse_rig_address`): the rigs' modules load when a rig is built.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from hw.protocol import HOST_LINK_TIMEOUT_S

if TYPE_CHECKING:
    from dsa_mj.params import RigParams
    from dsa_mj.rig import Rig


def parse_rig_address(text: str) -> tuple[str, int]:
    """(host, port) of ``HOST:PORT`` (IPv6 hosts in brackets, ``[::1]:9870``); ValueError with the
    reason for anything else, a port outside 1..65535 included, and an unspecified address
    (``0.0.0.0``, ``::``: every interface of this host, where a server listens, not a rig's
    address). The host's name is not resolved here (the command line's type does,
    dsa_mj/cli/options.py)."""
    host, sep, port = text.strip().rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or not port.isdigit():
        raise ValueError(f"a rig address is HOST:PORT (e.g. 127.0.0.1:9870), got {text!r}")
    if _unspecified(host):
        raise ValueError(f"{host} is not a rig's address (it stands for every interface of this host); "
                         "name the rig, e.g. 127.0.0.1:9870 for an emulator on this machine")
    number = int(port)
    if not 1 <= number <= 65535:
        raise ValueError(f"the rig's port must be in 1..65535, got {number} in {text!r}")
    return host, number


def _unspecified(host: str) -> bool:
    """Is ``host`` 0.0.0.0 or :: (an IP address that names no host)?"""
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:  # a name
        return False


@dataclass
class RigOptions:
    """Which rig a command drives (``--rig``, ``--arm``, ``--rig-timeout``, ``--rig-key``,
    ``--rig-miss-limit``)."""

    rig: str | None = None  #: HOST:PORT of a lab rig, or None: the simulation
    arm: bool = False  #: allow the lab rig to move
    #: the lab rig's link-loss timeout, s (a lock-step emulator needs more)
    rig_timeout_s: float = HOST_LINK_TIMEOUT_S
    #: the lab rig's key file (hw/auth.py); None: hw.auth.default_key_path()
    rig_key: Path | None = None
    #: consecutive missed commands the host's supervisor tolerates before it trips (None: its strict
    #: default, hw.safety.MAX_MISSED_RUN, and a host a tick behind trips); more for timing studies on
    #: a host that stalls: the compiled rig loop may then fall behind by fewer ticks (UdpRig.behind_max)
    rig_miss_limit: int | None = None
    #: the CPU the compiled rig loop's thread is pinned to (None: the OS decides)
    rig_cpu: int | None = None

    def require_arm(self, who: str, doing: str = "running on a lab rig moves it") -> None:
        """The one rule for a lab rig that is not armed: with ``--rig`` and without ``--arm``, whatever
        would move it is refused before anything is sent (SystemExit with one line: exit 2). ``who``
        names the command or experiment, ``doing`` says why it moves the rig. Without ``--rig``
        (the simulated rig) or with ``--arm``: nothing."""
        if self.rig and not self.arm:
            raise SystemExit(f"{who}: {doing}; add --arm to allow that (nothing was sent to {self.rig})")

    def make_rig(self, params: RigParams, seed: int, trial: int = 0) -> Rig:
        """A fresh rig: the MuJoCo plant of ``params`` seeded with ``seed`` (its identity) at ``trial``
        (its randomness: dsa_mj.sim.plant.Plant; a lab rig's every move is a trial of its own), or
        with :attr:`rig` the lab rig at that address behind the supervisor, ``params`` being what the
        host assumes of it (fs, count resolution, limits); without :attr:`arm` a lab rig is refused
        (:meth:`require_arm`: nothing would move, and a run of 0 V outputs ends as if the controller
        had failed)."""
        if not self.rig:
            from dsa_mj.sim.plant import Plant

            return Plant(params, seed=seed, trial=trial)
        self.require_arm("this run")
        from hw.auth import default_key_path, read_key_file
        from hw.driver import UdpRig
        from hw.safety import SafetyLimits, SupervisedRig, Supervisor

        try:
            host, port = parse_rig_address(self.rig)
        except ValueError as e:
            raise SystemExit(f"--rig: {e}") from None
        try:
            key = read_key_file(self.rig_key or default_key_path())
        except ValueError as e:
            raise SystemExit(f"--rig-key: {e}") from None
        supervisor, behind_max = None, 0
        if self.rig_miss_limit is not None:  # a timing study: the host may also fall behind, by fewer
            # ticks than the limit (the stalled tick's own late command is a miss too)
            supervisor = Supervisor(SafetyLimits.from_rig(params, max_missed_run=self.rig_miss_limit))
            behind_max = self.rig_miss_limit - 1
        return SupervisedRig(UdpRig(host, port, key=key, params=params, allow_arm=self.arm,
                                    timeout_s=self.rig_timeout_s, behind_max=behind_max), supervisor,
                             cpu=self.rig_cpu)
