"""The frame protocol (hw/PROTOCOL.md): layout, round trips, and rejection of malformed frames."""

import hmac
import math
import struct
import zlib
from functools import partial

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dsa_mj.params import RigParams
from hw import protocol
from hw.protocol import (
    MAGIC,
    SIZE,
    TAGGED,
    VERSION,
    CommandFlag,
    CommandFrame,
    FrameDecoder,
    FrameEncoder,
    FrameError,
    FrameLimits,
    FrameType,
    InfoFrame,
    Mode,
    Reject,
    ResetFrame,
    SensorFrame,
    Status,
    decode,
    tag_ok,
)

KEY = bytes(range(32))  #: the rig key the frames here are tagged with
encode = partial(protocol.encode, key=KEY)

u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
i64 = st.integers(-(2**63), 2**63 - 1)
finite = st.floats(allow_nan=False, allow_infinity=False)
status_bits = st.integers(0, int(max(Status)) * 2 - 1)
command_bits = st.integers(0, int(max(CommandFlag)) * 2 - 1)

def _sensor(session, tick, counts_f, counts_c, u_f, u_c, status, run, extra, rejected):
    return SensorFrame(session, tick, counts_f, counts_c, u_f, u_c, status, run, min(run + extra, 2**32 - 1),
                       rejected)


tick = st.integers(0, 2**63 - 1)  # ticks fit int64 (TICK_MAX)
sensor_frames = st.builds(_sensor, session=u32, tick=tick, counts_f=i64, counts_c=i64, u_f=finite,
                          u_c=finite, status=status_bits, run=u32, extra=u32,  # missed_run <= missed_total
                          rejected=u32)
command_frames = st.builds(CommandFrame, session=u32, tick=tick, u_f=finite, u_c=finite, flags=command_bits)
reset_frames = st.builds(ResetFrame, session=u32, x_c0_m=finite)


@st.composite
def info_frames(draw):
    fs = draw(st.floats(min_value=1e-3, max_value=1e9))
    deadline = draw(st.floats(min_value=0.0, max_value=1.0, exclude_max=True)) / fs  # in [0, 1/fs)
    if not deadline < 1.0 / fs:  # the division rounded up to 1/fs
        deadline = 0.0
    return InfoFrame(draw(u32), fs, draw(st.floats(min_value=1e-15, max_value=1.0)), deadline,
                     draw(st.integers(1, 2**32 - 1)), draw(st.sampled_from([int(m) for m in Mode])),
                     draw(u64))


any_frame = st.one_of(sensor_frames, command_frames, reset_frames, info_frames())


def _same(a, b) -> bool:
    """Field equality, with floats compared bit for bit (so -0.0 != 0.0)."""
    for name in a.__slots__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, float):
            if struct.pack("<d", x) != struct.pack("<d", y):
                return False
        elif x != y:
            return False
    return type(a) is type(b)


def _resealed(body: bytes) -> bytes:
    """A frame body with a correct CRC appended: isolates the check after the CRC."""
    return body + struct.pack("<I", zlib.crc32(body))


# -- layout: the documented offsets, built independently with struct + zlib ------------------
def test_command_layout_matches_protocol_md():
    body = (b"DSAF" + bytes([2, 2]) + (60).to_bytes(2, "little") + (0xA1B2C3D4).to_bytes(4, "little")
            + (12345).to_bytes(8, "little") + struct.pack("<d", 1.5) + struct.pack("<d", -0.25)
            + (0b101).to_bytes(4, "little"))
    body += hmac.new(KEY, body, "sha256").digest()[:16]  # the tag: HMAC-SHA256 of header and body
    expected = body + zlib.crc32(body).to_bytes(4, "little")
    got = FrameEncoder().command(0xA1B2C3D4, 12345, 1.5, -0.25, CommandFlag.ARM | CommandFlag.REHOME, key=KEY)
    assert bytes(got) == expected and tag_ok(KEY, got) and not tag_ok(bytes(32), got)
    assert len(expected) == SIZE[FrameType.COMMAND] == 60


def test_sensor_layout_matches_protocol_md():
    f = SensorFrame(session=7, tick=2**40 + 3, counts_f=-800_000, counts_c=80_000_000, u_f=-0.001,
                    u_c=2.5, status=int(Status.LOCK_F | Status.ARMED), missed_run=1, missed_total=9,
                    rejected_total=4)
    raw = encode(f)
    assert len(raw) == SIZE[FrameType.SENSOR] == 72
    assert raw[:4] == MAGIC and raw[4] == VERSION and raw[5] == 1
    assert int.from_bytes(raw[6:8], "little") == 72
    assert int.from_bytes(raw[8:12], "little") == 7
    assert int.from_bytes(raw[12:20], "little") == 2**40 + 3
    assert int.from_bytes(raw[20:28], "little", signed=True) == -800_000
    assert int.from_bytes(raw[28:36], "little", signed=True) == 80_000_000
    assert struct.unpack("<d", raw[36:44])[0] == -0.001
    assert struct.unpack("<d", raw[44:52])[0] == 2.5
    assert int.from_bytes(raw[52:56], "little") == 0b10001
    assert [int.from_bytes(raw[i:i + 4], "little") for i in (56, 60, 64)] == [1, 9, 4]
    assert int.from_bytes(raw[68:72], "little") == zlib.crc32(raw[:68])


def test_sizes():
    assert SIZE == {FrameType.SENSOR: 72, FrameType.COMMAND: 60, FrameType.RESET: 40, FrameType.INFO: 72}


# -- round trips ------------------------------------------------------------------------------
@settings(max_examples=150, deadline=None)
@given(any_frame)
def test_round_trip_every_type(frame):
    back = decode(encode(frame))
    assert _same(frame, back)


def test_decoder_reuses_one_object_per_type():
    dec = FrameDecoder()
    a = dec.decode(encode(CommandFrame(1, 5, 0.5, 0.25, 0)))
    b = dec.decode(encode(CommandFrame(1, 6, 0.75, 0.0, 0)))
    assert a is b and b.tick == 6
    fresh = FrameDecoder(reuse=False)
    assert fresh.decode(encode(ResetFrame(1, 0.0))) is not fresh.decode(encode(ResetFrame(1, 0.0)))


def test_decode_respects_nbytes_of_a_larger_buffer():
    raw = encode(CommandFrame(3, 9, 1.0, 2.0, 0))
    buf = bytearray(2048)
    buf[: len(raw)] = raw
    assert FrameDecoder().decode(memoryview(buf), len(raw)).tick == 9


# -- rejection, per reason ---------------------------------------------------------------------
def _command() -> bytes:
    return encode(CommandFrame(session=1, tick=10, u_f=0.1, u_c=-0.2, flags=0))


def _case(name: str) -> bytes:
    good = _command()
    header, rest = good[:12], good[12:-4]
    if name == "empty":
        return b""
    if name == "short":
        return good[:23]
    if name == "truncated":
        return good[:-1]
    if name == "extended":
        return good + b"\0"
    if name == "length_field":
        return _resealed(header[:6] + (45).to_bytes(2, "little") + header[8:] + rest + b"\0")
    if name == "magic":
        return _resealed(b"DSAG" + header[4:] + rest)
    if name == "version":
        return _resealed(header[:4] + bytes([VERSION + 1]) + header[5:] + rest)
    if name == "unknown_type":
        return _resealed(header[:5] + bytes([99]) + header[6:] + rest)
    if name == "crc":
        return good[:-4] + bytes([good[-4] ^ 1]) + good[-3:]
    if name == "flags":
        return _resealed(good[:36] + (1 << 7).to_bytes(4, "little") + good[40:-4])
    if name == "nan":
        return _resealed(good[:20] + struct.pack("<d", math.nan) + good[28:-4])
    if name == "inf":
        return _resealed(good[:28] + struct.pack("<d", -math.inf) + good[36:-4])
    raise AssertionError(name)


@pytest.mark.parametrize(("case", "reason"), [
    ("empty", Reject.LENGTH), ("short", Reject.LENGTH), ("truncated", Reject.LENGTH),
    ("extended", Reject.LENGTH), ("length_field", Reject.LENGTH), ("magic", Reject.MAGIC),
    ("version", Reject.VERSION), ("unknown_type", Reject.TYPE), ("crc", Reject.CRC),
    ("flags", Reject.FLAGS), ("nan", Reject.VALUE), ("inf", Reject.VALUE),
])
def test_each_malformed_frame_is_rejected_with_its_reason_and_counted(case, reason):
    dec = FrameDecoder(accept=(FrameType.COMMAND,))
    with pytest.raises(FrameError) as e:
        dec.decode(_case(case))
    assert e.value.reason is reason
    assert dec.rejects[reason] == 1 and dec.rejected == 1 and dec.accepted == 0
    assert dec.try_decode(_case(case)) is None
    assert dec.rejects[reason] == 2


def test_wrong_direction_is_a_type_reject():
    host = FrameDecoder(accept=(FrameType.SENSOR, FrameType.INFO))
    with pytest.raises(FrameError) as e:
        host.decode(_command())
    assert e.value.reason is Reject.TYPE and "not accepted" in str(e.value)


def test_reserved_status_bits_and_bad_info_are_rejected():
    sensor = encode(SensorFrame(1, 1, 0, 0, 0.0, 0.0, int(Status.LOCK_F), 0, 0, 0))
    bad_status = _resealed(sensor[:52] + (1 << 20).to_bytes(4, "little") + sensor[56:-4])
    with pytest.raises(FrameError) as e:
        decode(bad_status)
    assert e.value.reason is Reject.FLAGS
    info = encode(InfoFrame(1, 20000.0, 1.25e-9, 2.5e-5, 20, 0, 99))
    for offset, raw in ((12, struct.pack("<d", -1.0)), (20, struct.pack("<d", 0.0)),
                        (36, (0).to_bytes(4, "little")), (40, (7).to_bytes(4, "little"))):
        broken = _resealed(info[:offset] + raw + info[offset + len(raw):-4])
        with pytest.raises(FrameError) as e:
            decode(broken)
        assert e.value.reason is Reject.VALUE


# -- fuzzing: never anything but a frame or a FrameError --------------------------------------
@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_fuzz_random_bytes_never_crash(data):
    dec = FrameDecoder()
    frame = dec.try_decode(data)
    assert (frame is None) == (dec.rejected == 1)
    if frame is not None:  # only if it really is a frame: re-encoding gives the same bytes (but the tag)
        tagged = frame.TYPE in TAGGED
        assert encode(frame)[: -20 if tagged else None] == data[: -20 if tagged else None]


@settings(max_examples=200, deadline=None)
@given(any_frame, st.data())
def test_fuzz_any_burst_of_up_to_32_bits_is_rejected(frame, data):
    """CRC-32 detects every error burst of <= 32 bits; the header checks may catch it first."""
    raw = bytearray(encode(frame))
    start = data.draw(st.integers(0, len(raw) - 1), label="start")
    width = data.draw(st.integers(1, min(4, len(raw) - start)), label="width")
    pattern = data.draw(st.binary(min_size=width, max_size=width).filter(lambda b: b[0] and b[-1]),
                        label="pattern")
    for i, b in enumerate(pattern):
        raw[start + i] ^= b
    with pytest.raises(FrameError):
        decode(bytes(raw))


@settings(max_examples=100, deadline=None)
@given(any_frame, st.integers(0, 80))
def test_fuzz_truncation_and_extension_are_rejected(frame, n):
    raw = encode(frame)
    for bad in (raw[: n % len(raw)], raw + bytes(n + 1)):
        with pytest.raises(FrameError) as e:
            decode(bad)
        assert e.value.reason is Reject.LENGTH


# -- encoding refuses what the format cannot carry ---------------------------------------------
def test_encoder_refuses_bad_values_with_the_field_name():
    enc = FrameEncoder()
    with pytest.raises(ValueError, match="u_f"):
        enc.command(1, 0, math.nan, 0.0, key=KEY)
    with pytest.raises(ValueError, match="u_c"):
        enc.command(1, 0, 0.0, math.inf, key=KEY)
    with pytest.raises(ValueError, match="tick"):
        enc.command(1, -1, 0.0, 0.0, key=KEY)
    with pytest.raises(ValueError, match="session"):
        enc.command(2**32, 0, 0.0, 0.0, key=KEY)
    with pytest.raises(ValueError, match="reserved"):
        enc.command(1, 0, 0.0, 0.0, flags=1 << 5, key=KEY)
    with pytest.raises(ValueError, match="counts_f"):
        enc.sensor(1, 0, 2**63, 0, 0.0, 0.0, 0, 0, 0, 0)
    with pytest.raises(ValueError, match="fs"):
        enc.info(1, 0.0, 1e-9, 1e-5, 20, 0, key=KEY)
    with pytest.raises(ValueError, match="nonce"):
        enc.info(1, 2e4, 1e-9, 1e-5, 20, 0, 2**64, key=KEY)
    with pytest.raises(ValueError, match="give the key"):
        enc.reset(1, 0.0, key=None)


def test_mode_parse():
    assert Mode.parse("wallclock") is Mode.WALLCLOCK and Mode.parse(0) is Mode.LOCKSTEP
    with pytest.raises(ValueError, match="lockstep"):
        Mode.parse("fast")


# -- every field checked for range ---------------------------------------------
RIG_LIMITS = FrameLimits.from_rig(RigParams.default())
_FMT = {FrameType.SENSOR: "QqqddIIII", FrameType.COMMAND: "QddI", FrameType.RESET: "d",
        FrameType.INFO: "dddIIQ"}  # the body layouts of PROTOCOL.md section 3


def _raw(ftype: FrameType, *fields, session: int = 1) -> bytes:
    """A frame with a valid CRC packed straight from PROTOCOL.md (no encoder checks)."""
    tag = bytes(16) if ftype in TAGGED else b""  # (the decoder does not check a tag: its receiver does)
    size = 12 + struct.calcsize("<" + _FMT[ftype]) + len(tag) + 4
    return _resealed(struct.pack("<4sBBHI", MAGIC, VERSION, int(ftype), size, session)
                     + struct.pack("<" + _FMT[ftype], *fields) + tag)


_GOOD = {FrameType.SENSOR: (5, 0, 0, 0.0, 0.0, int(Status.LOCK_F), 0, 0, 0),
         FrameType.COMMAND: (5, 0.0, 0.0, 0), FrameType.RESET: (0.05,),
         FrameType.INFO: (20000.0, 1.25e-9, 2.5e-5, 20, 0, 0)}


def _with(ftype: FrameType, index: int, value):
    fields = list(_GOOD[ftype])
    fields[index] = value
    return _raw(ftype, *fields)


OUT_OF_RANGE = [
    # (frame type, field index, value, what): each decoded without complaint before
    (FrameType.SENSOR, 0, 2**63, "tick beyond int64"),
    (FrameType.SENSOR, 0, 2**64 - 1, "tick 2^64 - 1"),
    (FrameType.SENSOR, 1, RIG_LIMITS.counts_max + 1, "x_f counts off the rail"),
    (FrameType.SENSOR, 2, -(2**63), "x_c counts at the int64 minimum"),
    (FrameType.SENSOR, 3, 10.5, "applied u_f beyond the DAC range"),
    (FrameType.SENSOR, 4, -1e308, "applied u_c beyond the DAC range"),
    (FrameType.SENSOR, 6, 3, "missed_run > missed_total"),
    (FrameType.COMMAND, 0, 2**64 - 1, "command tick 2^64 - 1"),
    (FrameType.RESET, 0, 1e11, "x_c0 = 1e11 m (finite, far off the rail)"),
    (FrameType.RESET, 0, -0.02, "x_c0 just off the rail"),
    (FrameType.INFO, 2, 5e-5, "deadline of a whole tick"),
    (FrameType.INFO, 2, 10.0, "deadline of 10 s"),
]


@pytest.mark.parametrize(("ftype", "index", "value", "what"), OUT_OF_RANGE, ids=[c[3] for c in OUT_OF_RANGE])
def test_fields_out_of_range_are_value_rejects_and_counted(ftype, index, value, what):
    """Before: only non-finite voltages / x_c0 and a few INFO fields were checked; each of these
    decoded as a valid frame (the x_c0 = 1e11 RESET then killed the emulator)."""
    dec = FrameDecoder(limits=RIG_LIMITS)
    assert dec.try_decode(_raw(ftype, *_GOOD[ftype])) is not None  # the frame itself is fine
    with pytest.raises(FrameError) as e:
        dec.decode(_with(ftype, index, value))
    assert e.value.reason is Reject.VALUE, str(e.value)
    assert dec.rejects[Reject.VALUE] == 1 and dec.accepted == 1


@pytest.mark.parametrize(("ftype", "index", "value", "what"), OUT_OF_RANGE, ids=[c[3] for c in OUT_OF_RANGE])
def test_the_encoder_refuses_what_the_decoder_rejects(ftype, index, value, what):
    """Before: the encoder built these frames (or, for counts beyond int64, raised only at
    struct.pack, which is what killed the emulator). Now it refuses them by the same rules."""
    enc = FrameEncoder(RIG_LIMITS)
    fields = list(_GOOD[ftype])
    fields[index] = value
    build = {FrameType.SENSOR: lambda f: enc.sensor(1, *f),
             FrameType.COMMAND: lambda f: enc.command(1, *f, key=KEY),
             FrameType.RESET: lambda f: enc.reset(1, *f, key=KEY),
             FrameType.INFO: lambda f: enc.info(1, *f, key=KEY)}[ftype]
    build(_GOOD[ftype])
    with pytest.raises(ValueError):
        build(fields)


def test_limits_of_the_rig_are_its_rail_stroke_and_dac():
    rig = RigParams.default()
    lim = FrameLimits.from_rig(rig)
    res = rig.sensor.resolution_m
    assert (lim.x_c0_min_m, lim.x_c0_max_m) == (rig.friction.rail_min_m, rig.friction.rail_max_m)
    assert lim.counts_max * res == pytest.approx(rig.friction.rail_max_m + rig.fine.stroke_m, abs=res)
    assert lim.counts_min * res == pytest.approx(rig.friction.rail_min_m - rig.fine.stroke_m, abs=res)
    assert lim.voltage_max_V == rig.dac.range_V
    assert lim.counts_in_range(lim.counts_max) and not lim.counts_in_range(lim.counts_max + 1)
