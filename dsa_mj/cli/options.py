"""The command line's options, each declared once, and the types that check their values.

An :class:`Option` is one flag with the field of the options object it fills, its type and its help;
its default is that field's, in the options class the command fills (a dataclass:
``experiments.common.RunOptions``, ``dsa_mj.cli.calibrate.CalibrateOptions``, ...), and a help that
names it says "{default}". A command lists the options it takes (:data:`RUN_OPTIONS`, the groups
:data:`RIG_OPTIONS` and :data:`WEB_OPTIONS` shared by ``run``, ``reproduce`` and ``calibrate``),
:func:`add_options` puts them on its parser, :func:`options_from` builds its options object from
what was parsed::

    add_options(parser, RunOptions, RUN_OPTIONS)
    options = options_from(RunOptions, parser.parse_args(argv), RUN_OPTIONS)

The types (argparse ``type=``) turn bad input into one line and exit code 2, before any work starts:
:func:`seed` (an integer >= 0), :func:`config_file` (an existing UTF-8 TOML file),
:func:`output_folder` (a folder that is, or can be made, writable), :func:`rig_address` (HOST:PORT,
port 1..65535, a host that resolves), :func:`output_file`, :func:`positive_seconds`, :func:`port`,
:func:`web_port` (a web viewer's page port, 1..65534). Each raises ``argparse.ArgumentTypeError`` with
the reason; :class:`OneLineParser` prints it as a single line ``PROG: error: argument --seed: ...``
(argparse's own ``error`` adds the usage line). Light to import: building the ``dsa-mj`` parser loads
nothing heavy.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import socket
import tomllib
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Any, NoReturn, TypeVar

from dsa_mj.runtime.inputs import InputError, read_input
from dsa_mj.runtime.servers import DEFAULT_WEB_HOST, DEFAULT_WEB_PORT
from experiments.rigs import parse_rig_address
from experiments.user_controller import FORMS, ControllerError, parse_spec
from hw.protocol import MISS_LIMIT_MAX

Options = TypeVar("Options")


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


def cpu_index(text: str) -> int:
    """A CPU number this process may run on."""
    import os

    allowed = sorted(os.sched_getaffinity(0))
    try:
        value = int(text, 10)
    except ValueError:
        value = -1
    if value not in allowed:
        raise argparse.ArgumentTypeError(f"the CPU must be one of {', '.join(map(str, allowed))} (this "
                                         f"process's), got {text!r}")
    return value


def miss_count(text: str) -> int:
    """A consecutive-miss limit (the target's watchdog, the host's supervisor): an integer in
    1 .. MISS_LIMIT_MAX (what the INFO frame carries)."""
    try:
        value = int(text, 10)
    except ValueError:
        value = 0
    if not 1 <= value <= MISS_LIMIT_MAX:
        raise argparse.ArgumentTypeError(f"the miss limit must be an integer in 1..{MISS_LIMIT_MAX}, "
                                         f"got {text!r}")
    return value


def positive_kg(text: str) -> float:
    """A mass in kg: a finite number > 0."""
    return _positive(text, "a mass in kg")


def config_file(text: str) -> Path:
    """An existing, readable UTF-8 TOML file of at most 1 MiB, or a pipe (``/dev/stdin``, ``<(...)``)
    that delivers one within 10 s (dsa_mj/runtime/inputs.py; its keys and values are checked when it
    is loaded, dsa_mj.params.load_rig_config, which gets the same bytes)."""
    path = Path(text)
    try:
        raw = read_input(path, "config")  # a stream's bytes are kept for the load: read once
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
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


def output_file(text: str) -> Path:
    """A file a command writes (``export --output``): not a folder, in a folder that is, or can be
    made, writable (:func:`output_folder`)."""
    if not text:
        raise argparse.ArgumentTypeError("the output file must not be empty")
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"output file {path} is a folder")
    try:
        output_folder(str(path.parent))
    except argparse.ArgumentTypeError as e:
        raise argparse.ArgumentTypeError(f"cannot write {path}: {e}") from None
    return path


def rig_address(text: str) -> str:
    """A ``HOST:PORT`` rig address (:func:`experiments.rigs.parse_rig_address`: not 0.0.0.0) whose
    host resolves, returned as given."""
    try:
        host, number = parse_rig_address(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    try:
        socket.getaddrinfo(host, number, type=socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as e:  # socket.gaierror: no such host
        reason = getattr(e, "strerror", None) or e
        raise argparse.ArgumentTypeError(f"the rig's host {host!r} cannot be resolved: {reason}") from None
    return text


def controller_spec(text: str) -> str:
    """``--controller``: MODULE:NAME or FILE.py:NAME, the file there
    (:func:`experiments.user_controller.parse_spec`); returned as given (imported and probed when the
    run starts, before anything moves)."""
    try:
        parse_spec(text)
    except ControllerError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--controller ")) from None
    return text


def port(text: str) -> int:
    """A UDP port to listen on: 0 (any free port) .. 65535."""
    return _integer_in(text, 0, 65535, "port")


def web_port(text: str) -> int:
    """The web viewer's page port P (its data on P + 1): 1 .. 65534."""
    return _integer_in(text, 1, 65534, "the page port P (its data on P + 1)")


# ---- options ----------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Option:
    """One command-line option: its flag, the field of the options object it fills (argparse's
    ``dest`` too), how its value is read (``type``, ``choices``; ``action`` "store_true" /
    "store_false" for a switch without a value), its ``metavar`` and its help ("{default}" in it:
    the field's default). ``goes_with`` (flag, value): it is refused unless that option has that
    value (the web viewer's options without ``--rerun web``)."""

    flag: str
    field: str
    help: str
    type: Callable[[str], Any] | None = None
    metavar: str | None = None
    choices: tuple[str, ...] | None = None
    action: str | None = None
    goes_with: tuple[str, str] | None = None

    def add_to(self, parser: Any, default: Any) -> argparse.Action:
        """Add it to ``parser`` (a parser or a group of one); ``default``: its field's, for the help. An
        option not given leaves no attribute in the parsed namespace (the options class's default
        applies: :func:`options_from`)."""
        how = {name: value for name, value in (("type", self.type), ("metavar", self.metavar),
                                               ("choices", self.choices), ("action", self.action))
               if value is not None}
        return parser.add_argument(self.flag, dest=self.field, default=argparse.SUPPRESS,
                                   help=self.help.format(default=default), **how)


def field_defaults(options_class: type) -> dict[str, Any]:
    """{field: default} of a dataclass of options."""
    return {f.name: f.default if f.default_factory is dataclasses.MISSING else f.default_factory()
            for f in dataclasses.fields(options_class)}


def add_options(parser: argparse.ArgumentParser, options_class: type, options: Sequence[Option],
                exclusive: Collection[Option] = ()) -> None:
    """Add ``options`` to ``parser`` in their order, each with the default of its field of
    ``options_class``; those in ``exclusive`` exclude one another."""
    defaults = field_defaults(options_class)
    group = parser.add_mutually_exclusive_group() if exclusive else None
    for option in options:
        if option.field not in defaults:
            raise TypeError(f"{options_class.__name__} has no field {option.field!r} for {option.flag}")
        option.add_to(group if option in exclusive else parser, defaults[option.field])


def options_from(options_class: Callable[..., Options], args: argparse.Namespace,
                 options: Sequence[Option]) -> Options:
    """The options object of a parsed command line: the field of each option given is its value,
    the others keep their defaults. An option given without the option value it goes with is
    refused in one line (SystemExit with the message: exit 2)."""
    given = {o.field: getattr(args, o.field) for o in options if hasattr(args, o.field)}
    defaults = field_defaults(options_class)
    for flag, value in dict.fromkeys(o.goes_with for o in options if o.goes_with):
        gate = next(o for o in options if o.flag == flag)
        stray = [o.flag for o in options if o.goes_with == (flag, value) and o.field in given]
        if stray and given.get(gate.field, defaults[gate.field]) != value:
            raise SystemExit(f"{', '.join(stray)}: go with {flag} {value}")
    return options_class(**given)


#: the seed, the output folder and how much is printed: every command that runs a rig
SEED = Option("--seed", "seed", "seed of every random process (default {default})", type=seed)
OUT = Option("--out", "out", "output folder (default {default}/)", type=output_folder)
QUIET = Option("--quiet", "quiet", "no progress or table output", action="store_true")

#: which rig a command drives (experiments.rigs.RigOptions): ``run``, ``reproduce``, ``calibrate``
RIG = Option("--rig", "rig", "run against a lab rig", type=rig_address, metavar="HOST:PORT")
ARM = Option("--arm", "arm", "allow the lab rig to move (with --rig)", action="store_true")
RIG_TIMEOUT = Option("--rig-timeout", "rig_timeout_s", "link-loss timeout with --rig, s "
                     "(default {default:g}; more for a lock-step emulator)", type=positive_seconds,
                     metavar="S")
RIG_KEY = Option("--rig-key", "rig_key", "the lab rig's key file, the target's own (default "
                 "~/.config/dsa-mj/rig.key; dsa-mj rig keygen makes one)", type=Path, metavar="FILE")
RIG_MISS_LIMIT = Option("--rig-miss-limit", "rig_miss_limit", "consecutive missed commands the host's "
                        "supervisor tolerates before it trips; the compiled rig loop may then fall fewer "
                        "ticks behind (default 5, and none behind: strict; more for timing studies on a "
                        "host that stalls, with the target's own `rig emulate --miss-limit`)",
                        type=miss_count, metavar="N")
RIG_CPU = Option("--rig-cpu", "rig_cpu", "the CPU the compiled rig loop's thread runs on against a "
                 "wall-clock target (pinned, when permitted; default: wherever the OS puts it; away from "
                 "an emulator's --cpu on the same host)", type=cpu_index, metavar="N")
RIG_OPTIONS = (RIG, ARM, RIG_TIMEOUT, RIG_KEY, RIG_MISS_LIMIT, RIG_CPU)

#: where a ``--rerun web`` viewer serves: ``run``, ``reproduce``, ``calibrate``
WITH_WEB = ("--rerun", "web")
WEB_PORT = Option("--web-port", "web_port", f"with --rerun web: the viewer page's port (default "
                  f"{DEFAULT_WEB_PORT}; its data on P + 1)", type=web_port, metavar="P", goes_with=WITH_WEB)
WEB_HOST = Option("--web-host", "web_host", f"with --rerun web: bind address (default {DEFAULT_WEB_HOST}, "
                  "this machine: reach it over ssh -L; 0.0.0.0 for every interface)", metavar="ADDR",
                  goes_with=WITH_WEB)
KEEP_SERVING = Option("--keep-serving", "keep_serving", "with --rerun web: keep the viewer up after the run "
                      "until Ctrl-C", action="store_true", goes_with=WITH_WEB)
WEB_OPTIONS = (WEB_PORT, WEB_HOST, KEEP_SERVING)

#: an experiment's run (experiments.common.RunOptions): ``run``, ``reproduce``, ``python -m experiments.NAME``
RERUN = Option("--rerun", "rerun", "rerun recording: save (default), spawn a live native viewer, web (serve "
               "a live web viewer to a browser; the URL is printed), or off",
               choices=("off", "save", "spawn", "web"))
SMOKE = Option("--smoke", "smoke", "short horizon, for tests", action="store_true")
CONFIG = Option("--config", "config", "TOML file overriding rig parameters", type=config_file)
DESIGN_CONFIG = Option("--design-config", "design_config", "design the controllers from this configuration "
                       "instead of the rig's own (model mismatch; read like --config)", type=config_file,
                       metavar="FILE")
TRAJECTORY = Option("--trajectory", "trajectory", "also run this move file, e.g. fastest_move's "
                    "best_move.toml (fast_positioning)", type=Path, metavar="FILE")
CONTROLLER = Option("--controller", "controller", "your controller in place of the paper's: NAME(design, "
                    "**params) returns it, params the [controller] table of the config; checked before "
                    "anything moves (docs/your-controller.md)", type=controller_spec,
                    metavar=FORMS.replace(" or ", "|"))
RUN_OPTIONS = (SEED, SMOKE, OUT, RERUN, *WEB_OPTIONS, CONFIG, DESIGN_CONFIG, *RIG_OPTIONS, QUIET, TRAJECTORY,
               CONTROLLER)
FEEDFORWARD = Option("--feedforward", "feedforward", "apply a learned feedforward (dsa-mj learn's "
                     "feedforward.npz) to the run it was learned for", type=Path, metavar="FILE")
LEARN = Option("--learn", "learn", "fastest_move: learn a feedforward for the shortest candidate moves on "
               "each evaluation seed's rig (tuning trials), judge it on fresh trials of that rig; minutes",
               action="store_true")
#: ``dsa-mj run`` (one experiment): RUN_OPTIONS, a learned feedforward, learning (the studies that take it)
ONE_RUN_OPTIONS = (*RUN_OPTIONS, FEEDFORWARD, LEARN)


def trial_count(text: str) -> int:
    """A number of trials: an integer in 1..1000."""
    return _integer_in(text, 1, 1000, "the number of trials")


def twin_trial_count(text: str) -> int:
    """The twin check's moves per trajectory: an integer in 2..1000 (a spread needs two)."""
    return _integer_in(text, 2, 1000, "the number of twin-check trials")


def learning_gain(text: str) -> float:
    """An ILC learning gain: a number in (0, 1]."""
    value = _positive(text, "a learning gain")
    if value > 1:
        raise argparse.ArgumentTypeError(f"the learning gain must be in (0, 1], got {text!r}")
    return value


def frequency_hz(text: str) -> float:
    """A frequency in Hz: a finite number > 0."""
    return _positive(text, "a frequency in Hz")


TRIALS = Option("--trials", "trials", "trials of the move (default {default})", type=trial_count, metavar="N")
GAIN = Option("--gain", "gain", "the learning gain gamma, in (0, 1] (default {default:g})",
              type=learning_gain)
Q_CUTOFF = Option("--q-cutoff", "q_cutoff_hz", "the Q filter's cutoff to start from, Hz (lowered until the "
                  "learning converges on the model; default {default:g})", type=frequency_hz, metavar="HZ")
#: ``dsa-mj learn MOVE``
LEARN_OPTIONS = (TRIALS, GAIN, Q_CUTOFF, SEED, SMOKE, OUT, RERUN, *WEB_OPTIONS, CONFIG, DESIGN_CONFIG,
                 *RIG_OPTIONS, QUIET, CONTROLLER)
#: ``dsa-mj repeat MOVE``
REPEAT_OPTIONS = (TRIALS, SEED, SMOKE, OUT, RERUN, *WEB_OPTIONS, CONFIG, *RIG_OPTIONS, QUIET, CONTROLLER,
                  FEEDFORWARD)
