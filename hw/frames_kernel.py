"""The frame codec of the compiled rig loop (numba, nopython, nogil): decode and check a SENSOR
frame, encode and tag a COMMAND frame, bit for bit as :mod:`hw.protocol` (hw/PROTOCOL.md).

Layouts are not declared here: every offset comes from :func:`hw.protocol.field_offsets` (the
struct formats) as a module constant, which numba folds into the kernels. The checks are
:func:`hw.protocol.check_sensor` / :func:`~hw.protocol.check_info` in the decoder's order
(length, magic, version, type, length field, CRC, flags, values); a reject returns
:data:`REJECT_BASE` + the index of its :class:`hw.protocol.Reject`.

CRC32 is zlib's own ``crc32`` (ctypes). The tag (HMAC-SHA256 truncated to 16 bytes, hw/auth.py)
is two SHA-256 compressions from precomputed ipad / opad midstates (:func:`hmac_midstates`), each
OpenSSL's ``SHA256_Transform`` (ctypes; ~85 ns with the CPU's SHA instructions, measured on the
project's loaded VM), or where libcrypto lacks it the compression written here (~750 ns there).
OpenSSL's one-shot ``HMAC()`` costs ~8 us a call through ctypes (it sets up its EVP context every
time). tests/test_hw_rigloop.py checks all of it bit-exactly against zlib, hashlib and hmac
(hypothesis).

Kernels calling ctypes functions cannot be cached by numba: they compile once per process, on
first use (hw/rigloop.py compiles before anything is armed).
"""

from __future__ import annotations

import ctypes
import ctypes.util

import numpy as np
from numba import njit

from dsa_mj.kernels.slots import Slots
from hw.auth import TAG_SIZE
from hw.protocol import (
    CRC_SIZE,
    FLAGS_MASK,
    HEADER_SIZE,
    MAGIC,
    SIZE,
    STATUS_MASK,
    TAGGED,
    VERSION,
    FrameType,
    Mode,
    Reject,
    field_offsets,
)

_libz = ctypes.CDLL(ctypes.util.find_library("z"))
c_crc32 = _libz.crc32  #: zlib's crc32(crc, buf, len): zlib.crc32's own code
c_crc32.argtypes = [ctypes.c_ulong, ctypes.c_void_p, ctypes.c_uint]
c_crc32.restype = ctypes.c_ulong

# -- the layout, from hw/protocol.py ------------------------------------------------------------
_S = field_offsets(FrameType.SENSOR)
_C = field_offsets(FrameType.COMMAND)
_I = field_offsets(FrameType.INFO)
_H = field_offsets(FrameType.SENSOR)  # the header is every type's
H_VERSION, H_TYPE, H_LENGTH, H_SESSION = _H["version"], _H["type"], _H["length"], _H["session"]
MAGIC_U32 = int.from_bytes(MAGIC, "little")
T_SENSOR, T_COMMAND, T_INFO = int(FrameType.SENSOR), int(FrameType.COMMAND), int(FrameType.INFO)
SENSOR_SIZE, COMMAND_SIZE, INFO_SIZE = SIZE[FrameType.SENSOR], SIZE[FrameType.COMMAND], SIZE[FrameType.INFO]
MIN_SIZE = min(SIZE.values())
S_TICK, S_CF, S_CC, S_UF, S_UC = _S["tick"], _S["counts_f"], _S["counts_c"], _S["u_f"], _S["u_c"]
S_STATUS, S_RUN, S_TOTAL, S_REJ, S_CRC = (_S["status"], _S["missed_run"], _S["missed_total"],
                                          _S["rejected_total"], _S["crc"])
C_TICK, C_UF, C_UC, C_FLAGS = _C["tick"], _C["u_f"], _C["u_c"], _C["flags"]
C_TAG, C_CRC = _C["tag"], _C["crc"]
I_FS, I_RES, I_DEADLINE, I_MISS, I_MODE, I_CRC = (_I["fs_hz"], _I["resolution_m"], _I["deadline_s"],
                                                  _I["miss_limit"], _I["mode"], _I["crc"])
STATUS_RESERVED = ~STATUS_MASK & 0xFFFFFFFF
MODE_MAX = max(int(m) for m in Mode)
assert min(int(m) for m in Mode) == 0 and HEADER_SIZE == _S["tick"] and CRC_SIZE == 4
assert FrameType.COMMAND in TAGGED and C_CRC - C_TAG == TAG_SIZE and FLAGS_MASK < 2**32
del _S, _C, _I, _H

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


# -- little-endian fields -----------------------------------------------------------------------
@njit(nogil=True, inline="always")
def _u8(b, o):
    return np.int64(b[o])


@njit(nogil=True)
def rd_u16(b, o):
    return _u8(b, o) | (_u8(b, o + 1) << 8)


@njit(nogil=True)
def rd_u32(b, o):
    return _u8(b, o) | (_u8(b, o + 1) << 8) | (_u8(b, o + 2) << 16) | (_u8(b, o + 3) << 24)


@njit(nogil=True)
def rd_i64(b, o):
    """An int64 (also a u64 below 2^63; a larger one reads negative)."""
    v = np.int64(0)
    for i in range(8):
        v |= _u8(b, o + i) << (8 * i)
    return v


@njit(nogil=True)
def rd_f64(b, o, bits):
    """A float64; ``bits``: an int64[1] scratch array."""
    bits[0] = rd_i64(b, o)
    return bits.view(np.float64)[0]


@njit(nogil=True)
def wr_uint(b, o, v, nbytes):
    for i in range(nbytes):
        b[o + i] = (v >> (8 * i)) & 0xFF


@njit(nogil=True)
def wr_f64(b, o, x, bits):
    bits.view(np.float64)[0] = x
    wr_uint(b, o, bits[0], 8)


@njit(nogil=True)
def crc32(b, n):
    """zlib.crc32(b[:n])."""
    return np.int64(c_crc32(0, b.ctypes, n))


# -- SHA-256 (FIPS 180-4) and the HMAC tag -------------------------------------------------------
_K = np.array([
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5,
    0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174,
    0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da,
    0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967,
    0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85,
    0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070,
    0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7, 0xc67178f2,
], dtype=np.int64)
_IV = np.array([0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab,
                0x5be0cd19], dtype=np.int64)
_M32 = 0xFFFFFFFF
_BLOCK = 64


@njit(nogil=True, inline="always")
def _rotr(x, n):
    return ((x >> n) | (x << (32 - n))) & _M32


@njit(nogil=True)
def sha256_compress(h, block, w):
    """One SHA-256 compression of the 64 bytes ``block`` into the state ``h`` (int64[8], 32-bit
    words) in place; ``w``: int64[64] scratch."""
    for t in range(16):
        w[t] = ((np.int64(block[4 * t]) << 24) | (np.int64(block[4 * t + 1]) << 16)
                | (np.int64(block[4 * t + 2]) << 8) | np.int64(block[4 * t + 3]))
    for t in range(16, 64):
        x, y = w[t - 15], w[t - 2]
        s0 = _rotr(x, 7) ^ _rotr(x, 18) ^ (x >> 3)
        s1 = _rotr(y, 17) ^ _rotr(y, 19) ^ (y >> 10)
        w[t] = (w[t - 16] + s0 + w[t - 7] + s1) & _M32
    a, b, c, d, e, f, g, hh = h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7]
    for t in range(64):
        S1 = _rotr(e, 6) ^ _rotr(e, 11) ^ _rotr(e, 25)
        ch = (e & f) ^ ((~e & _M32) & g)
        t1 = (hh + S1 + ch + _K[t] + w[t]) & _M32
        S0 = _rotr(a, 2) ^ _rotr(a, 13) ^ _rotr(a, 22)
        maj = (a & b) ^ (a & c) ^ (b & c)
        t2 = (S0 + maj) & _M32
        hh, g, f, e, d, c, b, a = g, f, e, (d + t1) & _M32, c, b, a, (t1 + t2) & _M32
    h[0] = (h[0] + a) & _M32
    h[1] = (h[1] + b) & _M32
    h[2] = (h[2] + c) & _M32
    h[3] = (h[3] + d) & _M32
    h[4] = (h[4] + e) & _M32
    h[5] = (h[5] + f) & _M32
    h[6] = (h[6] + g) & _M32
    h[7] = (h[7] + hh) & _M32


try:
    _libcrypto = ctypes.CDLL(ctypes.util.find_library("crypto") or "libcrypto.so.3")
    c_sha256_transform = _libcrypto.SHA256_Transform  #: one compression into SHA256_CTX.h (OpenSSL)
    c_sha256_transform.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    c_sha256_transform.restype = None
except (OSError, AttributeError):  # no libcrypto, or one built without the deprecated low-level API
    c_sha256_transform = None


@njit(nogil=True)
def _lib_compress(h, block, w):
    """:func:`sha256_compress` by OpenSSL: ``w``'s memory serves as its SHA256_CTX (28 uint32)."""
    ctx = w.view(np.uint32)
    for i in range(8):
        ctx[i] = h[i]
    c_sha256_transform(w.ctypes, block.ctypes)
    for i in range(8):
        h[i] = ctx[i]


#: the compression the tag uses: OpenSSL's when it has one
compress = _lib_compress if c_sha256_transform is not None else sha256_compress


@njit(nogil=True)
def _finish(h, data, n, prefix_bytes, blk, w):
    """Hash ``data[:n]`` into ``h`` (which has absorbed ``prefix_bytes`` already), with SHA-256's
    padding; ``blk``: uint8[64] scratch."""
    i = 0
    while n - i >= _BLOCK:
        blk[:] = data[i:i + _BLOCK]
        compress(h, blk, w)
        i += _BLOCK
    rest = n - i
    blk[:] = 0
    blk[:rest] = data[i:n]
    blk[rest] = 0x80
    if rest + 9 > _BLOCK:
        compress(h, blk, w)
        blk[:] = 0
    bits = (prefix_bytes + n) * 8
    for k in range(8):
        blk[_BLOCK - 1 - k] = (bits >> (8 * k)) & 0xFF
    compress(h, blk, w)


@njit(nogil=True)
def sha256(data, n, out):
    """SHA-256 of ``data[:n]`` into ``out`` (uint8[32]) (for the tests)."""
    h = _IV.copy()
    w = np.zeros(64, dtype=np.int64)
    blk = np.zeros(_BLOCK, dtype=np.uint8)
    _finish(h, data, n, 0, blk, w)
    for j in range(8):
        for k in range(4):
            out[4 * j + k] = (h[j] >> (24 - 8 * k)) & 0xFF


@njit(nogil=True)
def _midstate(key, pad, out):
    blk = np.zeros(_BLOCK, dtype=np.uint8)
    blk[:len(key)] = key
    for i in range(_BLOCK):
        blk[i] ^= pad
    out[:] = _IV
    compress(out, blk, np.zeros(64, dtype=np.int64))


def hmac_midstates(key: bytes) -> np.ndarray:
    """int64[16]: the SHA-256 states after the ipad and the opad block of HMAC with ``key``
    (at most 64 bytes: the rig's session keys are 32), what :func:`hmac_tag` starts from."""
    if len(key) > _BLOCK:
        raise ValueError(f"an HMAC key for the compiled tag has at most {_BLOCK} bytes, got {len(key)}")
    k = np.frombuffer(bytes(key), dtype=np.uint8)
    mid = np.zeros(16, dtype=np.int64)
    _midstate(k, 0x36, mid[:8])
    _midstate(k, 0x5C, mid[8:])
    return mid


@njit(nogil=True)
def hmac_tag(mid, data, n, out, at, sc_h, sc_blk, sc_w, sc_d):
    """The first TAG_SIZE bytes of HMAC-SHA256(key, data[:n]) into ``out[at:]``; ``mid`` from
    :func:`hmac_midstates`. Scratch: sc_h int64[8], sc_blk uint8[64], sc_w int64[64], sc_d uint8[32]."""
    sc_h[:] = mid[:8]
    _finish(sc_h, data, n, _BLOCK, sc_blk, sc_w)
    for j in range(8):
        for k in range(4):
            sc_d[4 * j + k] = (sc_h[j] >> (24 - 8 * k)) & 0xFF
    sc_h[:] = mid[8:]
    _finish(sc_h, sc_d, 32, _BLOCK, sc_blk, sc_w)
    for j in range(TAG_SIZE // 4):
        for k in range(4):
            out[at + 4 * j + k] = (sc_h[j] >> (24 - 8 * k)) & 0xFF


class TagScratch:
    """The scratch arrays of :func:`hmac_tag` (allocated once per run)."""

    def __init__(self) -> None:
        self.h = np.zeros(8, dtype=np.int64)
        self.blk = np.zeros(_BLOCK, dtype=np.uint8)
        self.w = np.zeros(64, dtype=np.int64)
        self.d = np.zeros(32, dtype=np.uint8)

    def arrays(self) -> tuple[np.ndarray, ...]:
        return self.h, self.blk, self.w, self.d


# -- the host's end: decode SENSOR / INFO, encode COMMAND -----------------------------------------
@njit(nogil=True)
def decode_host(b, n, lim_i, v_max, rx_i, rx_f, bits):
    """Check the datagram ``b[:n]`` as hw.protocol.FrameDecoder(accept=(SENSOR, INFO), limits)
    does: RX_SENSOR (its fields in rx_i / rx_f, layouts RxFrame / RxFloat), RX_OTHER (a valid
    INFO frame; rx_i[SESSION] set) or REJECT_BASE + the index of the Reject."""
    if n < MIN_SIZE:
        return RJ_LENGTH
    if rd_u32(b, 0) != MAGIC_U32:
        return RJ_MAGIC
    if _u8(b, H_VERSION) != VERSION:
        return RJ_VERSION
    ftype = _u8(b, H_TYPE)
    if ftype == T_SENSOR:
        size = SENSOR_SIZE
    elif ftype == T_INFO:
        size = INFO_SIZE
    else:
        return RJ_TYPE
    if rd_u16(b, H_LENGTH) != size or n != size:
        return RJ_LENGTH
    if crc32(b, size - 4) != rd_u32(b, size - 4):
        return RJ_CRC
    session = rd_u32(b, H_SESSION)
    if ftype == T_INFO:
        fs, res, dl = rd_f64(b, I_FS, bits), rd_f64(b, I_RES, bits), rd_f64(b, I_DEADLINE, bits)
        if not (0 < fs < np.inf) or not (0 < res < np.inf) or not (0 <= dl < 1.0 / fs):
            return RJ_VALUE
        if rd_u32(b, I_MISS) < 1 or rd_u32(b, I_MODE) > MODE_MAX:
            return RJ_VALUE
        rx_i[RxFrame.SESSION] = session
        return RX_OTHER
    status = rd_u32(b, S_STATUS)
    if status & STATUS_RESERVED:
        return RJ_FLAGS
    tick = rd_i64(b, S_TICK)
    if tick < 0:  # a u64 beyond TICK_MAX
        return RJ_VALUE
    cf, cc = rd_i64(b, S_CF), rd_i64(b, S_CC)
    lo, hi = lim_i[DecodeLimits.COUNTS_MIN], lim_i[DecodeLimits.COUNTS_MAX]
    if not (lo <= cf <= hi and lo <= cc <= hi):
        return RJ_VALUE
    u_f, u_c = rd_f64(b, S_UF, bits), rd_f64(b, S_UC, bits)
    if not (-v_max <= u_f <= v_max and -v_max <= u_c <= v_max and -np.inf < u_f < np.inf
            and -np.inf < u_c < np.inf):
        return RJ_VALUE
    run, total = rd_u32(b, S_RUN), rd_u32(b, S_TOTAL)
    if run > total:
        return RJ_VALUE
    rx_i[RxFrame.SESSION] = session
    rx_i[RxFrame.TICK] = tick
    rx_i[RxFrame.COUNTS_F] = cf
    rx_i[RxFrame.COUNTS_C] = cc
    rx_i[RxFrame.STATUS] = status
    rx_i[RxFrame.MISSED_RUN] = run
    rx_i[RxFrame.MISSED_TOTAL] = total
    rx_i[RxFrame.REJECTED_TOTAL] = rd_u32(b, S_REJ)
    rx_f[RxFloat.U_F] = u_f
    rx_f[RxFloat.U_C] = u_c
    return RX_SENSOR


@njit(nogil=True)
def encode_command(tx, session, tick, u_f, u_c, flags, mid, bits, sc_h, sc_blk, sc_w, sc_d):
    """The COMMAND frame (tick, u_f, u_c V, flags) of ``session`` into ``tx[:COMMAND_SIZE]``,
    tagged with the session key's midstates ``mid`` and CRC'd; as FrameEncoder.command."""
    wr_uint(tx, 0, MAGIC_U32, 4)
    tx[H_VERSION] = VERSION
    tx[H_TYPE] = T_COMMAND
    wr_uint(tx, H_LENGTH, COMMAND_SIZE, 2)
    wr_uint(tx, H_SESSION, session, 4)
    wr_uint(tx, C_TICK, tick, 8)
    wr_f64(tx, C_UF, u_f, bits)
    wr_f64(tx, C_UC, u_c, bits)
    wr_uint(tx, C_FLAGS, flags, 4)
    hmac_tag(mid, tx, C_TAG, tx, C_TAG, sc_h, sc_blk, sc_w, sc_d)
    wr_uint(tx, C_CRC, crc32(tx, C_CRC), 4)
