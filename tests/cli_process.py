"""A command line under test in a child process: its stderr read line by line as it comes (to send
a signal at a chosen moment), its exit code, and a free UDP port for an emulator; and waiting for a
condition another thread (an emulator) makes true."""

from __future__ import annotations

import os
import queue
import socket
import subprocess
import sys
import threading
import time


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(cond, timeout_s: float = 2.0) -> bool:
    """Poll ``cond`` every millisecond until it is true or ``timeout_s`` passed; its last value."""
    t_end = time.perf_counter() + timeout_s
    while time.perf_counter() < t_end:
        if cond():
            return True
        time.sleep(1e-3)
    return cond()


class Command:
    """``python -m MODULE ARGS...`` with stdout and stderr captured; ``wait_for(text)`` blocks
    until a line of stderr (or stdout, ``stream="out"``) contains ``text``."""

    def __init__(self, module: str, *args: str, cwd=None):
        self.proc = subprocess.Popen([sys.executable, "-m", module, *map(str, args)], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=os.environ.copy(), cwd=cwd)
        self.lines: dict[str, list[str]] = {"err": [], "out": []}
        self._queues: dict[str, queue.Queue] = {"err": queue.Queue(), "out": queue.Queue()}
        for name, stream in (("err", self.proc.stderr), ("out", self.proc.stdout)):
            threading.Thread(target=self._pump, args=(name, stream), daemon=True).start()

    def _pump(self, name: str, stream) -> None:
        for line in stream:
            self._queues[name].put(line)
        self._queues[name].put(None)

    def wait_for(self, text: str, timeout_s: float = 120.0, stream: str = "err") -> str:
        t_end = time.monotonic() + timeout_s
        q = self._queues[stream]
        while True:
            remaining = t_end - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no line with {text!r} in {timeout_s:g} s; so far: "
                                   f"{self.text(stream)[-2000:]}")
            try:
                line = q.get(timeout=remaining)
            except queue.Empty:
                continue
            if line is None:
                raise AssertionError(f"the command ended (exit {self.proc.wait()}) before a line with "
                                     f"{text!r}: {self.text(stream)[-2000:]}")
            self.lines[stream].append(line)
            if text in line:
                return line

    def finish(self, timeout_s: float = 120.0) -> int:
        """Wait for the exit; the exit code (all output is then in ``lines``)."""
        code = self.proc.wait(timeout=timeout_s)
        for name, q in self._queues.items():
            while True:  # to the end of the pipe (a child it left may hold it open: then 10 s)
                try:
                    line = q.get(timeout=10.0)
                except queue.Empty:
                    break
                if line is None:
                    break
                self.lines[name].append(line)
        return code

    def text(self, stream: str = "err") -> str:
        return "".join(self.lines[stream])

    def signal(self, signum: int) -> None:
        self.proc.send_signal(signum)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
