"""The frame codec of hw/protocol.py for numba kernels (nopython, nogil): the primitives both ends
use (field access, CRC32, the HMAC-SHA256 tag, the header), and the host's end for the compiled rig
loop (hw/rigloop.py): decode and check a SENSOR frame, encode and tag a COMMAND frame, bit for bit
as :mod:`hw.protocol` (hw/PROTOCOL.md). The target's end (COMMAND / RESET checked, SENSOR encoded,
for hw/target_loop.py) is hw/frames_target.py, on these primitives.

Layouts are not declared here: every offset comes from :func:`hw.protocol.field_offsets` (the
struct formats) as a module constant, which numba folds into the kernels. :func:`decode_host`'s
checks are :func:`hw.protocol.check_sensor` / :func:`~hw.protocol.check_info` in the decoder's
order (length, magic, version, type, length field, CRC, flags, values); a reject returns
:data:`REJECT_BASE` + the index of its :class:`hw.protocol.Reject`.

* CRC32: zlib's ``crc32`` (by symbol, hw/ccall.py), the same function as Python's ``zlib.crc32``;
* HMAC-SHA256 (hw/auth.py): OpenSSL libcrypto's ``SHA256_Update``/``SHA256_Final`` (by symbol) from
  precomputed inner and outer midstates (:func:`hmac_key`: the key's ipad and opad blocks hashed
  once into two SHA256_CTX), so a COMMAND's tag costs two SHA-256 compressions and no allocation:
  ~220 ns a tag inside a kernel on the project's loaded VM, against ~300 ns for two
  ``SHA256_Transform`` calls on midstate words (measured in the same run). OpenSSL's one-shot
  ``HMAC()`` costs ~8 us a call through ctypes (it sets up its EVP context every time);
* fields: little-endian, byte by byte (a numba array view per field costs ~100 ns).

Buffers are uint8 arrays; an HMAC key is the uint8 array :func:`hmac_key` returns (inner midstate,
then outer); ``ctx`` (uint8[CTX_BYTES]) and ``dig`` (uint8[DIGEST_BYTES]) are the caller's scratch
(:func:`scratch`). tests/test_hw_frames_target.py and tests/test_hw_rigloop.py check it all
bit-exactly against zlib, hmac and hw/protocol.py's Python codec (hypothesis).

The C functions are called by symbol name (hw/ccall.py), so the kernels are cached: compiled once per
install, loaded after (hw/rigloop.py and hw/target_loop.py load them before anything is armed).
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

from dsa_mj.kernels.slots import Slots
from hw.auth import TAG_SIZE
from hw.ccall import PTR, c_function, flush_stale, load_library
from hw.protocol import (
    CRC_SIZE,
    FLAGS_MASK,
    HEADER_SIZE,
    MAGIC,
    MIN_SIZE,
    SIZE,
    STATUS_MASK,
    TAGGED,
    VERSION,
    FrameType,
    Mode,
    Reject,
    field_offsets,
)

load_library("z")
load_library("crypto", "libcrypto.so.3")
c_crc32 = c_function("crc32", types.uint64, types.uint64, PTR, types.uint32)  #: zlib's crc32(crc, buf, len)
c_sha256_init = c_function("SHA256_Init", types.int32, PTR)  #: OpenSSL's SHA256_Init(ctx)
c_sha256_update = c_function("SHA256_Update", types.int32, PTR, PTR, types.uintp)  #: (ctx, data, len)
c_sha256_final = c_function("SHA256_Final", types.int32, PTR, PTR)  #: (digest, ctx)

CTX_BYTES = 128  #: room for OpenSSL's SHA256_CTX (112 bytes)
DIGEST_BYTES = 32
_BLOCK = 64  # SHA-256 block

# -- the layout, from hw/protocol.py ---------------------------------------------------------
_H = field_offsets(FrameType.SENSOR)  # the header's offsets are every type's
_S, _C, _R = field_offsets(FrameType.SENSOR), field_offsets(FrameType.COMMAND), field_offsets(FrameType.RESET)
_I = field_offsets(FrameType.INFO)
OFF_MAGIC, OFF_VERSION, OFF_TYPE, OFF_LENGTH, OFF_SESSION = (_H["magic"], _H["version"], _H["type"],
                                                              _H["length"], _H["session"])
S_TICK, S_COUNTS_F, S_COUNTS_C = _S["tick"], _S["counts_f"], _S["counts_c"]
S_U_F, S_U_C = _S["u_f"], _S["u_c"]
S_STATUS, S_MISSED_RUN, S_MISSED_TOTAL, S_REJECTED_TOTAL, S_CRC = (_S["status"], _S["missed_run"],
                                                                   _S["missed_total"], _S["rejected_total"],
                                                                   _S["crc"])
C_TICK, C_U_F, C_U_C, C_FLAGS = _C["tick"], _C["u_f"], _C["u_c"], _C["flags"]
C_TAG, C_CRC = _C["tag"], _C["crc"]
R_X_C0, R_TAG, R_CRC = _R["x_c0_m"], _R["tag"], _R["crc"]
I_FS, I_RES, I_DEADLINE, I_MISS_LIMIT, I_MODE = (_I["fs_hz"], _I["resolution_m"], _I["deadline_s"],
                                                 _I["miss_limit"], _I["mode"])
MAGIC_U32 = int.from_bytes(MAGIC, "little")
T_SENSOR, T_COMMAND, T_RESET, T_INFO = (int(FrameType.SENSOR), int(FrameType.COMMAND), int(FrameType.RESET),
                                        int(FrameType.INFO))
SENSOR_SIZE, COMMAND_SIZE, RESET_SIZE, INFO_SIZE = (SIZE[FrameType.SENSOR], SIZE[FrameType.COMMAND],
                                                    SIZE[FrameType.RESET], SIZE[FrameType.INFO])
STATUS_RESERVED = ~STATUS_MASK & 0xFFFFFFFF
MODE_MAX = max(int(m) for m in Mode)
assert min(int(m) for m in Mode) == 0 and HEADER_SIZE == S_TICK and CRC_SIZE == 4
assert FrameType.COMMAND in TAGGED and C_CRC - C_TAG == TAG_SIZE and FLAGS_MASK < 2**32
del _H, _S, _C, _R, _I


# -- fields (little-endian, byte by byte) ---------------------------------------------------------
@intrinsic
def _bits_of_f64(typingctx, v):
    """The IEEE-754 bits of a float64 as an int64 (no conversion)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.int64))
    return types.int64(types.float64), codegen


@intrinsic
def _f64_of_bits(typingctx, v):
    """The float64 whose IEEE-754 bits are the int64 ``v``."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))
    return types.float64(types.int64), codegen


@njit(nogil=True, cache=True)
def _rd(b, o, n):
    v = np.uint64(0)
    for k in range(n):
        v |= np.uint64(b[o + k]) << np.uint64(8 * k)
    return v


@njit(nogil=True, cache=True)
def _wr(b, o, n, v):
    u = np.uint64(v)
    for k in range(n):
        b[o + k] = np.uint8((u >> np.uint64(8 * k)) & np.uint64(0xFF))


@njit(nogil=True, cache=True)
def rd_u16(b, o):
    return np.int64(_rd(b, o, 2))


@njit(nogil=True, cache=True)
def rd_u32(b, o):
    return np.int64(_rd(b, o, 4))


@njit(nogil=True, cache=True)
def rd_i64(b, o):
    """A u64 or i64 field as int64 (a u64 beyond 2^63 - 1 reads negative)."""
    return np.int64(_rd(b, o, 8))


@njit(nogil=True, cache=True)
def rd_f64(b, o):
    return _f64_of_bits(np.int64(_rd(b, o, 8)))


@njit(nogil=True, cache=True)
def wr_u16(b, o, v):
    _wr(b, o, 2, np.int64(v))


@njit(nogil=True, cache=True)
def wr_u32(b, o, v):
    _wr(b, o, 4, np.int64(v))


@njit(nogil=True, cache=True)
def wr_i64(b, o, v):
    _wr(b, o, 8, np.int64(v))


@njit(nogil=True, cache=True)
def wr_f64(b, o, v):
    _wr(b, o, 8, _bits_of_f64(np.float64(v)))


@njit(nogil=True, cache=True)
def wr_header(b, ftype, size, session):
    """The header of a ``ftype`` frame of ``size`` bytes into b[:HEADER_SIZE]."""
    wr_u32(b, OFF_MAGIC, MAGIC_U32)
    b[OFF_VERSION] = VERSION
    b[OFF_TYPE] = ftype
    wr_u16(b, OFF_LENGTH, size)
    wr_u32(b, OFF_SESSION, session)


# -- CRC32 and HMAC-SHA256 ---------------------------------------------------------------------
@njit(nogil=True, cache=True)
def crc32(b, n):
    """zlib.crc32(b[:n])."""
    return np.int64(c_crc32(0, b, n))


@njit(nogil=True, cache=True)
def _midstates(key, hk, blk):
    for half, pad in ((0, 0x36), (1, 0x5C)):
        for i in range(_BLOCK):
            blk[i] = pad
        for i in range(key.size):
            blk[i] ^= key[i]
        ctx = hk[half * CTX_BYTES:(half + 1) * CTX_BYTES]
        c_sha256_init(ctx)
        c_sha256_update(ctx, blk, _BLOCK)


def hmac_key(key: bytes) -> np.ndarray:
    """The HMAC-SHA256 key ``key`` (at most one block, 64 bytes: the rig's session keys are 32) as
    :func:`hmac_digest` takes it: uint8[2 * CTX_BYTES], the SHA256_CTX after the ipad block, then
    after the opad block."""
    if len(key) > _BLOCK:
        raise ValueError(f"an HMAC key for the compiled tag has at most {_BLOCK} bytes, got {len(key)}")
    hk = np.zeros(2 * CTX_BYTES, dtype=np.uint8)
    _midstates(np.frombuffer(bytes(key), dtype=np.uint8).copy(), hk, np.zeros(_BLOCK, dtype=np.uint8))
    return hk


def scratch() -> tuple[np.ndarray, np.ndarray]:
    """(ctx, dig): the scratch arrays of :func:`hmac_digest` and what calls it."""
    return np.zeros(CTX_BYTES, dtype=np.uint8), np.zeros(DIGEST_BYTES, dtype=np.uint8)


@njit(nogil=True, cache=True)
def hmac_digest(hk, ctx, dig, b, n):
    """HMAC-SHA256(key, b[:n]) into ``dig``; ``hk`` from :func:`hmac_key`."""
    ctx[:] = hk[:CTX_BYTES]
    c_sha256_update(ctx, b, n)
    c_sha256_final(dig, ctx)
    ctx[:] = hk[CTX_BYTES:]
    c_sha256_update(ctx, dig, DIGEST_BYTES)
    c_sha256_final(dig, ctx)


@njit(nogil=True, cache=True)
def tag_ok(hk, ctx, dig, b, n):
    """Does the frame b[:n] (a tagged type of the right size) carry the tag of its header and body
    under the key ``hk``? (hw.protocol.tag_ok; the comparison does not stop at the first difference)"""
    at = n - CRC_SIZE - TAG_SIZE
    hmac_digest(hk, ctx, dig, b, at)
    diff = 0
    for i in range(TAG_SIZE):
        diff |= dig[i] ^ b[at + i]
    return diff == 0


@njit(nogil=True, cache=True)
def seal(b, n, hk, ctx, dig, tagged):
    """Write the tag (when ``tagged``: the first TAG_SIZE bytes of the HMAC) and the CRC of the
    frame b[:n] into its last bytes."""
    at = n - CRC_SIZE
    if tagged:
        at -= TAG_SIZE
        hmac_digest(hk, ctx, dig, b, at)
        for i in range(TAG_SIZE):
            b[at + i] = dig[i]
        at += TAG_SIZE
    wr_u32(b, at, crc32(b, at))


# -- the host's end: decode SENSOR / INFO, encode COMMAND -----------------------------------------
#: what :func:`decode_host` returns: a SENSOR frame (in ``rx_i`` / ``rx_f``), another accepted
#: frame (an INFO: valid, not used in a run), or REJECT_BASE + list(Reject).index(reason)
RX_SENSOR, RX_OTHER, REJECT_BASE = 0, 1, 2
RJ_LENGTH, RJ_MAGIC, RJ_VERSION, RJ_TYPE, RJ_CRC, RJ_FLAGS, RJ_VALUE = (REJECT_BASE + i
                                                                       for i, _ in enumerate(Reject))
assert [r.name for r in Reject] == ["LENGTH", "MAGIC", "VERSION", "TYPE", "CRC", "FLAGS", "VALUE"]


class RxFrame(Slots):
    """``rx_i``: the integer fields of the last decoded frame (int64)."""

    SESSION = "session id"
    TICK = "SENSOR tick"
    COUNTS_F = "x_f, counts"
    COUNTS_C = "x_c, counts"
    STATUS = "hw.protocol.Status bits"
    MISSED_RUN = "consecutive missed commands"
    MISSED_TOTAL = "missed commands in all"
    REJECTED_TOTAL = "our frames the target rejected"


class RxFloat(Slots):
    """``rx_f``: the float fields of the last decoded SENSOR frame."""

    U_F = "fine DAC output over the last tick, V"
    U_C = "coarse DAC output over the last tick, V"


class DecodeLimits(Slots):
    """``lim_i``: hw.protocol.FrameLimits as the decoder kernel takes them (int64)."""

    COUNTS_MIN = "smallest count a SENSOR frame may carry"
    COUNTS_MAX = "largest count a SENSOR frame may carry"


def decode_limits(limits) -> tuple[np.ndarray, float]:
    """(lim_i, voltage_max_V) of a :class:`hw.protocol.FrameLimits` for :func:`decode_host`."""
    lim_i = np.zeros(len(DecodeLimits), dtype=np.int64)
    lim_i[DecodeLimits.COUNTS_MIN], lim_i[DecodeLimits.COUNTS_MAX] = limits.counts_min, limits.counts_max
    return lim_i, float(limits.voltage_max_V)


@njit(nogil=True, cache=True)
def decode_host(b, n, lim_i, v_max, rx_i, rx_f):
    """Check the datagram ``b[:n]`` as hw.protocol.FrameDecoder(accept=(SENSOR, INFO), limits)
    does: RX_SENSOR (its fields in rx_i / rx_f, layouts RxFrame / RxFloat), RX_OTHER (a valid
    INFO frame; rx_i[SESSION] set) or REJECT_BASE + the index of the Reject."""
    if n < MIN_SIZE:
        return RJ_LENGTH
    if rd_u32(b, OFF_MAGIC) != MAGIC_U32:
        return RJ_MAGIC
    if b[OFF_VERSION] != VERSION:
        return RJ_VERSION
    ftype = np.int64(b[OFF_TYPE])
    if ftype == T_SENSOR:
        size = SENSOR_SIZE
    elif ftype == T_INFO:
        size = INFO_SIZE
    else:
        return RJ_TYPE
    if rd_u16(b, OFF_LENGTH) != size or n != size:
        return RJ_LENGTH
    if crc32(b, size - CRC_SIZE) != rd_u32(b, size - CRC_SIZE):
        return RJ_CRC
    session = rd_u32(b, OFF_SESSION)
    if ftype == T_INFO:
        fs, res, dl = rd_f64(b, I_FS), rd_f64(b, I_RES), rd_f64(b, I_DEADLINE)
        if not (0 < fs < np.inf) or not (0 < res < np.inf) or not (0 <= dl < 1.0 / fs):
            return RJ_VALUE
        if rd_u32(b, I_MISS_LIMIT) < 1 or rd_u32(b, I_MODE) > MODE_MAX:
            return RJ_VALUE
        rx_i[RxFrame.SESSION] = session
        return RX_OTHER
    status = rd_u32(b, S_STATUS)
    if status & STATUS_RESERVED:
        return RJ_FLAGS
    tick = rd_i64(b, S_TICK)
    if tick < 0:  # a u64 beyond TICK_MAX
        return RJ_VALUE
    cf, cc = rd_i64(b, S_COUNTS_F), rd_i64(b, S_COUNTS_C)
    lo, hi = lim_i[DecodeLimits.COUNTS_MIN], lim_i[DecodeLimits.COUNTS_MAX]
    if not (lo <= cf <= hi and lo <= cc <= hi):
        return RJ_VALUE
    u_f, u_c = rd_f64(b, S_U_F), rd_f64(b, S_U_C)
    if not (-v_max <= u_f <= v_max and -v_max <= u_c <= v_max and -np.inf < u_f < np.inf
            and -np.inf < u_c < np.inf):
        return RJ_VALUE
    run, total = rd_u32(b, S_MISSED_RUN), rd_u32(b, S_MISSED_TOTAL)
    if run > total:
        return RJ_VALUE
    rx_i[RxFrame.SESSION] = session
    rx_i[RxFrame.TICK] = tick
    rx_i[RxFrame.COUNTS_F] = cf
    rx_i[RxFrame.COUNTS_C] = cc
    rx_i[RxFrame.STATUS] = status
    rx_i[RxFrame.MISSED_RUN] = run
    rx_i[RxFrame.MISSED_TOTAL] = total
    rx_i[RxFrame.REJECTED_TOTAL] = rd_u32(b, S_REJECTED_TOTAL)
    rx_f[RxFloat.U_F] = u_f
    rx_f[RxFloat.U_C] = u_c
    return RX_SENSOR


@njit(nogil=True, cache=True)
def encode_command(b, hk, ctx, dig, session, tick, u_f, u_c, flags):
    """The COMMAND frame (tick, u_f, u_c V, flags) of ``session`` into b[:COMMAND_SIZE], tagged
    with the session key ``hk`` (:func:`hmac_key`) and CRC'd; as FrameEncoder.command."""
    wr_header(b, T_COMMAND, COMMAND_SIZE, session)
    wr_i64(b, C_TICK, tick)
    wr_f64(b, C_U_F, u_f)
    wr_f64(b, C_U_C, u_c)
    wr_u32(b, C_FLAGS, flags)
    seal(b, COMMAND_SIZE, hk, ctx, dig, True)


flush_stale(vars(), "frames_kernel.inlined.sha256")  # the cached kernels match the sources they compile in
