"""Rerun's web viewer served from this machine: a saved recording, or a live run streaming to it.

A headless host (the lab rig's, reached over ssh) has no display for the native viewer; the
rerun binary shipped in the rerun-sdk wheel can serve the viewer to a browser instead:

    rerun --serve-web --web-viewer-port P --port G --bind ADDR [FILE.rrd]

serves the viewer's page on P and a gRPC message proxy on G, both bound to ADDR (rerun 0.41
binds to 0.0.0.0 unless ``--bind`` says otherwise, and accepts only an IP address there). The
page loads the data from the proxy named in its URL, so a browser must reach both ports::

    http://ADDR:P/?url=rerun%2Bhttp%3A%2F%2FADDR%3AG%2Fproxy

Without FILE the proxy waits for SDK clients: a live recording streams to it with
``rr.GrpcSink(viewer.grpc_url)`` next to an ``rr.FileSink`` (see :func:`live_sinks`), and the proxy
buffers everything for browsers that connect later (``--server-memory-limit``, 1 GiB by default).

:class:`WebViewer` runs that child process: it refuses ports already in use, waits until both
ports answer (bounded; the child's last output lines in the error if it fails), and stops the
child on leaving (SIGTERM, then SIGKILL); bound beyond the loopback, it says so in one line on stderr
(:func:`dsa_mj.runtime.servers.exposure_warning`: anyone who can reach the ports sees the run). The
child runs in its own session, so a Ctrl-C in the terminal reaches only this process, which stops it
in order; on Linux it also gets SIGTERM if this process dies without cleaning up
(``PR_SET_PDEATHSIG``), so no viewer is left behind.
:func:`serve_web` is ``dsa-mj view --web``: serve one recording until Ctrl-C or SIGTERM.

:class:`LiveViewer` is ``--rerun web`` of the long commands: a viewer the run streams to while it
goes on, optionally kept up after it ends.

This module never imports mujoco; it imports rerun's SDK only in :func:`live_sinks`.
"""

from __future__ import annotations

import collections
import errno
import importlib.util
import ipaddress
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from dsa_mj.runtime.interrupts import Interrupts, accept_interrupt, interrupt_requested
from dsa_mj.runtime.servers import DEFAULT_WEB_HOST, DEFAULT_WEB_PORT, exposure_warning, is_loopback

STARTUP_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 5.0
LOG_TAIL_LINES = 40


def viewer_executable() -> Path:
    """The rerun viewer shipped in the rerun-sdk wheel (or $RERUN_CLI_PATH)."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        path = Path(override)
    else:
        spec = importlib.util.find_spec("rerun_cli")
        if spec is None or not spec.submodule_search_locations:
            raise FileNotFoundError("the rerun viewer is missing: pip install 'rerun-sdk>=0.41,<0.42'")
        exe = "rerun.exe" if os.name == "nt" else "rerun"
        path = Path(next(iter(spec.submodule_search_locations))) / exe
    if not path.is_file():
        raise FileNotFoundError(f"the rerun viewer is missing at {path}: reinstall rerun-sdk")
    return path


def bind_address(host: str) -> str:
    """The IP address to bind for ``host`` (an IP, or a name resolved here: rerun takes only IPs).

    Raises ValueError with a one-line message for a name that does not resolve.
    """
    host = host.strip().strip("[]")
    try:
        return str(ipaddress.ip_address(host))
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise ValueError(f"host {host!r} is not an IP address and does not resolve ({e.strerror})") from None
    addresses = [str(info[4][0]) for info in infos]
    v4 = [a for a in addresses if ":" not in a]
    return (v4 or addresses)[0]


def _is_any(address: str) -> bool:
    return ipaddress.ip_address(address).is_unspecified


def connect_address(address: str) -> str:
    """Where this machine reaches a server bound to ``address`` (the loopback for 0.0.0.0 / ::)."""
    if _is_any(address):
        return "::1" if ipaddress.ip_address(address).version == 6 else "127.0.0.1"
    return address


def _is_loopback_name(name: str) -> bool:
    try:
        infos = socket.getaddrinfo(name, None, type=socket.SOCK_STREAM)
    except OSError:
        return True  # a name that does not resolve is no use to another machine either
    return all(ipaddress.ip_address(str(i[4][0]).split("%")[0]).is_loopback for i in infos)


def _outbound_ip() -> str | None:
    """This machine's address on its default route (a UDP connect sends nothing), or None."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: only the route is looked up
            ip = str(s.getsockname()[0])
    except OSError:
        return None
    return None if ipaddress.ip_address(ip).is_loopback or ipaddress.ip_address(ip).is_unspecified else ip


def public_address(address: str) -> str:
    """The host name (or address) other machines should use for a server bound to ``address``:
    for 0.0.0.0 / :: this machine's name if it resolves beyond the loopback, else its address on
    the default route."""
    if not _is_any(address):
        return address
    name = socket.getfqdn()
    if name and not _is_loopback_name(name):
        return name
    return _outbound_ip() or socket.gethostname()


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def grpc_url(host: str, grpc_port: int) -> str:
    """The message proxy's address for SDK sinks and viewers: ``rerun+http://HOST:G/proxy``."""
    return f"rerun+http://{_url_host(host)}:{grpc_port}/proxy"


def viewer_url(host: str, port: int, grpc_port: int) -> str:
    """The page to open: the viewer on ``port``, loading from the proxy on ``grpc_port``, both on ``host``."""
    source = urllib.parse.quote(grpc_url(host, grpc_port), safe="")
    return f"http://{_url_host(host)}:{port}/?url={source}"


def port_in_use(address: str, port: int) -> bool:
    """Whether something already listens on (address, port): binding there fails."""
    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as rerun's listeners: TIME_WAIT is free
        try:
            s.bind((address, port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                return True
            raise WebViewerError(f"cannot bind {address}: {e.strerror} (not an address of this "
                                 "machine?)") from None
    return False


def free_port(address: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on now (the OS's pick; another process may take it later)."""
    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((address, 0))
        return int(s.getsockname()[1])


def _answers(address: str, port: int, timeout_s: float = 0.5) -> bool:
    try:
        with socket.create_connection((address, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def _parent_death_signal() -> Callable[[], None] | None:
    """A preexec function asking Linux to SIGTERM the child when its parent thread dies."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, before the fork
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig, sigterm = 1, int(signal.SIGTERM)
    prctl.argtypes = (ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong)
    parent = os.getpid()

    def preexec() -> None:
        prctl(pr_set_pdeathsig, sigterm, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the request took effect
            os._exit(1)

    return preexec


class WebViewerError(RuntimeError):
    """The web viewer could not start, or stopped on its own."""


class WebViewer:
    """``rerun --serve-web`` as a child process, with a saved recording or waiting for a live one.

    rrd_path: the recording to serve, or None for a proxy that live recordings stream to.
    port: the viewer page's port (default 9090); grpc_port: the message proxy's (default port + 1).
    host: bind address, an IP or a name resolved to one (default 127.0.0.1: this machine only;
        "0.0.0.0" for every interface).
    executable: the rerun binary (default :func:`viewer_executable`).
    log: where the child's output goes (default stderr; rerun's INFO lines are silenced unless
        RUST_LOG says otherwise); the last lines are kept for error messages either way.
    server_memory_limit: the proxy's buffer for late browsers (rerun's --server-memory-limit).

    Use it as a context manager (``with WebViewer(path) as v: ... v.url``); the child is stopped
    on leaving, also on an exception. Start it from a thread that outlives it (the main thread):
    on Linux the child is signalled when the thread that started it ends.
    """

    def __init__(self, rrd_path: Path | str | None = None, *, port: int = DEFAULT_WEB_PORT,
                 grpc_port: int | None = None, host: str = DEFAULT_WEB_HOST,
                 executable: Path | str | None = None,
                 log: TextIO | None = None, startup_timeout_s: float = STARTUP_TIMEOUT_S,
                 server_memory_limit: str | None = None, extra_args: Sequence[str] = ()):
        self.rrd_path = None if rrd_path is None else Path(rrd_path)
        if self.rrd_path is not None and not self.rrd_path.is_file():
            raise FileNotFoundError(f"no recording at {self.rrd_path}")
        self.port = int(port)
        self.grpc_port = self.port + 1 if grpc_port is None else int(grpc_port)
        for name, p in (("port", self.port), ("gRPC port", self.grpc_port)):
            if not 1 <= p <= 65535:
                raise ValueError(f"{name} {p} must be in 1-65535")
        if self.port == self.grpc_port:
            raise ValueError(f"the viewer page and the gRPC proxy need two ports, got {self.port} twice")
        self.bind = bind_address(host)
        self.executable = Path(executable) if executable is not None else viewer_executable()
        self.log = log
        self.startup_timeout_s = float(startup_timeout_s)
        self.server_memory_limit = server_memory_limit
        self.extra_args = tuple(extra_args)
        self.process: subprocess.Popen[str] | None = None
        self.tail: collections.deque[str] = collections.deque(maxlen=LOG_TAIL_LINES)
        self._reader: threading.Thread | None = None

    # ---------------------------------------------------------------- addresses
    @property
    def local_host(self) -> str:
        """The address this machine reaches the servers at."""
        return connect_address(self.bind)

    @property
    def url(self) -> str:
        """The viewer page for a browser on this machine (or through an ssh tunnel)."""
        return viewer_url(self.local_host, self.port, self.grpc_port)

    @property
    def public_url(self) -> str:
        """The viewer page for a browser on another machine (the host name when bound to every interface)."""
        return viewer_url(public_address(self.bind), self.port, self.grpc_port)

    @property
    def grpc_url(self) -> str:
        """The proxy's address for ``rr.GrpcSink`` (live recordings) on this machine."""
        return grpc_url(self.local_host, self.grpc_port)

    def command(self) -> list[str]:
        """The child's command line."""
        args = [str(self.executable), "--serve-web", "--web-viewer-port", str(self.port),
                "--port", str(self.grpc_port), "--bind", self.bind]
        if self.server_memory_limit:
            args += ["--server-memory-limit", self.server_memory_limit]
        args += list(self.extra_args)
        if self.rrd_path is not None:
            args.append(str(self.rrd_path))
        return args

    # ---------------------------------------------------------------- life cycle
    def start(self) -> WebViewer:
        """Start the child and wait until both ports answer; raise WebViewerError if it fails."""
        if self.process is not None:
            raise RuntimeError("this web viewer was started already")
        for name, p in (("viewer", self.port), ("gRPC", self.grpc_port)):
            if port_in_use(self.bind, p):
                raise WebViewerError(f"{name} port {p} on {self.bind} is in use (another viewer?): "
                                     "choose another port")
        env = dict(os.environ)
        env.setdefault("RUST_LOG", "warn")  # rerun's INFO lines repeat what this module prints
        self.process = subprocess.Popen(
            self.command(), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, errors="replace", bufsize=1, env=env, start_new_session=True,
            preexec_fn=_parent_death_signal())
        self._reader = threading.Thread(target=self._read_output, name="rerun-web-output", daemon=True)
        self._reader.start()
        try:
            self._wait_ready()
        except BaseException:
            self.stop()
            raise
        warning = exposure_warning(self.bind, (self.port, self.grpc_port), "sees the run")
        if warning:
            print(f"rerun web viewer: {warning}", file=sys.stderr, flush=True)
        return self

    def _read_output(self) -> None:
        assert self.process is not None and self.process.stdout is not None
        for line in self.process.stdout:
            self.tail.append(line.rstrip("\n"))
            out = self.log if self.log is not None else sys.stderr
            try:
                out.write(line)
                out.flush()
            except (ValueError, OSError):  # the stream was closed under us (interpreter exit, tests)
                pass

    def output(self) -> str:
        """The child's last output lines."""
        return "\n".join(self.tail)

    def _wait_ready(self) -> None:
        assert self.process is not None
        deadline = time.monotonic() + self.startup_timeout_s
        host = self.local_host
        pending = {self.port, self.grpc_port}
        while pending:
            code = self.process.poll()
            if code is not None:
                self._join_reader()
                raise WebViewerError(f"the rerun web viewer exited with code {code} on start: "
                                     f"{self._last_line() or 'no output'}")
            pending = {p for p in pending if not _answers(host, p)}
            if not pending:
                break
            if time.monotonic() > deadline:
                raise WebViewerError(f"the rerun web viewer did not open port(s) "
                                     f"{', '.join(map(str, sorted(pending)))} on {host} within "
                                     f"{self.startup_timeout_s:g} s: {self._last_line() or 'no output'}")
            time.sleep(0.05)

    def _last_line(self) -> str:
        lines = [t for t in self.tail if t.strip()]
        return lines[-1].strip() if lines else ""

    def _join_reader(self) -> None:
        if self._reader is not None:
            self._reader.join(timeout=2.0)

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def wait(self, timeout_s: float | None = None) -> int | None:
        """Wait for the child to end (None on timeout); its exit code."""
        if self.process is None:
            return None
        try:
            return self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
        """Stop the child (SIGTERM, SIGKILL after ``timeout_s``) and reap it; its exit code."""
        p = self.process
        if p is None:
            return None
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self._join_reader()
        if p.stdout is not None:
            p.stdout.close()
        return p.returncode

    def __enter__(self) -> WebViewer:
        return self.start() if self.process is None else self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.stop()
        return False

    # ---------------------------------------------------------------- serving
    def instructions(self, host_option: str = "--host") -> str:
        """What to tell the user: the URL to open, and how to reach it from another machine
        (``host_option``: the command's option that binds every interface)."""
        lines = [f"rerun web viewer: open {self.url}"]
        if is_loopback(self.bind):
            target = _url_host(self.local_host)
            lines.append(f"  from another machine: ssh -L {self.port}:{target}:{self.port} "
                         f"-L {self.grpc_port}:{target}:{self.grpc_port} {socket.gethostname()}, "
                         f"then open the same URL there (or serve with {host_option} 0.0.0.0)")
        elif self.public_url != self.url:
            lines.append(f"  from another machine: {self.public_url} (ports {self.port} and "
                         f"{self.grpc_port} must be reachable)")
        lines.append("  Ctrl-C stops it")
        return "\n".join(lines)

    def serve_until_interrupted(self) -> int:
        """Block until Ctrl-C or SIGTERM (then stop the child: 0), or until the child ends by
        itself (its exit code, with its last output on stderr). If the command was interrupted
        already (a run stopped by Ctrl-C), it does not serve: the child is stopped and the interrupt
        stands (only one arriving while serving is serving's normal end, :func:`accept_interrupt`)."""
        if interrupt_requested():
            self.stop()
            return 0
        with Interrupts():
            try:
                while True:
                    code = self.wait(timeout_s=0.5)
                    if code is not None:
                        self._join_reader()
                        print(f"rerun web viewer exited with code {code}: {self._last_line() or 'no output'}",
                              file=sys.stderr)
                        return code if code != 0 else 1
            except KeyboardInterrupt:
                accept_interrupt()  # Ctrl-C is how serving ends: the command exits 0
                return 0
            finally:
                self.stop()


def serve_web(rrd_path: Path | str, *, port: int = DEFAULT_WEB_PORT, host: str = DEFAULT_WEB_HOST,
              grpc_port: int | None = None, executable: Path | str | None = None,
              out: TextIO | None = None) -> int:
    """Serve ``rrd_path`` in rerun's web viewer until Ctrl-C / SIGTERM; print the URL to open.

    Returns 0 after Ctrl-C or SIGTERM, the viewer's exit code if it ended by itself. Raises
    FileNotFoundError (no such recording), ValueError (bad host or port) or WebViewerError
    (ports in use, the viewer failed to start) with one-line messages.
    """
    out = sys.stdout if out is None else out
    with Interrupts():
        try:
            viewer = WebViewer(rrd_path, port=port, grpc_port=grpc_port, host=host, executable=executable)
            viewer.start()
        except KeyboardInterrupt:  # interrupted while starting: start() already stopped the child
            accept_interrupt()
            return 0
    print(viewer.instructions(), file=out, flush=True)
    return viewer.serve_until_interrupted()


def live_sinks(grpc_url: str, rrd_path: Path | str | None) -> list[Any]:
    """The sinks of a live run: the web viewer's proxy, and the saved file (if ``rrd_path``).

    Pass them to ``stream.set_sinks(*sinks, default_blueprint=...)``; rerun 0.41 sends every
    message to each sink, so the file is complete whatever becomes of the viewer.
    """
    import rerun as rr

    sinks: list[Any] = [rr.GrpcSink(grpc_url)]
    if rrd_path is not None:
        sinks.append(rr.FileSink(Path(rrd_path)))
    return sinks


class LiveViewer:
    """``--rerun web``: a web viewer that runs stream to while they go on (a context manager).

    Entering starts the viewer (no file: its proxy waits for live recordings; see
    :class:`WebViewer` for port, host, executable) and prints where to open it; recorders send to
    :attr:`grpc_url` (``Recorder(mode="web", web_url=...)``) besides saving their file. Leaving
    after the run: with ``keep_serving`` the viewer stays up, with everything the runs sent, until
    Ctrl-C / SIGTERM (said on one line); otherwise it stops and a line names how to serve the
    saved recording (``saved``: the run folder) again. A Ctrl-C during the run stops it at once
    either way.
    """

    def __init__(self, *, port: int = DEFAULT_WEB_PORT, host: str = DEFAULT_WEB_HOST,
                 keep_serving: bool = False,
                 grpc_port: int | None = None, executable: Path | str | None = None,
                 out: TextIO | None = None, log: TextIO | None = None, saved: Path | str = "RUN"):
        try:
            self.viewer = WebViewer(port=port, grpc_port=grpc_port, host=host, executable=executable, log=log)
        except ValueError as e:  # a bad host or port: one line, like a viewer that fails to start
            raise WebViewerError(str(e)) from None
        self.keep_serving = keep_serving
        self.saved = str(saved)
        self.out = out
        self.exit_code: int | None = None  #: the viewer's code after serving on (0 after Ctrl-C)

    @property
    def grpc_url(self) -> str:
        """Where live recordings send their data (``rr.GrpcSink``)."""
        return self.viewer.grpc_url

    def _say(self, text: str) -> None:
        print(text, file=self.out if self.out is not None else sys.stderr, flush=True)

    def __enter__(self) -> LiveViewer:
        with Interrupts():  # an interrupt while it starts: start() stops the child
            self.viewer.start()
        lines = self.viewer.instructions(host_option="--web-host").splitlines()
        after = ("stays up after the run until Ctrl-C" if self.keep_serving
                 else "stops when the run ends (--keep-serving: stays up until Ctrl-C)")
        lines[-1] = f"  live while the run goes on (the recording is saved too); the viewer {after}"
        self._say("\n".join(lines))
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        # a run that an interrupt stopped (raised through here, or caught inside and remembered):
        # the command is ending, so no serving on, whatever keep_serving says
        interrupted = interrupt_requested() or (exc_type is not None
                                                and issubclass(exc_type, KeyboardInterrupt))
        alive = self.viewer.running()
        if self.keep_serving and not interrupted and alive:
            how = "failed" if exc_type else "ended"
            self._say(f"rerun web viewer: the run {how}; the viewer stays up at {self.viewer.url} "
                      "until Ctrl-C")
            self.exit_code = self.viewer.serve_until_interrupted()
            return False
        self.viewer.stop()
        if not alive:
            self._say("rerun web viewer: it had exited during the run (the recording is saved as usual)")
        elif interrupted:
            self._say("rerun web viewer stopped (the run was interrupted)")
        else:
            self._say(f"rerun web viewer stopped; `dsa-mj view --web {self.saved}` serves the saved "
                      "recording again")
        return False
