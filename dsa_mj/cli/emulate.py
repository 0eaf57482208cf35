"""``dsa-mj rig emulate``: the simulated rig served behind the frame protocol (:class:`hw.emulator.Emulator`)
until SIGINT / SIGTERM or ``--duration``.

Its options (:data:`EMULATOR_OPTIONS`) fill :class:`EmulatorOptions`, which holds their defaults;
:func:`serve` builds the rig (the MuJoCo plant or the light linear one, from ``--config``), prints the
bound address and the rig key's file on the first line of stdout, serves, and with ``--stats-json``
prints a JSON summary of the target's counters at the end; :func:`keygen` is ``dsa-mj rig keygen``.
This module imports nothing heavy (building the ``dsa-mj`` parser must stay fast): the emulator and
the rigs load when it serves.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from dsa_mj.cli.options import SEED, Option, cpu_index, miss_count, port, positive_seconds
from dsa_mj.runtime.servers import LOOPBACK, exposure_warning
from hw.protocol import DEFAULT_MISS_LIMIT, Mode

DEFAULT_HOST = LOOPBACK
DEFAULT_PORT = 9870
MODE_CHOICES = tuple(mode.name.lower() for mode in Mode)  #: "lockstep", "wallclock"
PLANT_CHOICES = ("mujoco", "linear")  #: dsa_mj.sim.plant.Plant, dsa_mj.sim.linear_rig.LinearRig
#: wallclock engines (hw.emulator.ENGINES): auto = compiled where it can serve the rig, else python
ENGINE_CHOICES = ("auto", "compiled", "python")


@dataclass(frozen=True)
class EmulatorOptions:
    """What the emulator serves and how (SI units but ``deadline_us``, as given)."""

    host: str = DEFAULT_HOST  #: the address to bind: a specific interface
    port: int = DEFAULT_PORT  #: UDP port; 0: any free port (printed)
    mode: str = "lockstep"  #: lockstep | wallclock (hw.protocol.Mode)
    seed: int = 0
    plant: str = "mujoco"  #: one of PLANT_CHOICES
    config: Path | None = None  #: the served rig's configuration (TOML); None: models/dsa.xml
    duration_s: float | None = None  #: stop after this much wall time; None: until a signal
    deadline_us: float | None = None  #: the command deadline after y[n], us; None: the command delay d
    miss_limit: int = DEFAULT_MISS_LIMIT  #: consecutive misses that zero the outputs
    #: the rig's key file (hw/auth.py); None: the default one (hw.auth.default_key_path), made if missing
    key: Path | None = None
    stats_json: bool = False  #: print a JSON summary at exit
    engine: str = "auto"  #: wallclock engine, one of ENGINE_CHOICES
    cpu: int | None = None  #: the CPU to run on (with SCHED_FIFO and mlockall in wallclock mode)
    vary_trials: bool = False  #: each session a new trial of the rig (hw.emulator.Emulator)


EMULATOR_OPTIONS = (
    Option("--host", "host", "address to bind, a specific interface (default {default})"),
    Option("--port", "port", "UDP port (default {default}); 0: any free port (printed)", type=port),
    Option("--mode", "mode", "lockstep: each tick waits for its command (deterministic); wallclock: the tick "
           "clock runs at fs in real time", choices=MODE_CHOICES),
    SEED,
    Option("--plant", "plant", "rig served: the MuJoCo plant or the light linear two-mass model",
           choices=PLANT_CHOICES),
    Option("--config", "config", "serve the rig this TOML configuration describes (read like dsa-mj run's "
           "--config; default: models/dsa.xml): a rig the host does not know", type=Path, metavar="FILE"),
    Option("--duration", "duration_s", "stop after this many seconds", type=positive_seconds,
           metavar="DURATION"),
    Option("--deadline-us", "deadline_us", "command deadline after y[n], us (default: the rig's command "
           "delay d, RigParams.delay_s)", type=float),
    Option("--miss-limit", "miss_limit", "consecutive misses that zero the outputs (default {default})",
           type=miss_count),
    Option("--key", "key", "the rig's key file, which its hosts are given too; default: "
           "~/.config/dsa-mj/rig.key, made if missing", type=Path, metavar="FILE"),
    Option("--stats-json", "stats_json", "print a JSON summary at exit", action="store_true"),
    Option("--engine", "engine", "wallclock engine: compiled (the target keeps 20 kHz in one compiled "
           "kernel; linear plant), python (any plant, every fault), auto (compiled where it can; default)",
           choices=ENGINE_CHOICES),
    Option("--cpu", "cpu", "run on this CPU (wallclock: with SCHED_FIFO and mlockall, when permitted)",
           type=cpu_index, metavar="N"),
    Option("--vary-trials", "vary_trials", "each session (each move) draws the floor and the sensor noise "
           "afresh, the friction map and the disturbances staying: a lab rig's move-to-move randomness, for "
           "repeated moves and learning (default: every session the same)", action="store_true"),
)


def rig_key(path: Path | None) -> tuple[bytes, Path, bool]:
    """(key, its file, made now) for ``--key``: the file given (which must hold a key), or the default
    one, made if it is missing. ValueError (one line) for a file that is not a key."""
    from hw.auth import default_key_path, read_key_file, write_key_file

    if path is not None:
        return read_key_file(path), path, False
    path = default_key_path()
    try:
        return write_key_file(path), path, True
    except FileExistsError:
        return read_key_file(path), path, False


def keygen(path: Path | None, force: bool) -> int:
    """``dsa-mj rig keygen``: a fresh rig key in ``path`` (default: hw.auth.default_key_path), kept if
    one is there unless ``force``; the exit code (2 and one line when it cannot be written)."""
    from hw.auth import default_key_path, write_key_file

    path = path or default_key_path()
    try:
        write_key_file(path, overwrite=force)
    except FileExistsError:
        print(f"dsa-mj rig keygen: {path} exists (kept; --force replaces it, and locks out every host and "
              f"target holding the old key)", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"dsa-mj rig keygen: cannot write {path}: {e.strerror or e}", file=sys.stderr)
        return 2
    print(f"dsa-mj rig keygen: a new rig key in {path}: give the target (rig emulate --key) and each host "
          f"(--rig-key) this file")
    return 0


def serve(options: EmulatorOptions) -> int:
    """Serve the simulated rig until interrupted (SIGINT / SIGTERM) or ``options.duration_s``; the exit
    code (2 for options the emulator refuses, in one line)."""
    import os

    import numpy as np

    from dsa_mj.params import RigParams
    from dsa_mj.sim.linear_rig import LinearRig
    from hw.emulator import Emulator
    from hw.realtime import release_realtime, request_realtime
    from hw.target_loop import unsupported

    config, plant, seed = options.config, options.plant, options.seed
    deadline_s = None if options.deadline_us is None else options.deadline_us / 1e6
    try:
        if plant not in PLANT_CHOICES:
            raise ValueError(f"unknown plant {plant!r}; choose {' or '.join(map(repr, PLANT_CHOICES))}")
        params = RigParams.from_toml(config) if config is not None else RigParams.default()
        if plant == "linear":
            rig = LinearRig(params, seed)
        else:
            from dsa_mj.sim.plant import Plant

            rig = Plant(params, seed=seed)
        if options.engine not in ENGINE_CHOICES:
            raise ValueError(f"unknown engine {options.engine!r}; choose {', '.join(ENGINE_CHOICES)}")
        key, key_path, made = rig_key(options.key)
        em = Emulator(rig, options.host, options.port, options.mode, seed=seed, deadline_s=deadline_s,
                      miss_limit=options.miss_limit, key=key, engine=options.engine,
                      vary_trials=options.vary_trials)
    except (OSError, ValueError) as e:  # a bad --config (ConfigError) included
        print(f"dsa-mj rig emulate: {e}", file=sys.stderr)
        return 2
    if em.mode is Mode.WALLCLOCK and em.engine == "python" and options.engine == "auto":
        print(f"dsa-mj rig emulate: note: {unsupported(rig, em.faults)}; serving on the python engine",
              file=sys.stderr, flush=True)
    scheduling = None
    if em.mode is Mode.WALLCLOCK:
        scheduling = request_realtime(cpu=options.cpu)  # the kernel's worker thread inherits it
    elif options.cpu is not None:
        os.sched_setaffinity(0, {options.cpu})
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    h, p = em.address
    source = f" from {config}" if config is not None else ""
    engine = f" ({em.engine} engine)" if em.mode is Mode.WALLCLOCK else ""
    realtime = "" if scheduling is None else "; real-time: " + ", ".join(
        f"{k} {v}" for k, v in scheduling.as_dict().items())
    print(f"dsa-mj rig emulator: {em.mode.name.lower()} mode{engine}, {plant} plant{source}, "
          f"fs = {em.fs:g} Hz, listening on {h}:{p}, rig key {key_path}{' (made now)' if made else ''}"
          f"{realtime}", flush=True)
    if scheduling is not None and scheduling.note():
        print(f"dsa-mj rig emulate: {scheduling.note()}", file=sys.stderr, flush=True)
    if warning := exposure_warning(h, (p,), "can reach the rig"):
        print(f"dsa-mj rig emulate: {warning}", file=sys.stderr, flush=True)
    try:
        em.serve(stop, options.duration_s)
    finally:
        em.close()
        if scheduling is not None:
            release_realtime()
    if options.stats_json:
        lat = em.latencies_s()
        st = em.stats
        out = {"engine": em.engine, "deadline_s": em.deadline_s, "miss_limit": em.miss_limit,
               "sessions": st.sessions, "ticks": st.ticks, "commands": st.commands, "missed": st.missed,
               "stale": st.stale, "overruns": st.overruns, "reanchored": st.reanchored, "foreign": st.foreign,
               "reset_refused": st.reset_refused, "reset_repeated": st.reset_repeated,
               "unauthenticated": st.unauthenticated, "late_read": st.late_read,
               "out_of_range": st.out_of_range,
               "link_watchdog": st.link_watchdog, "armed": em.armed, "applied_V": list(em.applied),
               "rejected": {r.value: v for r, v in st.rejected.items()},
               "scheduling": None if scheduling is None else scheduling.as_dict(), "latency_n": len(lat)}
        if len(lat):
            out.update({f"latency_{k}_s": float(np.quantile(lat, q))
                        for k, q in (("median", 0.5), ("p99", 0.99), ("p999", 0.999))})
            out["latency_max_s"] = float(lat.max())
        print(json.dumps(out), flush=True)
    return 0
