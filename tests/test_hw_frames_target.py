"""The compiled frame codec (hw/frames_kernel.py's primitives, hw/frames_target.py's target end)
against hw/protocol.py's Python one, zlib and hmac: the same bytes encoded, the same verdict on every
datagram, the same tags."""

import hmac
import struct
import zlib

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dsa_mj.params import RigParams
from hw import frames_kernel as fk
from hw import frames_target as ft
from hw.protocol import SIZE, FrameDecoder, FrameEncoder, FrameError, FrameLimits, FrameType, field_offsets

KEY = bytes(range(32))
SESSION_KEY = bytes(range(100, 132))
LIM = FrameLimits.from_rig(RigParams.default())
ACCEPT_TARGET = (FrameType.COMMAND, FrameType.RESET)
ACCEPT_HOST = (FrameType.SENSOR, FrameType.INFO)


def _verdict_python(data: bytes, accept) -> int:
    dec = FrameDecoder(accept=accept, limits=LIM)
    try:
        return int(dec.decode(data).TYPE)
    except FrameError as e:
        return -1 - ft.REJECTS.index(e.reason)


def _verdict_kernel(data: bytes, accept) -> int:
    b = np.zeros(2048, dtype=np.uint8)
    b[:len(data)] = np.frombuffer(data, dtype=np.uint8)
    return int(ft.check_frame(b, len(data), ft.type_mask(accept), ft.limits_array(LIM)))


def _valid_frames() -> list[bytes]:
    enc = FrameEncoder()
    return [bytes(enc.command(7, 12, 0.25, -1.5, 1, key=SESSION_KEY)),
            bytes(enc.reset(7, 1e-3, key=KEY)),
            bytes(enc.sensor(7, 99, 1000, -2000, 0.5, -0.25, 0x13, 1, 4, 2)),
            bytes(enc.info(7, 20000.0, 1.25e-9, 25e-6, 20, 1, 12345, key=KEY))]


def test_offsets_are_the_struct_formats():
    off = field_offsets(FrameType.COMMAND)
    frame = _valid_frames()[0]
    assert struct.unpack_from("<Q", frame, off["tick"])[0] == 12
    assert struct.unpack_from("<d", frame, off["u_c"])[0] == -1.5
    assert off["crc"] == SIZE[FrameType.COMMAND] - 4


def test_crc_and_hmac_are_the_libraries():
    data = bytes(range(200))
    b = np.frombuffer(data, dtype=np.uint8).copy()
    ctx, dig = fk.scratch()
    for n in (0, 1, 40, 56, 64, 65, 200):
        assert fk.crc32(b, n) == zlib.crc32(data[:n])
        fk.hmac_digest(fk.hmac_key(KEY), ctx, dig, b, n)
        assert bytes(dig) == hmac.digest(KEY, data[:n], "sha256")


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=1, max_size=64), st.binary(max_size=120))
def test_hmac_matches_hashlib_for_any_key_and_data(key, data):
    b = np.zeros(max(len(data), 1), dtype=np.uint8)
    b[:len(data)] = np.frombuffer(data, dtype=np.uint8)
    ctx, dig = fk.scratch()
    fk.hmac_digest(fk.hmac_key(key), ctx, dig, b, len(data))
    assert bytes(dig) == hmac.digest(key, data, "sha256")


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=200))
def test_crc32_is_zlibs(data):
    b = np.frombuffer(data, dtype=np.uint8).copy() if data else np.zeros(0, dtype=np.uint8)
    assert fk.crc32(b, len(data)) == zlib.crc32(data)


def test_encoders_give_the_python_encoders_bytes():
    enc = FrameEncoder()
    b = np.zeros(128, dtype=np.uint8)
    ft.encode_sensor(b, 7, 99, 1000, -2000, 0.5, -0.25, 0x13, 1, 4, 2)
    assert bytes(b[:fk.SENSOR_SIZE]) == bytes(enc.sensor(7, 99, 1000, -2000, 0.5, -0.25, 0x13, 1, 4, 2))
    ctx, dig = fk.scratch()
    fk.encode_command(b, fk.hmac_key(SESSION_KEY), ctx, dig, 7, 12, 0.25, -1.5, 5)
    assert bytes(b[:fk.COMMAND_SIZE]) == bytes(enc.command(7, 12, 0.25, -1.5, 5, key=SESSION_KEY))


def test_tag_ok_accepts_the_key_and_refuses_any_other():
    frame = np.frombuffer(_valid_frames()[0], dtype=np.uint8).copy()
    ctx, dig = fk.scratch()
    assert fk.tag_ok(fk.hmac_key(SESSION_KEY), ctx, dig, frame, len(frame))
    assert not fk.tag_ok(fk.hmac_key(KEY), ctx, dig, frame, len(frame))
    frame[fk.C_TAG + 15] ^= 1
    assert not fk.tag_ok(fk.hmac_key(SESSION_KEY), ctx, dig, frame, len(frame))


def test_valid_frames_and_wrong_types_get_the_decoders_verdict():
    for data in _valid_frames():
        for accept in (ACCEPT_TARGET, ACCEPT_HOST):
            assert _verdict_kernel(data, accept) == _verdict_python(data, accept)
    assert _verdict_kernel(_valid_frames()[0], ACCEPT_TARGET) == int(FrameType.COMMAND)


def _with_crc(data: bytearray) -> bytes:
    struct.pack_into("<I", data, len(data) - 4, zlib.crc32(bytes(data[:-4])))
    return bytes(data)


@settings(max_examples=400, deadline=None)
@given(st.integers(0, 3), st.integers(0, 71), st.integers(0, 255), st.booleans(), st.integers(-3, 3),
       st.sampled_from([ACCEPT_TARGET, ACCEPT_HOST]))
def test_mutated_frames_get_the_decoders_verdict(which, at, value, fix_crc, cut, accept):
    """One byte of a valid frame replaced (the CRC recomputed or not), the datagram cut or padded:
    every field's range check is reached when the CRC is fixed."""
    data = bytearray(_valid_frames()[which])
    data[at % len(data)] = value
    if fix_crc:
        data = bytearray(_with_crc(data))
    data = bytes(data[:len(data) + cut]) if cut < 0 else bytes(data) + bytes(cut)
    assert _verdict_kernel(data, accept) == _verdict_python(data, accept)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=100), st.sampled_from([ACCEPT_TARGET, ACCEPT_HOST]))
def test_random_bytes_get_the_decoders_verdict(data, accept):
    assert _verdict_kernel(data, accept) == _verdict_python(data, accept)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([0.0, -0.0, 1e-3, -0.2, 0.2, 0.6, -1.0, float("inf"), float("nan"), 1e300]),
       st.sampled_from([0, 2**63 - 1, 2**63, 2**64 - 1]), st.integers(0, 15),
       st.sampled_from([0.0, 9.99, 10.0, 10.5, float("nan"), -float("inf")]),
       st.sampled_from([0, 10**9, LIM.counts_max, LIM.counts_max + 1, LIM.counts_min - 1]),
       st.integers(0, 2**32 - 1), st.integers(0, 3), st.integers(0, 3))
def test_field_ranges_get_the_decoders_verdict(x, tick, flags, u, counts, status, run, total):
    b = bytearray(_valid_frames()[1])  # RESET: x_c0 on the rail
    struct.pack_into("<d", b, field_offsets(FrameType.RESET)["x_c0_m"], x)
    cmd = bytearray(_valid_frames()[0])
    off = field_offsets(FrameType.COMMAND)
    struct.pack_into("<Q", cmd, off["tick"], tick)
    struct.pack_into("<d", cmd, off["u_f"], u)
    struct.pack_into("<I", cmd, off["flags"], flags)
    sen = bytearray(_valid_frames()[2])
    so = field_offsets(FrameType.SENSOR)
    struct.pack_into("<Q", sen, so["tick"], tick)
    struct.pack_into("<q", sen, so["counts_c"], counts)
    struct.pack_into("<d", sen, so["u_c"], u)
    struct.pack_into("<III", sen, so["status"], status, run, total)
    for data, accept in ((b, ACCEPT_TARGET), (cmd, ACCEPT_TARGET), (sen, ACCEPT_HOST)):
        data = _with_crc(data)
        assert _verdict_kernel(data, accept) == _verdict_python(data, accept)
