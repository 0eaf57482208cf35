"""Progress of long commands: a bar with ETA on a terminal, plain lines on a pipe.

    with Progress(total=2.5, unit="s", name="fast_positioning") as p:
        p.line("Tr1: 2.50 s record")       # a message, above the bar on a terminal
        p.update_to(0.5)                   # or p.update(0.5): advance by 0.5
        ...

On a terminal (``tty=None``: the stream's ``isatty()``) this draws a tqdm bar with the elapsed
time and the ETA; on a pipe or a file it prints the lines the loop prints today::

    [fast_positioning] Tr1: 2.50 s record
    [fast_positioning] t = 0.50 / 2.50 s

so logs and tests that read them keep working. ``quiet=True`` prints nothing (``--quiet``).
"""

from __future__ import annotations

import math
import sys
from typing import TextIO

from tqdm import tqdm


class Progress:
    """A progress report of ``total`` ``unit`` (a context manager; see the module doc).

    name: the command or experiment, the ``[name]`` prefix of plain lines and the bar's label.
    label: the quantity in plain lines ("t" gives "t = 0.50 / 2.50 s"; "" gives "0.50 / 2.50 s").
    decimals: digits after the point of the counts (0 for whole items: "3 / 7 experiments").
    file: the stream (default stderr). tty: draw a bar (True), plain lines (False), or ask
        ``file.isatty()`` (None). quiet: print nothing.
    plain_every: on a pipe, print a line only when the count passes a multiple of this (and at the
        end); None prints one per update.
    plain_counts: on a pipe, print the counts at all (False: only the :meth:`line` messages, for a
        command whose own lines already say how far it is).
    """

    def __init__(self, total: float, unit: str = "s", *, name: str = "", label: str = "t", decimals: int = 2,
                 file: TextIO | None = None, tty: bool | None = None, quiet: bool = False,
                 plain_every: float | None = None, plain_counts: bool = True):
        if not (math.isfinite(total) and total > 0):
            raise ValueError(f"total must be a positive number, got {total!r}")
        if plain_every is not None and not plain_every > 0:
            raise ValueError(f"plain_every must be positive, got {plain_every!r}")
        self.total = float(total)
        self.unit = unit
        self.name = name
        self.label = label
        self.decimals = int(decimals)
        self.file = sys.stderr if file is None else file
        self.quiet = quiet
        self.plain_every = plain_every
        self.plain_counts = plain_counts
        self.tty = (not quiet) and (_isatty(self.file) if tty is None else bool(tty))
        self.done = 0.0
        self._printed_step = 0  # plain_every multiples already printed
        self._printed_done: float | None = None
        self._bar: tqdm | None = None
        if self.tty:
            d = self.decimals
            counts = f"{{n:.{d}f}}/{{total:.{d}f}} {unit}".rstrip()
            self._bar = tqdm(total=self.total, desc=name or None, unit=unit, file=self.file, leave=True,
                             dynamic_ncols=True, disable=False,
                             bar_format=f"{{l_bar}}{{bar}}| {counts} [{{elapsed}}<{{remaining}}]")

    # ---------------------------------------------------------------- reporting
    def update(self, n: float) -> None:
        """Advance by ``n`` units."""
        self.update_to(self.done + n)

    def update_to(self, done: float) -> None:
        """Set the count to ``done`` units (clipped to the total)."""
        self.done = min(float(done), self.total)
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.update(self.done - self._bar.n)
            return
        if not self.plain_counts:
            return
        if self.plain_every is not None:
            step = math.floor(self.done / self.plain_every + 1e-9)
            if step <= self._printed_step and self.done < self.total:
                return
            self._printed_step = step
        if self.done == self._printed_done:  # the same count twice (e.g. the end) prints once
            return
        self._printed_done = self.done
        self._print(self.count_text())

    def count_text(self) -> str:
        """The plain count: "t = 0.50 / 2.50 s"."""
        d = self.decimals
        text = f"{self.done:.{d}f} / {self.total:.{d}f} {self.unit}".rstrip()
        return f"{self.label} = {text}" if self.label else text

    def line(self, message: str) -> None:
        """A message: a plain ``[name] message`` line (above the bar on a terminal)."""
        if self.quiet:
            return
        self._print(message)

    def _print(self, message: str) -> None:
        text = f"[{self.name}] {message}" if self.name else message
        if self._bar is not None:
            self._bar.write(text, file=self.file)
        else:
            print(text, file=self.file, flush=True)

    # ---------------------------------------------------------------- life cycle
    def close(self) -> None:
        """Finish the bar (it stays on screen with the final count)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close()
        return False


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False
