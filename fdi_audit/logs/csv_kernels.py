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
from numba import njit

from fdi_audit.logs.mcap_decimal import (MAX_DIGITS, POW5_HI, POW5_LO, eisel_lemire,
                                         exponent_digits, significant_digits)

UNUSUAL = -1
_TAB, _LF, _CR, _SPACE, _QUOTE, _HASH = 9, 10, 13, 32, 34, 35
_PLUS, _MINUS, _DOT, _E, _e = 43, 45, 46, 69, 101
_EXPONENT_MASK = np.uint64(0x7FF) << np.uint64(52)
_EXACT_INT = np.uint64(1 << 53)  #: integers up to this are exact doubles
_POW10 = np.array([10.0 ** k for k in range(23)])  #: exact doubles 10**0 .. 10**22


@njit(cache=True, inline="always")
def _blanks(buf, i, delimiter):
    """The first position from ``i`` that is not a space (or a tab, if tabs do not delimit)."""
    while buf[i] == _SPACE or (buf[i] == _TAB and delimiter != _TAB):
        i += 1
    return i


@njit(cache=True, inline="always")
def _digits(buf, i, w):
    """The digits from ``i`` appended to ``w`` (uint64, wraps beyond 19 digits): (stop, w)."""
    while 48 <= buf[i] <= 57:
        w = w * np.uint64(10) + np.uint64(buf[i] - 48)
        i += 1
    return i, w


@njit(cache=True, inline="always")
def _long_significand(buf, i, end):
    """The significand at ``i`` (after the sign) of more than MAX_DIGITS digits:
    (w, decimal exponent of its last digit in w, dropped non-zero digits)."""
    i, w, digits, dropped, _ = significant_digits(buf, i, end, np.uint64(0), 0, False)
    q = max(digits - MAX_DIGITS, 0)  # integer digits beyond the significand's scale it up
    if buf[i] == _DOT:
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
    negative = buf[i] == _MINUS
    if buf[i] == _PLUS or buf[i] == _MINUS:
        i += 1
    start = i
    i, w = _digits(buf, i, np.uint64(0))
    n_int, n_frac = i - start, 0
    if buf[i] == _DOT:
        i, w = _digits(buf, i + 1, w)
        n_frac = i - start - n_int - 1
    if n_int + n_frac == 0:
        return -1, False
    q, dropped = -n_frac, False
    if n_int + n_frac > MAX_DIGITS:  # rare: w may have wrapped; read again digit by digit
        w, q, dropped = _long_significand(buf, start, end)
    if buf[i] == _e or buf[i] == _E:
        i += 1
        negative_exponent = buf[i] == _MINUS
        if buf[i] == _PLUS or buf[i] == _MINUS:
            i += 1
        i, e, n_exp = exponent_digits(buf, i, end)
        if n_exp == 0:
            return -1, False
        q += -e if negative_exponent else e
    i = _blanks(buf, i, delimiter)
    if buf[i] == _CR:
        i += 1
        if buf[i] != _LF:
            return -1, False
    elif buf[i] != _LF and buf[i] != delimiter:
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
    while buf[i] != delimiter and buf[i] != _LF:
        b = buf[i]
        if b >= 128 or b == _QUOTE or b == _HASH or (b == _CR and buf[i + 1] != _LF):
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
            if rows[i] == _LF:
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
