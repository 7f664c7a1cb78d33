"""Decimal text -> float64, correctly rounded (the same double as Python's ``float(text)``),
for the bulk JSON path and the CSV fast path: the Eisel-Lemire algorithm (Lemire, "Number
parsing at a gigabyte per second", 2021; without fallback: Mushtak & Lemire 2023) on a
<= 19-digit significand, and the digit scanners both tokenizers share.

``POW5_HI`` / ``POW5_LO``: the 128-bit truncated powers of five 5**q, q = Q_MIN..Q_MAX, as
two uint64 arrays; ``eisel_lemire``, ``significant_digits`` and ``exponent_digits`` are numba
kernel bodies (see ``mcap_kernels``, ``csv_kernels``); buffers are uint8 arrays. numba's
cache does not see edits here: after one, delete the callers' ``__pycache__/*.nb?`` entries."""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import leading_zeros  # LLVM's ctlz: one instruction

Q_MIN, Q_MAX = -342, 308
MAX_DIGITS = 19  #: significant digits a uint64 significand holds (10**19 < 2**64)
#: decimal exponents saturate here: far beyond Q_MIN..Q_MAX plus any buffer's digit count, so
#: a saturated exponent still gives 0 or inf exactly as the true one does
EXP_LIMIT = 1 << 50


def _pow5_table() -> tuple[np.ndarray, np.ndarray]:
    hi, lo = [], []
    for q in range(Q_MIN, Q_MAX + 1):
        if q < 0:
            p5 = 5 ** -q
            z = p5.bit_length()  # 2**z > p5 (no power of five is a power of two)
            if q >= -27:
                c = 2 ** (z + 127) // p5 + 1
            else:
                c = 2 ** (2 * z + 128) // p5 + 1
                while c >= 1 << 128:
                    c //= 2
        else:
            c = 5 ** q
            while c < 1 << 127:
                c *= 2
            while c >= 1 << 128:
                c //= 2
        hi.append(c >> 64)
        lo.append(c & (2**64 - 1))
    return np.array(hi, dtype=np.uint64), np.array(lo, dtype=np.uint64)


POW5_HI, POW5_LO = _pow5_table()

_U = np.uint64
_M32 = _U(0xFFFFFFFF)
_PRECISION_MASK = _U(0xFFFFFFFFFFFFFFFF >> 55)  # 52 mantissa bits + 3


@njit(cache=True, inline="always")
def _mul128(a, b):
    """(high, low) uint64 words of the 128-bit product a * b."""
    a_lo, a_hi, b_lo, b_hi = a & _M32, a >> _U(32), b & _M32, b >> _U(32)
    p0, p1, p2, p3 = a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi
    mid = (p0 >> _U(32)) + (p1 & _M32) + (p2 & _M32)
    return p3 + (p1 >> _U(32)) + (p2 >> _U(32)) + (mid >> _U(32)), (p0 & _M32) | (mid << _U(32))


@njit(cache=True, nogil=True)
def eisel_lemire(w, q, negative, hi_table, lo_table):
    """The double nearest to (-1)**negative * w * 10**q; ``w``: uint64 with <= 19 decimal
    digits, ``q``: int64 decimal exponent. Round half to even, like ``float(text)``."""
    if w == _U(0) or q < Q_MIN:
        bits = _U(0)
    elif q > Q_MAX:
        bits = _U(0x7FF) << _U(52)
    else:
        lz = np.int64(leading_zeros(w))
        w = w << _U(lz)
        i = q - Q_MIN
        high, low = _mul128(w, hi_table[i])
        if (high & _PRECISION_MASK) == _PRECISION_MASK:
            high2, _ = _mul128(w, lo_table[i])
            low = low + high2
            if high2 > low:
                high = high + _U(1)
        upper = np.int64(high >> _U(63))
        shift = _U(upper + 64 - 52 - 3)
        mantissa = high >> shift
        power2 = (((152170 + 65536) * q) >> 16) + 63 + upper - lz + 1023
        if power2 <= 0:  # subnormal
            if -power2 + 1 >= 64:
                mantissa = _U(0)
                power2 = 0
            else:
                mantissa = mantissa >> _U(-power2 + 1)
                mantissa = (mantissa + (mantissa & _U(1))) >> _U(1)
                power2 = 0 if mantissa < (_U(1) << _U(52)) else 1
            bits = (_U(power2) << _U(52)) | (mantissa & ((_U(1) << _U(52)) - _U(1)))
        else:
            if (low <= _U(1) and -4 <= q <= 23 and (mantissa & _U(3)) == _U(1)
                    and (mantissa << shift) == high):
                mantissa = mantissa & ~_U(1)  # exactly halfway: round to even, down
            mantissa = (mantissa + (mantissa & _U(1))) >> _U(1)
            if mantissa >= (_U(2) << _U(52)):
                mantissa = _U(1) << _U(52)
                power2 += 1
            mantissa = mantissa & ~(_U(1) << _U(52))
            if power2 >= 0x7FF:
                power2 = 0x7FF
                mantissa = _U(0)
            bits = (_U(power2) << _U(52)) | mantissa
    if negative:
        bits = bits | (_U(1) << _U(63))
    return bits


@njit(cache=True, inline="always")
def significant_digits(buf, i, end, w, digits, dropped):
    """Read the digits buf[i:stop) (up to the first non-digit or ``end``) into a significand
    that already holds ``digits`` significant digits in ``w`` (uint64): zeros before the first
    significant digit do not count, the first MAX_DIGITS go into ``w``, later ones only set
    ``dropped`` if non-zero. Returns (stop, w, digits, dropped, digits read)."""
    start = i
    if digits == 0:
        while i < end and buf[i] == 48:
            i += 1
    while i < end and digits < MAX_DIGITS and 48 <= buf[i] <= 57:  # three loops: ~10 % faster
        w = w * _U(10) + _U(buf[i] - 48)
        digits += 1
        i += 1
    while i < end and 48 <= buf[i] <= 57:
        digits += 1
        dropped = dropped or buf[i] != 48
        i += 1
    return i, w, digits, dropped, i - start


@njit(cache=True, inline="always")
def exponent_digits(buf, i, end):
    """The unsigned decimal exponent at buf[i:stop): (stop, value saturated at EXP_LIMIT,
    digits read)."""
    start, e = i, 0
    while i < end and 48 <= buf[i] <= 57:
        if e < EXP_LIMIT:
            e = e * 10 + (buf[i] - 48)
        i += 1
    return i, e, i - start
