"""The binary frame protocol between the host and the rig's real-time target (hw/PROTOCOL.md).

Version 2, **little-endian**, one frame per UDP datagram:

    header  magic b"DSAF" | version u8 | type u8 | length u16 | session u32      (12 bytes)
    body    per type (below)
    tag     COMMAND, RESET, INFO: HMAC-SHA256 of header + body, 16 bytes (hw/auth.py)
    crc     u32 = zlib.crc32(every byte before it)                               (4 bytes)

    SENSOR  (target -> host, every tick, 72 B): tick u64, counts_f i64, counts_c i64,
            u_f f64, u_c f64 (V, the DAC outputs applied over the last tick), status u32,
            missed_run u32, missed_total u32, rejected_total u32
    COMMAND (host -> target, answers one SENSOR frame, 60 B): tick u64, u_f f64, u_c f64, flags u32
    RESET   (host -> target, starts a session, 40 B): x_c0 f64 (m)
    INFO    (target -> host, answers RESET, 72 B): fs f64 (Hz), resolution f64 (m/count),
            deadline f64 (s), miss_limit u32, mode u32, nonce u64

Voltages are IEEE-754 float64: a 53-bit mantissa, i.e. < 2e-15 V of rounding at 10 V, nine
orders below one 16-bit DAC step (0.3 mV), so the link never limits the command precision and a
command crosses it bit-exactly. Positions are interferometer counts (int64, 1 count =
``RigParams.sensor.resolution_m``); the driver converts them to metres.

:class:`FrameEncoder` packs into buffers it owns (no per-tick allocation); :class:`FrameDecoder`
rejects every malformed datagram with a :class:`FrameError` naming a :class:`Reject` reason and
counts the rejects per reason; it never raises anything else for any input bytes. Both check every
field against the same rules (:func:`check_sensor` ...): what its type carries, and with
:class:`FrameLimits` the rig's physical ranges (the rail, the DAC range), so the encoder never
builds a frame the decoder would reject. The encoder tags the frames that carry a tag with the key
it is given; the receiving end checks the tag of a decoded frame with :func:`tag_ok` (it knows
which key: the rig's, or its session's).
"""

from __future__ import annotations

import enum
import math
import re
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from typing import ClassVar

from hw.auth import TAG_SIZE, tag, tag_matches

MAGIC = b"DSAF"
VERSION = 2

#: consecutive missed commands after which the target zeroes its outputs (the default of the
#: emulator; a real target reports its own value in the INFO frame)
DEFAULT_MISS_LIMIT = 20
#: the largest miss limit an INFO frame carries (u32)
MISS_LIMIT_MAX = 2**32 - 1
#: the target's wait for the command after y[n] in wallclock mode, as a fraction of Ts (the default
#: of the emulator, reported in INFO): the rest of the tick is its own budget (plant step, encode, send)
DEADLINE_FRACTION = 0.5
#: no sensor frame for this long means the link is lost (1000 ticks at 20 kHz): the host's default
#: (``hw.driver.UdpRig``'s ``timeout_s``, ``--rig-timeout``), s
HOST_LINK_TIMEOUT_S = 0.05

_INF = math.inf


class FrameType(enum.IntEnum):
    """The ``type`` byte of the header."""

    SENSOR = 1  #: target -> host, one per tick
    COMMAND = 2  #: host -> target, answers the SENSOR frame of the same tick
    RESET = 3  #: host -> target, (re)starts a session
    INFO = 4  #: target -> host, answers RESET before the first SENSOR frame


class Status(enum.IntFlag):
    """Status bits of a SENSOR frame (the target's state at that tick)."""

    LOCK_F = 1 << 0  #: control interferometer (x_f) locked
    LOCK_C = 1 << 1  #: evaluation interferometer (x_c) locked
    STROKE_SWITCH = 1 << 2  #: fine mover at its +-stroke end stop
    AMP_FAULT = 1 << 3  #: amplifier or servo driver reports a fault (outputs forced to 0 V)
    ARMED = 1 << 4  #: the target applies commands
    OUTPUTS_ZEROED = 1 << 5  #: both DACs held at exactly 0 V (disarmed, watchdog or fault)
    CMD_MISSED = 1 << 6  #: the command for the previous tick missed its deadline
    WATCHDOG = 1 << 7  #: outputs zeroed after ``miss_limit`` consecutive misses (until ARM)


class CommandFlag(enum.IntFlag):
    """Flag bits of a COMMAND frame."""

    ARM = 1 << 0  #: start applying commands (from this one on)
    DISARM = 1 << 1  #: zero the outputs now; honoured whatever tick the frame carries
    REHOME = 1 << 2  #: re-establish interferometer lock before this tick is applied


class Mode(enum.IntEnum):
    """How the target's clock runs (reported in INFO)."""

    LOCKSTEP = 0  #: waits for each command (deterministic; simulation only)
    WALLCLOCK = 1  #: free-running at fs; a command later than the deadline is a miss

    @classmethod
    def parse(cls, value: str | int | Mode) -> Mode:
        """'lockstep' / 'wallclock' (or the enum / its int) -> Mode; ValueError otherwise."""
        if isinstance(value, str):
            try:
                return cls[value.upper()]
            except KeyError:
                raise ValueError(f"unknown mode {value!r}; choose 'lockstep' or 'wallclock'") from None
        return cls(value)


#: the largest tick a frame may carry, so that a tick fits a signed 64-bit integer at either end
#: (2^63 ticks at 20 kHz are 14 million years: anything larger is garbage)
TICK_MAX = 2**63 - 1
I64_MIN, I64_MAX = -(2**63), 2**63 - 1


class Reject(enum.Enum):
    """Why a datagram was rejected, in the order the decoder checks."""

    LENGTH = "length"  #: shorter than a header, or size != the length field != the type's size
    MAGIC = "magic"  #: not b"DSAF"
    VERSION = "version"  #: not VERSION
    TYPE = "type"  #: unknown type, or a type not accepted at this end of the link
    CRC = "crc"  #: CRC32 mismatch
    FLAGS = "flags"  #: reserved status or command bits set
    VALUE = "value"  #: a field outside its range (see :func:`check_sensor` and the other checks)


class FrameError(ValueError):
    """A malformed frame. ``reason`` is a :class:`Reject`."""

    def __init__(self, reason: Reject, message: str):
        super().__init__(f"{reason.value}: {message}")
        self.reason = reason


# -- layout ------------------------------------------------------------------------------------
_HEADER_FMT = "<4sBBHI"
HEADER = struct.Struct(_HEADER_FMT)
CRC = struct.Struct("<I")
_BODY_FMT = {
    FrameType.SENSOR: "QqqddIIII",
    FrameType.COMMAND: "QddI",
    FrameType.RESET: "d",
    FrameType.INFO: "dddIIQ",
}
#: the frame types that carry a tag (hw/auth.py) between their body and the CRC
TAGGED = frozenset((FrameType.COMMAND, FrameType.RESET, FrameType.INFO))
_FULL = {t: struct.Struct(_HEADER_FMT + f) for t, f in _BODY_FMT.items()}  # header + body
_BODY = {t: struct.Struct("<" + f) for t, f in _BODY_FMT.items()}
#: total frame size in bytes per type (header + body + tag + CRC)
SIZE = {t: s.size + (TAG_SIZE if t in TAGGED else 0) + CRC.size for t, s in _FULL.items()}
MIN_SIZE = min(SIZE.values())

_STATUS_MASK = 0
for _s in Status:
    _STATUS_MASK |= int(_s)
_FLAGS_MASK = 0
for _f in CommandFlag:
    _FLAGS_MASK |= int(_f)
del _s, _f
_MODES = frozenset(int(m) for m in Mode)
_U32_MAX = 2**32 - 1


# -- frames (mutable: a decoder reuses one object per type) ---------------------------------------
@dataclass(slots=True)
class SensorFrame:
    """y[tick] from the target. counts in interferometer counts; u_f, u_c in V (applied over
    [tick-1, tick)); status: :class:`Status` bits; missed_run / missed_total: consecutive / total
    commands that missed their tick; rejected_total: malformed frames the target received."""

    TYPE: ClassVar[FrameType] = FrameType.SENSOR
    session: int = 0
    tick: int = 0
    counts_f: int = 0
    counts_c: int = 0
    u_f: float = 0.0
    u_c: float = 0.0
    status: int = 0
    missed_run: int = 0
    missed_total: int = 0
    rejected_total: int = 0


@dataclass(slots=True)
class CommandFrame:
    """u[tick] from the host, in V, with :class:`CommandFlag` bits."""

    TYPE: ClassVar[FrameType] = FrameType.COMMAND
    session: int = 0
    tick: int = 0
    u_f: float = 0.0
    u_c: float = 0.0
    flags: int = 0


@dataclass(slots=True)
class ResetFrame:
    """Start a session: carriage to x_c0 (m), tick 0, disarmed."""

    TYPE: ClassVar[FrameType] = FrameType.RESET
    session: int = 0
    x_c0_m: float = 0.0


@dataclass(slots=True)
class InfoFrame:
    """What the target is: fs (Hz), count resolution (m), command deadline after the sensor
    frame (s), miss limit of its watchdog, and its clock :class:`Mode`."""

    TYPE: ClassVar[FrameType] = FrameType.INFO
    session: int = 0
    fs_hz: float = 0.0
    resolution_m: float = 0.0
    deadline_s: float = 0.0
    miss_limit: int = 0
    mode: int = 0
    nonce: int = 0  #: the target's fresh random number for this session (hw/auth.py, session_key)


Frame = SensorFrame | CommandFrame | ResetFrame | InfoFrame


# -- field ranges ------------------------------------------------------------------------------
@dataclass(frozen=True)
class FrameLimits:
    """Physical ranges of the fields, beyond what their types carry (default: none).

    x_c0_min_m, x_c0_max_m: a RESET's carriage start (m): the rail. counts_min, counts_max: a
    SENSOR frame's interferometer counts: the rail widened by the fine stroke, in counts (the
    target reports lock lost rather than a count outside it). voltage_max_V: |u_f|, |u_c| a SENSOR
    frame reports applied (V): the DAC range. A COMMAND's finite voltages are not limited: the
    target clips them to the DAC range (PROTOCOL.md, Behaviour).
    """

    x_c0_min_m: float = -_INF
    x_c0_max_m: float = _INF
    counts_min: int = I64_MIN
    counts_max: int = I64_MAX
    voltage_max_V: float = _INF

    def __post_init__(self) -> None:
        if not self.x_c0_min_m < self.x_c0_max_m:
            raise ValueError(f"FrameLimits: x_c0_min_m = {self.x_c0_min_m!r} must be < x_c0_max_m = "
                             f"{self.x_c0_max_m!r}")
        if not I64_MIN <= self.counts_min < self.counts_max <= I64_MAX:
            raise ValueError(f"FrameLimits: counts [{self.counts_min}, {self.counts_max}] must be an "
                             f"increasing range within int64")
        if not self.voltage_max_V > 0:
            raise ValueError(f"FrameLimits: voltage_max_V = {self.voltage_max_V!r} must be > 0")

    @classmethod
    def from_rig(cls, rig) -> FrameLimits:
        """The ranges of a rig (a dsa_mj.params.RigParams): its rail (friction.rail_min_m,
        rail_max_m), fine stroke, count resolution and DAC range."""
        fr, res, stroke = rig.friction, rig.sensor.resolution_m, rig.fine.stroke_m
        return cls(x_c0_min_m=fr.rail_min_m, x_c0_max_m=fr.rail_max_m,
                   counts_min=math.floor((fr.rail_min_m - stroke) / res),
                   counts_max=math.ceil((fr.rail_max_m + stroke) / res), voltage_max_V=rig.dac.range_V)

    def counts_in_range(self, counts: int) -> bool:
        """A count the frames may carry."""
        return self.counts_min <= counts <= self.counts_max


UNLIMITED = FrameLimits()


#: reserved-bit masks: the bits a SENSOR status / a COMMAND's flags may carry
STATUS_MASK, FLAGS_MASK = _STATUS_MASK, _FLAGS_MASK
#: header fields, in the order of HEADER's format
HEADER_FIELDS = ("magic", "version", "type", "length", "session")
#: bytes of the header (every frame starts with it) and of the CRC (every frame ends with it)
HEADER_SIZE, CRC_SIZE = HEADER.size, CRC.size


def field_offsets(t: FrameType) -> dict[str, int]:
    """Byte offset of every field of a ``t`` frame (header, body, ``tag`` if tagged, ``crc``),
    computed from the struct formats above: the one declaration of the layout (the compiled
    codec, hw/frames_kernel.py, takes its offsets from here)."""
    t = FrameType(t)
    names = (*HEADER_FIELDS, *_FIELDS[t])
    codes = re.findall(r"\d*[a-zA-Z?]", _HEADER_FMT[1:] + _BODY_FMT[t])  # one item per field ("4s" one)
    offsets = {name: struct.calcsize("<" + "".join(codes[:i])) for i, name in enumerate(names)}
    crc_at = SIZE[t] - CRC.size
    if t in TAGGED:
        offsets["tag"] = crc_at - TAG_SIZE
    offsets["crc"] = crc_at
    return offsets


def _value(msg: str) -> FrameError:
    return FrameError(Reject.VALUE, msg)


def _check_tick(what: str, tick: int) -> None:
    if not 0 <= tick <= TICK_MAX:
        raise _value(f"{what} tick = {tick} outside [0, 2^63 - 1]")


def check_sensor(lim: FrameLimits, tick: int, counts_f: int, counts_c: int, u_f: float, u_c: float,
                 status: int, missed_run: int, missed_total: int) -> None:
    """The SENSOR rules: FrameError(FLAGS) for reserved status bits; FrameError(VALUE) for a tick
    beyond TICK_MAX, counts outside the limits, an applied voltage that is not finite or beyond
    the DAC range, or more consecutive misses than misses in all (missed_run > missed_total)."""
    if status & ~_STATUS_MASK:
        raise FrameError(Reject.FLAGS, f"status {status:#x} has reserved bits set")
    _check_tick("SENSOR", tick)
    lo, hi = lim.counts_min, lim.counts_max
    if not (lo <= counts_f <= hi and lo <= counts_c <= hi):
        raise _value(f"SENSOR counts_f = {counts_f}, counts_c = {counts_c} outside [{lo}, {hi}]")
    v = lim.voltage_max_V
    if not (-v <= u_f <= v and -v <= u_c <= v and -_INF < u_f < _INF and -_INF < u_c < _INF):
        raise _value(f"SENSOR applied voltage u_f = {u_f!r}, u_c = {u_c!r} V is not finite or beyond "
                     f"+-{v:g} V")
    if missed_run > missed_total:
        raise _value(f"SENSOR missed_run = {missed_run} exceeds missed_total = {missed_total}")


def check_command(lim: FrameLimits, tick: int, u_f: float, u_c: float, flags: int) -> None:
    """The COMMAND rules: FrameError(FLAGS) for reserved flag bits; FrameError(VALUE) for a tick
    beyond TICK_MAX or a voltage that is not finite (finite ones are clipped by the target)."""
    if flags & ~_FLAGS_MASK:
        raise FrameError(Reject.FLAGS, f"command flags {flags:#x} have reserved bits set")
    _check_tick("COMMAND", tick)
    if not (-_INF < u_f < _INF and -_INF < u_c < _INF):
        raise _value(f"COMMAND u_f = {u_f!r} V, u_c = {u_c!r} V is not finite")


def check_reset(lim: FrameLimits, x_c0_m: float) -> None:
    """The RESET rule: FrameError(VALUE) unless x_c0 is finite and on the rail."""
    if not lim.x_c0_min_m <= x_c0_m <= lim.x_c0_max_m or not -_INF < x_c0_m < _INF:
        raise _value(f"RESET x_c0 = {x_c0_m!r} m is not finite or off the rail "
                     f"[{lim.x_c0_min_m:g}, {lim.x_c0_max_m:g}] m")


def check_info(fs: float, res: float, deadline: float, miss_limit: int, mode: int) -> None:
    """The INFO rules: FrameError(VALUE) unless fs and the resolution are positive numbers, the
    deadline a number in [0, 1/fs), miss_limit >= 1 and the mode known."""
    if not (0 < fs < _INF):
        raise _value(f"INFO fs = {fs!r} Hz is not a positive number")
    if not (0 < res < _INF):
        raise _value(f"INFO resolution = {res!r} m is not a positive number")
    if not (0 <= deadline < 1.0 / fs):
        raise _value(f"INFO deadline = {deadline!r} s is not in [0, 1/fs = {1.0 / fs:g} s)")
    if miss_limit < 1:
        raise _value(f"INFO miss_limit = {miss_limit} must be >= 1")
    if mode not in _MODES:
        raise _value(f"INFO mode = {mode} is not one of {sorted(_MODES)}")


# -- encoding ----------------------------------------------------------------------------------
class _Packer:
    """One frame type's buffer, its header+body Struct and the view the CRC covers."""

    __slots__ = ("buf", "crc_at", "head", "pack", "signed", "size", "tag_at", "type")

    def __init__(self, t: FrameType):
        self.type, self.size = int(t), SIZE[t]
        self.buf = bytearray(self.size)
        self.crc_at = self.size - CRC.size
        self.tag_at = self.crc_at - TAG_SIZE if t in TAGGED else None
        self.head = memoryview(self.buf)[: self.crc_at]
        self.signed = None if self.tag_at is None else memoryview(self.buf)[: self.tag_at]
        self.pack = _FULL[t].pack_into


_CRC_PACK = CRC.pack_into


class FrameEncoder:
    """Packs frames into one buffer per type that it owns and reuses: send each result before
    the next call of the same kind. Raises ValueError (a :class:`FrameError`, or naming the field
    that does not fit its type) for any value the decoder would reject under the same ``limits``."""

    def __init__(self, limits: FrameLimits = UNLIMITED) -> None:
        self.limits = limits
        self._p = {t: _Packer(t) for t in FrameType}
        self._sensor, self._command = self._p[FrameType.SENSOR], self._p[FrameType.COMMAND]

    def _pack(self, p: _Packer, session: int, *body, key: bytes | None = None) -> bytearray:
        try:
            p.pack(p.buf, 0, MAGIC, VERSION, p.type, p.size, session, *body)
        except struct.error as e:
            raise _which_field(FrameType(p.type), session, body, e) from e
        if p.tag_at is not None:
            if key is None:
                raise ValueError(f"a {FrameType(p.type).name} frame is tagged: give the key")
            p.buf[p.tag_at:p.crc_at] = tag(key, p.signed)
        _CRC_PACK(p.buf, p.crc_at, zlib.crc32(p.head))
        return p.buf

    def sensor(self, session: int, tick: int, counts_f: int, counts_c: int, u_f: float, u_c: float,
               status: int, missed_run: int, missed_total: int, rejected_total: int) -> bytearray:
        """A SENSOR frame (see :class:`SensorFrame` for the fields; counters saturate at 2^32 - 1)."""
        missed_run, missed_total = min(missed_run, _U32_MAX), min(missed_total, _U32_MAX)
        check_sensor(self.limits, tick, counts_f, counts_c, u_f, u_c, status, missed_run, missed_total)
        return self._pack(self._sensor, session, tick, counts_f, counts_c, u_f, u_c, status,
                          missed_run, missed_total, min(rejected_total, _U32_MAX))

    def command(self, session: int, tick: int, u_f: float, u_c: float, flags: int = 0, *,
                key: bytes) -> bytearray:
        """A COMMAND frame answering ``tick``: u_f, u_c in V, :class:`CommandFlag` bits; tagged with
        the session's ``key`` (hw/auth.py, session_key)."""
        check_command(self.limits, tick, u_f, u_c, flags)
        return self._pack(self._command, session, tick, u_f, u_c, flags, key=key)

    def reset(self, session: int, x_c0_m: float, *, key: bytes) -> bytearray:
        """A RESET frame: new session, carriage to x_c0 (m); tagged with the rig's ``key``."""
        check_reset(self.limits, x_c0_m)
        return self._pack(self._p[FrameType.RESET], session, x_c0_m, key=key)

    def info(self, session: int, fs_hz: float, resolution_m: float, deadline_s: float,
             miss_limit: int, mode: int, nonce: int = 0, *, key: bytes) -> bytearray:
        """An INFO frame describing the target, with its nonce for the session; tagged with the
        rig's ``key``."""
        check_info(fs_hz, resolution_m, deadline_s, miss_limit, mode)
        return self._pack(self._p[FrameType.INFO], session, fs_hz, resolution_m, deadline_s, miss_limit, mode,
                          nonce, key=key)


def _which_field(t: FrameType, session: int, body: tuple, e: struct.error) -> ValueError:
    """Name the field that does not fit its format."""
    for name, fmt, v in zip(("session", *_FIELDS[t]), "I" + _BODY_FMT[t], (session, *body), strict=True):
        try:
            struct.pack("<" + fmt, v)
        except struct.error:
            return ValueError(f"{t.name} frame: {name} = {v!r} does not fit '{fmt}'")
    return ValueError(f"{t.name} frame: {e}")


_FIELDS = {
    FrameType.SENSOR: ("tick", "counts_f", "counts_c", "u_f", "u_c", "status", "missed_run",
                       "missed_total", "rejected_total"),
    FrameType.COMMAND: ("tick", "u_f", "u_c", "flags"),
    FrameType.RESET: ("x_c0_m",),
    FrameType.INFO: ("fs_hz", "resolution_m", "deadline_s", "miss_limit", "mode", "nonce"),
}


def tag_ok(key: bytes, data: bytes | bytearray | memoryview, nbytes: int | None = None) -> bool:
    """Does the frame in ``data[:nbytes]`` (decoded already: a tagged type of the right size) carry
    the tag of its header and body under ``key``?"""
    mv = data if isinstance(data, memoryview) else memoryview(data)
    n = len(mv) if nbytes is None else nbytes
    at = n - _CRC_N - TAG_SIZE
    return at >= _HEADER_N and tag_matches(key, mv[:at], mv[at:n - _CRC_N])


def encode(frame: Frame, key: bytes | None = None) -> bytes:
    """Bytes of one frame object, a tagged one tagged with ``key`` (convenience; hot paths use
    :class:`FrameEncoder`)."""
    enc = FrameEncoder()
    if isinstance(frame, SensorFrame):
        b = enc.sensor(frame.session, frame.tick, frame.counts_f, frame.counts_c, frame.u_f, frame.u_c,
                       frame.status, frame.missed_run, frame.missed_total, frame.rejected_total)
    elif isinstance(frame, CommandFrame):
        b = enc.command(frame.session, frame.tick, frame.u_f, frame.u_c, frame.flags, key=key)
    elif isinstance(frame, ResetFrame):
        b = enc.reset(frame.session, frame.x_c0_m, key=key)
    elif isinstance(frame, InfoFrame):
        b = enc.info(frame.session, frame.fs_hz, frame.resolution_m, frame.deadline_s, frame.miss_limit,
                     frame.mode, frame.nonce, key=key)
    else:
        raise TypeError(f"not a frame: {frame!r}")
    return bytes(b)


# -- decoding ----------------------------------------------------------------------------------
_KNOWN = {int(t): t for t in FrameType}
# int-keyed tables for the hot path (hashing an IntEnum member runs Python code)
_SIZE_I = {int(t): n for t, n in SIZE.items()}
_BODY_I = {int(t): s.unpack_from for t, s in _BODY.items()}
_SENSOR_I, _COMMAND_I, _RESET_I = int(FrameType.SENSOR), int(FrameType.COMMAND), int(FrameType.RESET)
_HEADER_UNPACK, _CRC_UNPACK = HEADER.unpack_from, CRC.unpack_from
_HEADER_N, _CRC_N = HEADER.size, CRC.size


class FrameDecoder:
    """Validates and unpacks datagrams; counts accepted frames and rejects per :class:`Reject`.

    ``accept``: the frame types valid at this end (the host takes SENSOR and INFO, the target
    COMMAND and RESET); any other type is a ``Reject.TYPE``. With ``reuse`` (default) the decoder
    fills one frame object per type and returns it: copy what you keep before the next decode.
    ``limits``: the physical ranges the fields must lie in (:class:`FrameLimits`; a field outside
    is a ``Reject.VALUE``).
    """

    def __init__(self, accept: Iterable[FrameType] = tuple(FrameType), *, reuse: bool = True,
                 limits: FrameLimits = UNLIMITED):
        self.limits = limits
        self.accept = frozenset(FrameType(t) for t in accept)
        if not self.accept:
            raise ValueError("a decoder must accept at least one frame type")
        self._accept = frozenset(int(t) for t in self.accept)
        self.reuse = reuse
        self.accepted = 0
        self.rejects: dict[Reject, int] = dict.fromkeys(Reject, 0)
        self._frames = {int(FrameType.SENSOR): SensorFrame(), int(FrameType.COMMAND): CommandFrame(),
                        int(FrameType.RESET): ResetFrame(), int(FrameType.INFO): InfoFrame()}

    @property
    def rejected(self) -> int:
        """Total rejected datagrams."""
        return sum(self.rejects.values())

    def decode(self, data: bytes | bytearray | memoryview, nbytes: int | None = None) -> Frame:
        """The frame in ``data[:nbytes]`` (all of it by default); FrameError if malformed."""
        try:
            frame = self._decode(data, nbytes)
        except FrameError as e:
            self.rejects[e.reason] += 1
            raise
        self.accepted += 1
        return frame

    def try_decode(self, data: bytes | bytearray | memoryview, nbytes: int | None = None) -> Frame | None:
        """Like :meth:`decode` but returns None for a malformed frame (still counted)."""
        try:
            return self.decode(data, nbytes)
        except FrameError:
            return None

    def _decode(self, data, nbytes):
        mv = data if isinstance(data, memoryview) else memoryview(data)
        if mv.ndim != 1 or mv.itemsize != 1:
            mv = mv.cast("B")
        n = len(mv) if nbytes is None else nbytes
        if not 0 <= n <= len(mv):
            raise ValueError(f"nbytes = {nbytes} outside the buffer of {len(mv)} bytes")
        if n < MIN_SIZE:
            raise FrameError(Reject.LENGTH, f"{n} bytes, shorter than the smallest frame ({MIN_SIZE})")
        magic, version, ftype, length, session = _HEADER_UNPACK(mv)
        if magic != MAGIC:
            raise FrameError(Reject.MAGIC, f"magic {bytes(magic)!r}, expected {MAGIC!r}")
        if version != VERSION:
            raise FrameError(Reject.VERSION, f"protocol version {version}, this end speaks {VERSION}")
        if ftype not in self._accept:
            t = _KNOWN.get(ftype)
            what = f"unknown frame type {ftype}" if t is None else f"a {t.name} frame is not accepted here"
            raise FrameError(Reject.TYPE, what)
        size = _SIZE_I[ftype]
        if length != size or n != size:
            name = _KNOWN[ftype].name
            what = f"length field {length}" if length != size else f"datagram of {n} bytes"
            raise FrameError(Reject.LENGTH, f"{what}, a {name} frame has {size} bytes")
        (crc,) = _CRC_UNPACK(mv, size - _CRC_N)
        if zlib.crc32(mv[: size - _CRC_N]) != crc:
            raise FrameError(Reject.CRC, f"CRC32 mismatch in a {_KNOWN[ftype].name} frame")
        body = _BODY_I[ftype](mv, _HEADER_N)
        f = self._frames[ftype] if self.reuse else type(self._frames[ftype])()
        f.session = session
        if ftype == _SENSOR_I:
            tick, cf, cc, u_f, u_c, status, run, total, rej = body
            check_sensor(self.limits, tick, cf, cc, u_f, u_c, status, run, total)
            f.tick, f.counts_f, f.counts_c, f.u_f, f.u_c = tick, cf, cc, u_f, u_c
            f.status, f.missed_run, f.missed_total, f.rejected_total = status, run, total, rej
        elif ftype == _COMMAND_I:
            tick, u_f, u_c, flags = body
            check_command(self.limits, tick, u_f, u_c, flags)
            f.tick, f.u_f, f.u_c, f.flags = tick, u_f, u_c, flags
        elif ftype == _RESET_I:
            (x,) = body
            check_reset(self.limits, x)
            f.x_c0_m = x
        else:
            fs, res, deadline, miss_limit, mode, nonce = body
            check_info(fs, res, deadline, miss_limit, mode)
            f.fs_hz, f.resolution_m, f.deadline_s, f.miss_limit, f.mode = fs, res, deadline, miss_limit, mode
            f.nonce = nonce
        return f


def decode(data: bytes | bytearray | memoryview) -> Frame:
    """One frame of any type, as a fresh object; FrameError if malformed."""
    return FrameDecoder(reuse=False).decode(data)
