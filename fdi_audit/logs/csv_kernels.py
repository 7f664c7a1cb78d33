"""numba kernel of the CSV fast path (imported lazily by ``csv_fast``): the wanted numeric
cells of a block of whole rows, parsed without the GIL into float64 columns that are bit for
bit Python's ``float(cell)``.

A wanted cell is: spaces or tabs (tabs only if the delimiter is not a tab), an optional sign,
digits with an optional '.' and fraction (at least one digit in all), an optional exponent
e/E [sign] digits, spaces or tabs. Anything else (empty, nan, inf, '_', hex, ...) is not
this kernel's to decide. Nor are bytes the general parser treats specially anywhere in a
row: non-ASCII (its UTF-8 check), quotes, comments ('#'), a carriage return not before LF.

The scanners need no end checks: every row ends in LF, which no scanner steps over."""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from fdi_audit.logs.mcap_decimal import (MAX_DIGITS, POW5_HI, POW5_LO, eisel_lemire,
                                         exponent_digits, significant_digits)

UNUSUAL = -1
_TAB, _LF, _CR, _SPACE, _QUOTE, _HASH = 9, 10, 13, 32, 34, 35
_PLUS, _MINUS, _DOT, _E, _e = 43, 45, 46, 69, 101
_EXPONENT_MASK = np.uint64(0x7FF) << np.uint64(52)
_EXACT_INT = np.uint64(1 << 53)  #: integers up to this are exact doubles
_POW10 = np.array([10.0 ** k for k in range(23)])  #: exact doubles 10**0 .. 10**22
_U = np.uint64
_HIGH_NIBBLES, _SIXES = _U(0xF0F0F0F0F0F0F0F0), _U(0x0606060606060606)
_THREES, _ZEROS = _U(0x3333333333333333), _U(0x3030303030303030)
_BYTES_0_4 = _U(0x000000FF000000FF)
_MUL_100_1E6, _MUL_1_1E4 = _U(100 + (1000000 << 32)), _U(1 + (10000 << 32))


@njit(cache=True, inline="always")
def _at(buf, i):
    """buf[i] for an ``i`` known to be >= 0: numba adds a negative-index fix-up to every
    signed index, not to unsigned ones (~6 % of the kernel's time)."""
    return buf[np.uint64(i)]


@njit(cache=True, inline="always")
def _blanks(buf, i, delimiter):
    """The first position from ``i`` that is not a space (or a tab, if tabs do not delimit)."""
    while _at(buf, i) == _SPACE or (_at(buf, i) == _TAB and delimiter != _TAB):
        i += 1
    return i


@intrinsic
def _eight_bytes(typingctx, buf, i):
    """buf[i:i + 8] as a little-endian uint64, one unaligned load (the caller checks that
    the bytes exist; numba's indexing would add a negative-index check per byte). ``buf``:
    a contiguous uint8 array."""
    if not (isinstance(buf, types.Array) and buf.dtype == types.uint8 and buf.layout == "C"):
        return None

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        pointer = builder.bitcast(builder.gep(data, [args[1]]), ir.IntType(64).as_pointer())
        return builder.load(pointer, align=1)

    return types.uint64(buf, i), codegen


@njit(cache=True, inline="always")
def _digits(buf, i, w):
    """The digits from ``i`` appended to ``w`` (uint64, wraps beyond 19 digits): (stop, w).
    Eight at a time while there are (SWAR, as fast_float does), then one by one."""
    while i + 8 <= len(buf):
        v = _eight_bytes(buf, i)
        if (v & _HIGH_NIBBLES) | (((v + _SIXES) & _HIGH_NIBBLES) >> _U(4)) != _THREES:
            break  # not eight digits
        v = v - _ZEROS
        v = v * _U(10) + (v >> _U(8))  # pairs of digits in every other byte
        v = ((v & _BYTES_0_4) * _MUL_100_1E6 + ((v >> _U(16)) & _BYTES_0_4) * _MUL_1_1E4) >> _U(32)
        w = w * _U(100000000) + (v & _U(0xFFFFFFFF))
        i += 8
    while 48 <= _at(buf, i) <= 57:
        w = w * _U(10) + _U(_at(buf, i) - 48)
        i += 1
    return i, w


@njit(cache=True, inline="always")
def _long_significand(buf, i, end):
    """The significand at ``i`` (after the sign) of more than MAX_DIGITS digits:
    (w, decimal exponent of its last digit in w, dropped non-zero digits)."""
    i, w, digits, dropped, _ = significant_digits(buf, i, end, np.uint64(0), 0, False)
    q = max(digits - MAX_DIGITS, 0)  # integer digits beyond the significand's scale it up
    if _at(buf, i) == _DOT:
        beyond = max(digits - MAX_DIGITS, 0)
        i, w, digits, dropped, n_frac = significant_digits(buf, i + 1, end, w, digits, dropped)
        q -= n_frac - (max(digits - MAX_DIGITS, 0) - beyond)  # fraction digits in w
    return w, q, dropped


@njit(cache=True, inline="always")
def _cell(buf, i, delimiter, out, bits, c, row):
    """Parse the number cell at ``i`` into out[c, row] (float64; ``bits``: its uint64 view).
    Returns (stop, exact): ``stop`` the position of the delimiter or LF after it (of the LF
    of a CRLF), -1 if the cell is not of the grammar or overflows; not exact: more than
    MAX_DIGITS significant digits whose first MAX_DIGITS do not decide the double (the value
    written is then meaningless)."""
    end = len(buf)
    i = _blanks(buf, i, delimiter)
    negative = _at(buf, i) == _MINUS
    i += np.int64(negative or _at(buf, i) == _PLUS)  # no branch: signs are unpredictable
    start = i
    i, w = _digits(buf, i, np.uint64(0))
    n_int, n_frac = i - start, 0
    if _at(buf, i) == _DOT:
        i, w = _digits(buf, i + 1, w)
        n_frac = i - start - n_int - 1
    if n_int + n_frac == 0:
        return -1, False
    q, dropped = -n_frac, False
    if n_int + n_frac > MAX_DIGITS:  # rare: w may have wrapped; read again digit by digit
        w, q, dropped = _long_significand(buf, start, end)
    if _at(buf, i) == _e or _at(buf, i) == _E:
        i += 1
        negative_exponent = _at(buf, i) == _MINUS
        if _at(buf, i) == _PLUS or _at(buf, i) == _MINUS:
            i += 1
        i, e, n_exp = exponent_digits(buf, i, end)
        if n_exp == 0:
            return -1, False
        q += -e if negative_exponent else e
    i = _blanks(buf, i, delimiter)
    if _at(buf, i) == _CR:
        i += 1
        if _at(buf, i) != _LF:
            return -1, False
    elif _at(buf, i) != _LF and _at(buf, i) != delimiter:
        return -1, False
    if not dropped and w <= _EXACT_INT and -22 <= q <= 22:
        # Clinger's fast path: w and 10**|q| are exact doubles, so one IEEE operation rounds
        # their exact product or quotient correctly
        value = np.float64(w) * _POW10[q] if q >= 0 else np.float64(w) / _POW10[-q]
        out[c, row] = -value if negative else value
        return i, True
    b = eisel_lemire(w, q, negative, POW5_HI, POW5_LO)
    if b & _EXPONENT_MASK == _EXPONENT_MASK:  # inf: the true value is at least this
        return -1, False
    bits[c, row] = b
    # fast_float's test: w and w + 1 bound the truncated value; one double for both decides it
    return i, not dropped or b == eisel_lemire(w + np.uint64(1), q, negative, POW5_HI, POW5_LO)


@njit(cache=True, inline="always")
def _skip(buf, i, delimiter):
    """The position of the delimiter or LF that ends the unwanted cell at ``i``; -1 if the
    cell has a byte the general parser treats specially."""
    while _at(buf, i) != delimiter and _at(buf, i) != _LF:
        b = _at(buf, i)
        if b >= 128 or b == _QUOTE or b == _HASH or (b == _CR and _at(buf, i + 1) != _LF):
            return -1
        i += 1
    return i


@njit(cache=True, nogil=True)
def parse_rows(buf, delimiter, fields, want, out, slow, counts):
    """Parse the whole rows of ``buf`` (uint8, shape (nbytes,); rows of ``fields`` fields
    each ending in LF or CRLF, up to its last LF) into ``out`` (float64, shape (len(want),
    capacity)): out[c, r] = the number in field want[c] (0-based, distinct) of row r.
    counts[0] = rows parsed, counts[1] = bytes they take (0: no LF in ``buf``). A cell that is
    not exact (see ``_cell``) is left to Python: its (c, r, start, stop) byte range goes into
    the next row of ``slow`` (shape (cap, 4)) while there is room. Returns the number of such
    cells, or UNUSUAL if a row does not have ``fields`` fields, a wanted cell is not of the
    grammar, a byte is one the general parser treats specially or ``out`` is too small."""
    end = len(buf)
    while end > 0 and buf[end - 1] != _LF:
        end -= 1
    counts[0], counts[1] = 0, end
    rows = buf[:end]
    bits = out.view(np.uint64)
    slot = np.full(fields, -1, dtype=np.int64)
    for c in range(len(want)):
        slot[want[c]] = c
    i, row, n_slow = 0, 0, 0
    while i < end:
        if row >= out.shape[1]:
            return UNUSUAL
        f = 0
        while True:
            c = slot[f]
            if c >= 0:
                start = i
                i, exact = _cell(rows, i, delimiter, out, bits, c, row)
                if i < 0:
                    return UNUSUAL
                if not exact:
                    if n_slow < len(slow):
                        slow[n_slow, 0], slow[n_slow, 1] = c, row
                        slow[n_slow, 2], slow[n_slow, 3] = start, i
                    n_slow += 1
            else:
                i = _skip(rows, i, delimiter)
                if i < 0:
                    return UNUSUAL
            f += 1
            if _at(rows, i) == _LF:
                break
            if f == fields:  # a delimiter after the last field
                return UNUSUAL
            i += 1
        if f != fields:
            return UNUSUAL
        i += 1
        row += 1
    counts[0] = row
    return n_slow


@njit(cache=True, nogil=True)
def parse_block(buf, delimiter, fields, want, out, slow, counts):
    """``parse_rows``, and a fresh copy of the rows it parsed, shape (len(want), rows): made
    here, without the GIL (numpy's copies release and re-take it, each a wait of up to the
    switch interval while another thread holds it). Returns (its result, the copy)."""
    n = parse_rows(buf, delimiter, fields, want, out, slow, counts)
    return n, out[:, :counts[0]].copy()
