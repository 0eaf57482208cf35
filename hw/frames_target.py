"""The target's end of the compiled frame codec (hw/frames_kernel.py holds the primitives and the
host's end): for the compiled emulated target, hw/target_loop.py, a datagram's verdict as
:class:`hw.protocol.FrameDecoder` gives it (:func:`check_frame`: COMMAND and RESET, also SENSOR and
INFO for a compiled echo host) and the SENSOR encoder.

:func:`check_frame` returns the frame type, or minus one plus the index of its
:class:`~hw.protocol.Reject` reason, in the decoder's order of checks; tests/test_hw_frames_target.py
checks it against the decoder on random and mutated datagrams. The tag is checked apart
(:func:`hw.frames_kernel.tag_ok`, with the key the receiver knows).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hw import frames_kernel as fk
from hw.ccall import flush_stale
from hw.protocol import (
    FLAGS_MASK,
    MIN_SIZE,
    SIZE,
    STATUS_MASK,
    TICK_MAX,
    VERSION,
    FrameLimits,
    FrameType,
    Mode,
    Reject,
)

MODES = np.array(sorted(int(m) for m in Mode), dtype=np.int64)
#: SIZE by type byte (0: no such type)
SIZE_BY_TYPE = np.zeros(max(int(t) for t in FrameType) + 1, dtype=np.int64)
for _t, _n in SIZE.items():
    SIZE_BY_TYPE[int(_t)] = _n
del _t, _n
#: check_frame's verdicts for a reject: -1 - its index here
REJECTS = tuple(Reject)
REJ_LENGTH, REJ_MAGIC, REJ_VERSION, REJ_TYPE, REJ_CRC, REJ_FLAGS, REJ_VALUE = (
    -1 - REJECTS.index(r) for r in (Reject.LENGTH, Reject.MAGIC, Reject.VERSION, Reject.TYPE, Reject.CRC,
                                    Reject.FLAGS, Reject.VALUE))
assert TICK_MAX == 2**63 - 1  # check_frame reads a tick as int64: beyond TICK_MAX is negative


def type_mask(types) -> int:
    """The ``accept`` bit mask of :func:`check_frame` for these frame types."""
    return sum(1 << int(FrameType(t)) for t in types)


def limits_array(lim: FrameLimits) -> np.ndarray:
    """The ranges :func:`check_frame` checks, as its float64[5] ``lim``: x_c0 min, max (m),
    counts min, max, voltage max (V) (counts as floats: a range wider than 2^53 counts is rounded
    outward, which no rig reaches)."""
    return np.array([lim.x_c0_min_m, lim.x_c0_max_m, float(lim.counts_min), float(lim.counts_max),
                     lim.voltage_max_V], dtype=np.float64)


@njit(nogil=True)
def encode_sensor(b, session, tick, counts_f, counts_c, u_f, u_c, status, missed_run, missed_total,
                  rejected_total):
    """A SENSOR frame into b[:SENSOR_SIZE] (hw.protocol.FrameEncoder.sensor; counters saturate at
    2^32 - 1; the caller keeps the fields in range)."""
    fk.wr_header(b, fk.T_SENSOR, fk.SENSOR_SIZE, session)
    fk.wr_i64(b, fk.S_TICK, tick)
    fk.wr_i64(b, fk.S_COUNTS_F, counts_f)
    fk.wr_i64(b, fk.S_COUNTS_C, counts_c)
    fk.wr_f64(b, fk.S_U_F, u_f)
    fk.wr_f64(b, fk.S_U_C, u_c)
    fk.wr_u32(b, fk.S_STATUS, status)
    fk.wr_u32(b, fk.S_MISSED_RUN, min(missed_run, 0xFFFFFFFF))
    fk.wr_u32(b, fk.S_MISSED_TOTAL, min(missed_total, 0xFFFFFFFF))
    fk.wr_u32(b, fk.S_REJECTED_TOTAL, min(rejected_total, 0xFFFFFFFF))
    fk.wr_u32(b, fk.S_CRC, fk.crc32(b, fk.S_CRC))


@njit(nogil=True, cache=True)
def _finite(v):
    return -math.inf < v < math.inf


@njit(nogil=True)
def check_frame(b, n, accept, lim):
    """The verdict on the datagram b[:n]: its frame type if valid, else -1 - the index of the
    :class:`~hw.protocol.Reject` reason, in the checks' order of hw.protocol.FrameDecoder.
    ``accept``: :func:`type_mask` of the types valid here (a Python call: give the kernel its result);
    ``lim``: :func:`limits_array`. The tag is not checked here."""
    if n < MIN_SIZE:
        return REJ_LENGTH
    if fk.rd_u32(b, fk.OFF_MAGIC) != fk.MAGIC_U32:
        return REJ_MAGIC
    if b[fk.OFF_VERSION] != VERSION:
        return REJ_VERSION
    t = np.int64(b[fk.OFF_TYPE])
    if t >= SIZE_BY_TYPE.size or SIZE_BY_TYPE[t] == 0 or not (accept >> t) & 1:
        return REJ_TYPE
    size = SIZE_BY_TYPE[t]
    if fk.rd_u16(b, fk.OFF_LENGTH) != size or n != size:
        return REJ_LENGTH
    if fk.crc32(b, size - fk.CRC_SIZE) != fk.rd_u32(b, size - fk.CRC_SIZE):
        return REJ_CRC
    if t == fk.T_COMMAND:
        if fk.rd_u32(b, fk.C_FLAGS) & ~FLAGS_MASK:
            return REJ_FLAGS
        u_f, u_c = fk.rd_f64(b, fk.C_U_F), fk.rd_f64(b, fk.C_U_C)
        if fk.rd_i64(b, fk.C_TICK) < 0 or not (_finite(u_f) and _finite(u_c)):
            return REJ_VALUE  # a u64 tick beyond TICK_MAX reads negative
    elif t == fk.T_RESET:
        x = fk.rd_f64(b, fk.R_X_C0)
        if not (lim[0] <= x <= lim[1] and _finite(x)):
            return REJ_VALUE
    elif t == fk.T_SENSOR:
        if fk.rd_u32(b, fk.S_STATUS) & ~STATUS_MASK:
            return REJ_FLAGS
        cf, cc = fk.rd_i64(b, fk.S_COUNTS_F), fk.rd_i64(b, fk.S_COUNTS_C)
        u_f, u_c, v = fk.rd_f64(b, fk.S_U_F), fk.rd_f64(b, fk.S_U_C), lim[4]
        if (fk.rd_i64(b, fk.S_TICK) < 0 or not (lim[2] <= cf <= lim[3] and lim[2] <= cc <= lim[3])
                or not (-v <= u_f <= v and -v <= u_c <= v and _finite(u_f) and _finite(u_c))
                or fk.rd_u32(b, fk.S_MISSED_RUN) > fk.rd_u32(b, fk.S_MISSED_TOTAL)):
            return REJ_VALUE
    elif t == fk.T_INFO:  # hw.protocol.check_info
        fs, res, dl = fk.rd_f64(b, fk.I_FS), fk.rd_f64(b, fk.I_RES), fk.rd_f64(b, fk.I_DEADLINE)
        mode = fk.rd_u32(b, fk.I_MODE)
        known = False
        for k in MODES:
            known |= mode == k
        if not (0 < fs < math.inf and 0 < res < math.inf and 0 <= dl < 1.0 / fs
                and fk.rd_u32(b, fk.I_MISS_LIMIT) >= 1 and known):
            return REJ_VALUE
    return t


flush_stale(vars(), "frames_target.inlined.sha256")  # the cached kernels match the sources they compile in
