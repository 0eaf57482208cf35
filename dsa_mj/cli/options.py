"""Command-line values checked where they are parsed: argparse ``type=`` functions that turn bad
input into one line and exit code 2, before any work starts.

    p.add_argument("--seed", type=seed)            # an integer >= 0
    p.add_argument("--config", type=config_file)   # an existing UTF-8 TOML file
    p.add_argument("--out", type=output_folder)    # a folder that is (or can be made) writable
    p.add_argument("--rig", type=rig_address)      # HOST:PORT, port 1..65535
    p.add_argument("--rig-timeout", type=positive_seconds)
    p.add_argument("--port", type=web_port)        # a web viewer's page port, 1..65534
    add_web_arguments(p)                           # --web-port, --web-host, --keep-serving

Each raises ``argparse.ArgumentTypeError`` with the reason; :class:`OneLineParser` prints it as a
single line ``PROG: error: argument --seed: ...`` (argparse's own ``error`` adds the usage line).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tomllib
from pathlib import Path
from typing import NoReturn


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (exit code 2), without the usage."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message.splitlines()[0] if message else 'bad arguments'}\n")


def seed(text: str) -> int:
    """A seed: an integer >= 0 (numpy's SeedSequence refuses negative ones)."""
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"seed must be >= 0, got {value}")
    return value


def _positive(text: str, what: str) -> float:
    """``text`` as a finite number > 0, else ArgumentTypeError "must be WHAT > 0"."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"must be {what} > 0, got {text!r}")
    return value


def _integer_in(text: str, lo: int, hi: int, what: str) -> int:
    """``text`` as an integer in lo..hi, else ArgumentTypeError "WHAT must be an integer in lo..hi"."""
    try:
        value = int(text, 10)
    except ValueError:
        value = lo - 1
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"{what} must be an integer in {lo}..{hi}, got {text!r}")
    return value


def positive_seconds(text: str) -> float:
    """A duration in seconds: a finite number > 0."""
    return _positive(text, "a number of seconds")


def positive_kg(text: str) -> float:
    """A mass in kg: a finite number > 0."""
    return _positive(text, "a mass in kg")


def config_file(text: str) -> Path:
    """An existing, readable UTF-8 TOML file (its keys and values are checked when it is loaded,
    dsa_mj.params.load_rig_config)."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"config file not found: {path}")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a folder, not a TOML file")
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise argparse.ArgumentTypeError(f"cannot read {path}: {e.strerror or e}") from None
    try:
        tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise argparse.ArgumentTypeError(f"{path} is not a text (UTF-8 TOML) file") from None
    except tomllib.TOMLDecodeError as e:
        raise argparse.ArgumentTypeError(f"{path} is not valid TOML: {e}") from None
    return path


def output_folder(text: str) -> Path:
    """A folder the run can write into: an existing writable folder, or a path whose nearest
    existing parent is a writable folder (it is made when the run starts)."""
    if not text:
        raise argparse.ArgumentTypeError("the output folder must not be empty")
    path = Path(text)
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        what = "is a file" if probe == path else f"is inside {probe}, which is a file"
        raise argparse.ArgumentTypeError(f"output folder {path} {what}")
    if not os.access(probe, os.W_OK | os.X_OK):
        where = "" if probe == path else f" ({probe} is not)"
        raise argparse.ArgumentTypeError(f"output folder {path} is not writable{where}")
    return path


def parse_rig_address(text: str) -> tuple[str, int]:
    """(host, port) of ``HOST:PORT`` (IPv6 hosts in brackets, ``[::1]:9870``); ValueError with the
    reason for anything else, a port outside 1..65535 included."""
    host, sep, port = text.strip().rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or not port.isdigit():
        raise ValueError(f"a rig address is HOST:PORT (e.g. 127.0.0.1:9870), got {text!r}")
    number = int(port)
    if not 1 <= number <= 65535:
        raise ValueError(f"the rig's port must be in 1..65535, got {number} in {text!r}")
    return host, number


def rig_address(text: str) -> str:
    """A ``HOST:PORT`` rig address (:func:`parse_rig_address`), returned as given."""
    try:
        parse_rig_address(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def port(text: str) -> int:
    """A UDP port to listen on: 0 (any free port) .. 65535."""
    return _integer_in(text, 0, 65535, "port")


def web_port(text: str) -> int:
    """The web viewer's page port P (its data on P + 1): 1 .. 65534."""
    return _integer_in(text, 1, 65534, "the page port P (its data on P + 1)")


DEFAULT_WEB_PORT = 9090  #: a web viewer's page port (rerun's default; its data on the next port)
DEFAULT_WEB_HOST = "127.0.0.1"  #: a web viewer binds to this machine only unless told otherwise


def add_web_arguments(p: argparse.ArgumentParser) -> None:
    """``--web-port P``, ``--web-host ADDR``, ``--keep-serving``: where a ``--rerun web`` viewer
    serves (``run``, ``reproduce``, ``calibrate``); read them with :func:`web_settings`."""
    p.add_argument("--web-port", type=web_port, default=None, metavar="P",
                   help=f"with --rerun web: the viewer page's port (default {DEFAULT_WEB_PORT}; its data "
                        "on P + 1)")
    p.add_argument("--web-host", default=None, metavar="ADDR",
                   help=f"with --rerun web: bind address (default {DEFAULT_WEB_HOST}, this machine: reach "
                        "it over ssh -L; 0.0.0.0 for every interface)")
    p.add_argument("--keep-serving", action="store_true", default=None,
                   help="with --rerun web: keep the viewer up after the run until Ctrl-C")


def web_settings(a: argparse.Namespace) -> tuple[int, str, bool]:
    """(port, host, keep_serving) of :func:`add_web_arguments`' options, defaults filled in; any of
    them without ``--rerun web`` is refused in one line (SystemExit with the message: exit 2)."""
    given = [name for name, v in (("--web-port", a.web_port), ("--web-host", a.web_host),
                                  ("--keep-serving", a.keep_serving)) if v is not None]
    if given and a.rerun != "web":
        raise SystemExit(f"{', '.join(given)}: go with --rerun web")
    return (a.web_port or DEFAULT_WEB_PORT, a.web_host or DEFAULT_WEB_HOST, bool(a.keep_serving))


def fail(prog: str, message: str) -> NoReturn:
    """Print ``PROG: MESSAGE`` as one line on stderr and exit with code 2 (a user error)."""
    print(f"{prog}: {message.splitlines()[0] if message else 'error'}", file=sys.stderr, flush=True)
    raise SystemExit(2)
