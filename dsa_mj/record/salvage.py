"""A recording's file checked frame by frame, and what of a damaged one can be read.

rerun 0.41's reader (``rr.chunk.RrdReader(path).stream()``) is all or nothing on a damaged file:
a file cut off in a message (a killed run, a full disk) fails when the reader is made ("Message
payload ... exceeds file size"); bytes corrupted inside a message end the stream at that chunk
with a RuntimeError (a codec or protobuf error), after the chunks before it; a corrupted message
header ends it silently ("trailing bytes", logged only); a missing footer only warns (the reader
falls back to a whole-file scan). So the file's framing is walked here, independently:

    stream header   12 bytes, b"RRF2" + version + options
    message         u64 kind (1 store info, 2 data, 3 blueprint activation, 0 end), u64 length,
                    payload of that length
    ...
    end message     kind 0: the manifest, then the 32-byte stream footer ending b"RRF2FOOT" + u32

:func:`check_file` walks the frames (no decoding). :func:`read_chunks` decodes the recording:
the whole file at once when it is whole, else (salvage) the complete messages only, rewritten to
a temporary file behind the store infos, in halves until each message that does not decode is
found and left out. Its :class:`FileCheck` says what was lost, in one line.
"""

from __future__ import annotations

import struct
import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rerun as rr

MAGIC = b"RRF2"
HEADER_BYTES = 12
FRAME_HEADER = struct.Struct("<QQ")  # kind, payload length
KIND_END, KIND_STORE_INFO, KIND_DATA, KIND_BLUEPRINT_ACTIVATION = 0, 1, 2, 3
KINDS = (KIND_END, KIND_STORE_INFO, KIND_DATA, KIND_BLUEPRINT_ACTIVATION)
FOOTER_BYTES = 32
FOOTER_MAGIC = b"RRF2FOOT"


@dataclass(frozen=True)
class Frame:
    """One complete message: its offset in the file, kind and payload length (bytes)."""

    offset: int
    kind: int
    length: int

    @property
    def end(self) -> int:
        return self.offset + FRAME_HEADER.size + self.length


@dataclass
class FileCheck:
    """The framing of a recording file.

    frames: the complete messages before the end message (or before the damage); footer: it ends
    with the end message and the stream footer (a run that closed its recording); ended: the end
    message is there (a file missing only its footer loses nothing); cut_at: the
    byte where the framing stops making sense (a message cut off by the file's end, or a header
    that is not one), None if it does not; undecodable: messages that :func:`read_chunks` could
    not decode (filled in by it).
    """

    path: Path
    size: int
    rrd: bool = True
    frames: list[Frame] = field(default_factory=list)
    footer: bool = False
    ended: bool = False
    cut_at: int | None = None
    undecodable: list[Frame] = field(default_factory=list)

    @property
    def data_frames(self) -> list[Frame]:
        """The messages other than store infos (data, blueprint activation)."""
        return [f for f in self.frames if f.kind != KIND_STORE_INFO]

    @property
    def whole(self) -> bool:
        """Nothing lost: framed to the end, footer present, every message decoded."""
        return self.rrd and self.footer and self.cut_at is None and not self.undecodable

    @property
    def damaged(self) -> bool:
        """Something was lost: cut off or garbled framing, or messages that do not decode (a
        missing footer alone loses nothing)."""
        return not self.rrd or self.cut_at is not None or bool(self.undecodable)

    def problems(self) -> list[str]:
        """What is wrong with the file, each a short phrase (empty if it is whole)."""
        if not self.rrd:
            return ["not a rerun recording (no RRF2 header)"]
        out = []
        if self.cut_at is not None:
            lost = self.size - self.cut_at
            out.append(f"cut off at byte {self.cut_at} of {self.size} ({lost} bytes after it unreadable)")
        if self.undecodable:
            n, total = len(self.undecodable), len(self.frames)
            where = ", ".join(str(f.offset) for f in self.undecodable[:3]) + (", ..." if n > 3 else "")
            out.append(f"{n} of {total} messages do not decode (at byte {where})")
        if not self.footer and self.cut_at is None and self.ended:
            out.append(f"no footer after its end message (the {FOOTER_BYTES}-byte stream footer is missing; "
                       "nothing of the run is)")
        elif not self.footer and self.cut_at is None:
            out.append("no footer: the run that wrote it did not close it (killed?)")
        elif not self.footer:
            out.append("no footer")
        return out

    def summary(self) -> str:
        """One line: the file and its problems ("whole" if none)."""
        problems = self.problems()
        return f"{self.path}: " + ("whole" if not problems else "; ".join(problems))


def check_file(path: str | Path) -> FileCheck:
    """Walk the framing of ``path`` (reads only the frame headers)."""
    path = Path(path)
    size = path.stat().st_size
    check = FileCheck(path, size)
    with open(path, "rb") as f:
        if f.read(4) != MAGIC or size < HEADER_BYTES:
            check.rrd = False
            return check
        pos = HEADER_BYTES
        while pos < size:
            f.seek(pos)
            head = f.read(FRAME_HEADER.size)
            if len(head) < FRAME_HEADER.size:
                check.cut_at = pos
                break
            kind, length = FRAME_HEADER.unpack(head)
            frame = Frame(pos, kind, length)
            if kind not in KINDS or frame.end > size:
                check.cut_at = pos
                break
            if kind == KIND_END:
                f.seek(size - FOOTER_BYTES)
                tail = f.read(FOOTER_BYTES)
                check.footer = frame.end + FOOTER_BYTES == size and tail[-12:-4] == FOOTER_MAGIC
                check.ended = True
                if not check.footer and frame.end < size:  # bytes after the end message that are no footer
                    check.cut_at = frame.end
                break
            check.frames.append(frame)
            pos = frame.end
    return check


def _stream(path: Path) -> list[Any]:
    """Every chunk of the recording store of ``path`` (rerun's own warnings silenced: the
    caller reports what matters in one line)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = rr.chunk.RrdReader(path)  # RuntimeError: a message that does not decode
        try:
            stream = reader.stream()
        except ValueError:  # "No recording store found": nothing of the recording in it
            return []
        return list(stream)


def read_chunks(path: str | Path) -> tuple[list[Any], FileCheck]:
    """The chunks of the recording at ``path`` that decode, and its :class:`FileCheck`.

    A file framed to its end is read at once. A damaged one (or one whose whole read fails) is salvaged:
    its complete messages are decoded behind its store infos, in halves, and each message that
    does not decode is left out (``FileCheck.undecodable``). A file that is no recording at all
    gives no chunks."""
    check = check_file(path)
    if not check.rrd:
        return [], check
    if check.cut_at is None:  # framed to the end (with or without the footer): read it at once
        try:
            return _stream(check.path), check
        except RuntimeError:  # a message inside does not decode: salvage what does
            pass
    return _salvage(check), check


def _salvage(check: FileCheck) -> list[Any]:
    data = check.path.read_bytes()
    header = data[:HEADER_BYTES]
    infos = [f for f in check.frames if f.kind == KIND_STORE_INFO]
    with tempfile.TemporaryDirectory(prefix="dsa-mj-salvage-") as tmp:
        probe = Path(tmp) / "part.rrd"

        def decode(frames: list[Frame]) -> list[Any]:
            probe.write_bytes(header + b"".join(data[f.offset:f.end] for f in frames))
            return _stream(probe)

        kept = []  # the store infos that decode (a data message is read behind them)
        for info in infos:
            try:
                decode([info])
                kept.append(info)
            except RuntimeError:
                check.undecodable.append(info)
        chunks = _bisect(check.data_frames, lambda fs: decode(kept + fs), check.undecodable)
    check.undecodable.sort(key=lambda f: f.offset)
    return chunks


def _bisect(frames: list[Frame], decode: Callable[[list[Frame]], list[Any]], bad: list[Frame]) -> list[Any]:
    """decode(frames), or, if that fails, the halves' (each undecodable frame appended to ``bad``)."""
    if not frames:
        return []
    try:
        return decode(frames)
    except RuntimeError:
        if len(frames) == 1:
            bad.append(frames[0])
            return []
    mid = len(frames) // 2
    return _bisect(frames[:mid], decode, bad) + _bisect(frames[mid:], decode, bad)
