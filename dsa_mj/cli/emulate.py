"""The rig emulator's command-line options and defaults, defined once.

``dsa-mj rig emulate`` (dsa_mj/cli/main.py) and the emulator's own entry point
(``python -m hw.emulator``) both build their parser with :func:`add_emulator_arguments`, and
both serve with :func:`hw.emulator.serve_from_args`, so every flag exists in both. This module
imports nothing heavy (building the ``dsa-mj`` parser must stay fast).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dsa_mj.cli.options import port, positive_seconds, seed
from hw.protocol import DEFAULT_MISS_LIMIT

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 9870
#: default wait for the command after y[n] in wallclock mode, as a fraction of Ts: the rest of
#: the tick is the emulator's own budget (plant step, encode, send)
DEADLINE_FRACTION = 0.5
MODE_CHOICES = ("lockstep", "wallclock")
PLANT_CHOICES = ("mujoco", "linear")  #: dsa_mj.sim.plant.Plant, dsa_mj.sim.linear_rig.LinearRig


def add_emulator_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the emulator's options to ``parser`` (returned); :func:`hw.emulator.serve_from_args` serves."""
    parser.add_argument("--host", default=DEFAULT_HOST,
                        help=f"address to bind, a specific interface (default {DEFAULT_HOST})")
    parser.add_argument("--port", type=port, default=DEFAULT_PORT,
                        help=f"UDP port (default {DEFAULT_PORT}); 0: any free port (printed)")
    parser.add_argument("--mode", choices=MODE_CHOICES, default="lockstep",
                        help="lockstep: each tick waits for its command (deterministic); "
                             "wallclock: the tick clock runs at fs in real time")
    parser.add_argument("--seed", type=seed, default=0, help="seed of the simulated rig")
    parser.add_argument("--plant", choices=PLANT_CHOICES, default="mujoco",
                        help="rig served: the MuJoCo plant or the light linear two-mass model")
    parser.add_argument("--config", type=Path, default=None, metavar="FILE",
                        help="serve the rig this TOML configuration describes (read like dsa-mj run's "
                             "--config; default: models/dsa.xml): a rig the host does not know")
    parser.add_argument("--duration", type=positive_seconds, default=None,
                        help="stop after this many seconds")
    parser.add_argument("--deadline-us", type=float, default=None,
                        help=f"command deadline after y[n], us (default {DEADLINE_FRACTION:g} Ts)")
    parser.add_argument("--miss-limit", type=int, default=DEFAULT_MISS_LIMIT,
                        help=f"consecutive misses that zero the outputs (default {DEFAULT_MISS_LIMIT})")
    parser.add_argument("--stats-json", action="store_true", help="print a JSON summary at exit")
    return parser
