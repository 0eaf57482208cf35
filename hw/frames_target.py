"""The target's side of the frame codec of hw/protocol.py for numba kernels (the compiled emulated
target, hw/target_loop.py: COMMAND and RESET checked, SENSOR encoded; a COMMAND encoder for tests and
benchmarks; the host's side, for the compiled rig loop, is hw/frames_kernel.py): CRC32 and the
HMAC-SHA256 tags from the libraries, field access at offsets derived from hw/protocol.py's struct
formats (:func:`hw.protocol.field_offsets`), the decoder's checks in its order
(:class:`hw.protocol.Reject`).

* CRC32: zlib's ``crc32`` (ctypes), the same function as Python's ``zlib.crc32``;
* HMAC-SHA256: OpenSSL libcrypto's ``SHA256_Update``/``SHA256_Final`` (ctypes) from precomputed inner
  and outer midstates (:func:`hmac_key`: the key's ipad and opad blocks hashed once), so a tag costs
  four SHA-256 compressions and no allocation (~0.6 us with the CRC on this machine);
* :func:`check_frame`: a datagram's verdict as :class:`hw.protocol.FrameDecoder` gives it (the frame
  type, or minus one plus the index of its :class:`~hw.protocol.Reject` reason), checked against it on
  random and mutated datagrams in tests/test_hw_frames_target.py.

Buffers are uint8 arrays; an HMAC key is the uint8 array :func:`hmac_key` returns (inner midstate,
then outer); ``ctx`` (uint8[CTX_BYTES]) and ``dig`` (uint8[32]) are the caller's scratch. The kernels
call ctypes functions, so numba cannot cache them: they compile in each process (~seconds), before
anything is armed.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

from hw.auth import TAG_SIZE
from hw.protocol import (
    FLAGS_MASK,
    MAGIC,
    MIN_SIZE,
    SIZE,
    STATUS_MASK,
    TICK_MAX,
    VERSION,
    FrameLimits,
    FrameType,
    Mode,
    Reject,
    field_offsets,
)

_z = ctypes.CDLL(ctypes.util.find_library("z"))
c_crc32 = _z.crc32
c_crc32.argtypes = [ctypes.c_ulong, ctypes.c_void_p, ctypes.c_uint]
c_crc32.restype = ctypes.c_ulong
_crypto = ctypes.CDLL(ctypes.util.find_library("crypto"))
c_sha256_init = _crypto.SHA256_Init
c_sha256_init.argtypes = [ctypes.c_void_p]
c_sha256_init.restype = ctypes.c_int
c_sha256_update = _crypto.SHA256_Update
c_sha256_update.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t]
c_sha256_update.restype = ctypes.c_int
c_sha256_final = _crypto.SHA256_Final
c_sha256_final.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
c_sha256_final.restype = ctypes.c_int

CTX_BYTES = 128  #: room for OpenSSL's SHA256_CTX (112 bytes)
DIGEST_BYTES = 32
_BLOCK = 64  # SHA-256 block

# -- the layout, from hw/protocol.py ---------------------------------------------------------
_H = field_offsets(FrameType.SENSOR)  # the header's offsets are every type's
_S, _C, _R = field_offsets(FrameType.SENSOR), field_offsets(FrameType.COMMAND), field_offsets(FrameType.RESET)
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
_I = field_offsets(FrameType.INFO)
I_FS, I_RES, I_DEADLINE, I_MISS_LIMIT, I_MODE = (_I["fs_hz"], _I["resolution_m"], _I["deadline_s"],
                                                 _I["miss_limit"], _I["mode"])
MODES = np.array(sorted(int(m) for m in Mode), dtype=np.int64)
SENSOR_SIZE, COMMAND_SIZE, RESET_SIZE = SIZE[FrameType.SENSOR], SIZE[FrameType.COMMAND], SIZE[FrameType.RESET]
#: SIZE by type byte (0: no such type)
SIZE_BY_TYPE = np.zeros(max(int(t) for t in FrameType) + 1, dtype=np.int64)
for _t, _n in SIZE.items():
    SIZE_BY_TYPE[int(_t)] = _n
MAGIC_U32 = int.from_bytes(MAGIC, "little")
T_SENSOR, T_COMMAND, T_RESET, T_INFO = (int(FrameType.SENSOR), int(FrameType.COMMAND), int(FrameType.RESET),
                                        int(FrameType.INFO))
#: check_frame's verdicts for a reject: -1 - its index here
REJECTS = tuple(Reject)
REJ_LENGTH, REJ_MAGIC, REJ_VERSION, REJ_TYPE, REJ_CRC, REJ_FLAGS, REJ_VALUE = (
    -1 - REJECTS.index(r) for r in (Reject.LENGTH, Reject.MAGIC, Reject.VERSION, Reject.TYPE, Reject.CRC,
                                    Reject.FLAGS, Reject.VALUE))
del _t, _n


def type_mask(types) -> int:
    """The ``accept`` bit mask of :func:`check_frame` for these frame types."""
    return sum(1 << int(FrameType(t)) for t in types)


def limits_array(lim: FrameLimits) -> np.ndarray:
    """The ranges :func:`check_frame` checks, as its float64[5] ``lim``: x_c0 min, max (m),
    counts min, max, voltage max (V) (counts as floats: a range wider than 2^53 counts is rounded
    outward, which no rig reaches)."""
    return np.array([lim.x_c0_min_m, lim.x_c0_max_m, float(lim.counts_min), float(lim.counts_max),
                     lim.voltage_max_V], dtype=np.float64)


# -- fields (little-endian, byte by byte: a numba array view per field costs ~100 ns) -------------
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


# -- CRC32 and HMAC-SHA256 ---------------------------------------------------------------------
@njit(nogil=True)
def crc32(b, n):
    """zlib.crc32(b[:n])."""
    return np.int64(c_crc32(0, b.ctypes, n))


@njit(nogil=True)
def _midstates(key, hk, blk):
    for half, pad in ((0, 0x36), (1, 0x5C)):
        for i in range(_BLOCK):
            blk[i] = pad
        for i in range(key.size):
            blk[i] ^= key[i]
        ctx = hk[half * CTX_BYTES:(half + 1) * CTX_BYTES]
        c_sha256_init(ctx.ctypes)
        c_sha256_update(ctx.ctypes, blk.ctypes, _BLOCK)


def hmac_key(key: bytes) -> np.ndarray:
    """The HMAC-SHA256 key ``key`` (at most one block, 64 bytes) as :func:`hmac_digest` takes it."""
    if len(key) > _BLOCK:
        raise ValueError(f"an HMAC key here is at most {_BLOCK} bytes, got {len(key)}")
    hk = np.zeros(2 * CTX_BYTES, dtype=np.uint8)
    _midstates(np.frombuffer(bytes(key), dtype=np.uint8).copy(), hk, np.zeros(_BLOCK, dtype=np.uint8))
    return hk


def scratch() -> tuple[np.ndarray, np.ndarray]:
    """(ctx, dig): the scratch arrays of :func:`hmac_digest` and :func:`tag_ok`."""
    return np.zeros(CTX_BYTES, dtype=np.uint8), np.zeros(DIGEST_BYTES, dtype=np.uint8)


@njit(nogil=True)
def hmac_digest(hk, ctx, dig, b, n):
    """HMAC-SHA256(key, b[:n]) into ``dig``."""
    ctx[:] = hk[:CTX_BYTES]
    c_sha256_update(ctx.ctypes, b.ctypes, n)
    c_sha256_final(dig.ctypes, ctx.ctypes)
    ctx[:] = hk[CTX_BYTES:]
    c_sha256_update(ctx.ctypes, dig.ctypes, DIGEST_BYTES)
    c_sha256_final(dig.ctypes, ctx.ctypes)


@njit(nogil=True)
def tag_ok(hk, ctx, dig, b, n):
    """Does the frame b[:n] (a tagged type of the right size) carry the tag of its header and body
    under the key ``hk``? (hw.protocol.tag_ok; the comparison does not stop at the first difference)"""
    at = n - 4 - TAG_SIZE
    hmac_digest(hk, ctx, dig, b, at)
    diff = 0
    for i in range(TAG_SIZE):
        diff |= dig[i] ^ b[at + i]
    return diff == 0


@njit(nogil=True)
def seal(b, n, hk, ctx, dig, tagged):
    """Write the tag (when ``tagged``) and the CRC of the frame b[:n] into its last bytes."""
    at = n - 4
    if tagged:
        at -= TAG_SIZE
        hmac_digest(hk, ctx, dig, b, at)
        for i in range(TAG_SIZE):
            b[at + i] = dig[i]
        at += TAG_SIZE
    wr_u32(b, at, crc32(b, at))


@njit(nogil=True)
def _header(b, ftype, size, session):
    wr_u32(b, OFF_MAGIC, MAGIC_U32)
    b[OFF_VERSION] = VERSION
    b[OFF_TYPE] = ftype
    wr_u16(b, OFF_LENGTH, size)
    wr_u32(b, OFF_SESSION, session)


# -- encoders -------------------------------------------------------------------------------------
@njit(nogil=True)
def encode_sensor(b, session, tick, counts_f, counts_c, u_f, u_c, status, missed_run, missed_total,
                  rejected_total):
    """A SENSOR frame into b[:SENSOR_SIZE] (hw.protocol.FrameEncoder.sensor; counters saturate at
    2^32 - 1; the caller keeps the fields in range)."""
    _header(b, T_SENSOR, SENSOR_SIZE, session)
    wr_i64(b, S_TICK, tick)
    wr_i64(b, S_COUNTS_F, counts_f)
    wr_i64(b, S_COUNTS_C, counts_c)
    wr_f64(b, S_U_F, u_f)
    wr_f64(b, S_U_C, u_c)
    wr_u32(b, S_STATUS, status)
    wr_u32(b, S_MISSED_RUN, min(missed_run, 0xFFFFFFFF))
    wr_u32(b, S_MISSED_TOTAL, min(missed_total, 0xFFFFFFFF))
    wr_u32(b, S_REJECTED_TOTAL, min(rejected_total, 0xFFFFFFFF))
    wr_u32(b, S_CRC, crc32(b, S_CRC))


@njit(nogil=True)
def encode_command(b, hk, ctx, dig, session, tick, u_f, u_c, flags):
    """A COMMAND frame into b[:COMMAND_SIZE], tagged with the session's key ``hk``."""
    _header(b, T_COMMAND, COMMAND_SIZE, session)
    wr_i64(b, C_TICK, tick)
    wr_f64(b, C_U_F, u_f)
    wr_f64(b, C_U_C, u_c)
    wr_u32(b, C_FLAGS, flags)
    seal(b, COMMAND_SIZE, hk, ctx, dig, True)


# -- the decoder's checks -----------------------------------------------------------------------
@njit(nogil=True, cache=True)
def _finite(v):
    return -math.inf < v < math.inf


@njit(nogil=True)
def check_frame(b, n, accept, lim):
    """The verdict on the datagram b[:n]: its frame type if valid, else -1 - the index of the
    :class:`~hw.protocol.Reject` reason, in the checks' order of hw.protocol.FrameDecoder.
    ``accept``: :func:`type_mask` of the types valid here (a Python call: give the kernel its result);
    ``lim``: :func:`limits_array`. The tag is not checked here (:func:`tag_ok`, with the key the
    receiver knows)."""
    if n < MIN_SIZE:
        return REJ_LENGTH
    if rd_u32(b, OFF_MAGIC) != MAGIC_U32:
        return REJ_MAGIC
    if b[OFF_VERSION] != VERSION:
        return REJ_VERSION
    t = np.int64(b[OFF_TYPE])
    if t >= SIZE_BY_TYPE.size or SIZE_BY_TYPE[t] == 0 or not (accept >> t) & 1:
        return REJ_TYPE
    size = SIZE_BY_TYPE[t]
    if rd_u16(b, OFF_LENGTH) != size or n != size:
        return REJ_LENGTH
    if crc32(b, size - 4) != rd_u32(b, size - 4):
        return REJ_CRC
    if t == T_COMMAND:
        if rd_u32(b, C_FLAGS) & ~FLAGS_MASK:
            return REJ_FLAGS
        if rd_i64(b, C_TICK) < 0 or not (_finite(rd_f64(b, C_U_F)) and _finite(rd_f64(b, C_U_C))):
            return REJ_VALUE  # a u64 tick beyond TICK_MAX reads negative
    elif t == T_RESET:
        x = rd_f64(b, R_X_C0)
        if not (lim[0] <= x <= lim[1] and _finite(x)):
            return REJ_VALUE
    elif t == T_SENSOR:
        if rd_u32(b, S_STATUS) & ~STATUS_MASK:
            return REJ_FLAGS
        cf, cc = rd_i64(b, S_COUNTS_F), rd_i64(b, S_COUNTS_C)
        u_f, u_c, v = rd_f64(b, S_U_F), rd_f64(b, S_U_C), lim[4]
        if (rd_i64(b, S_TICK) < 0 or not (lim[2] <= cf <= lim[3] and lim[2] <= cc <= lim[3])
                or not (-v <= u_f <= v and -v <= u_c <= v and _finite(u_f) and _finite(u_c))
                or rd_u32(b, S_MISSED_RUN) > rd_u32(b, S_MISSED_TOTAL)):
            return REJ_VALUE
    elif t == T_INFO:  # hw.protocol.check_info
        fs, res, dl = rd_f64(b, I_FS), rd_f64(b, I_RES), rd_f64(b, I_DEADLINE)
        mode = rd_u32(b, I_MODE)
        known = False
        for k in MODES:
            known |= mode == k
        if not (0 < fs < math.inf and 0 < res < math.inf and 0 <= dl < 1.0 / fs
                and rd_u32(b, I_MISS_LIMIT) >= 1 and known):
            return REJ_VALUE
    return t


assert TICK_MAX == 2**63 - 1  # check_frame reads a tick as int64: beyond TICK_MAX is negative
