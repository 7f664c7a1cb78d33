"""numba kernel of the CSV fast path (imported lazily by ``csv_fast``): the wanted numeric
cells of a block of whole rows, parsed without the GIL into float64 columns that are bit for
bit Python's ``float(cell)``.

A wanted cell is: spaces or tabs (tabs only if the delimiter is not a tab), an optional sign,
digits with an optional '.' and fraction (at least one digit in all), an optional exponent
e/E [sign] digits, spaces or tabs. Anything else (empty, nan, inf, '_', hex, ...) is not
this kernel's to decide."""

from __future__ import annotations

import numpy as np
from numba import njit

from fdi_audit.logs.mcap_decimal import (MAX_DIGITS, POW5_HI, POW5_LO, eisel_lemire,
                                         exponent_digits, significant_digits)

UNUSUAL = -1
_TAB, _LF, _CR, _SPACE, _PLUS, _MINUS, _DOT, _E, _e = 9, 10, 13, 32, 43, 45, 46, 69, 101
_EXPONENT_MASK = np.uint64(0x7FF) << np.uint64(52)


@njit(cache=True, inline="always")
def _blanks(buf, i, end, delimiter):
    """The first position from ``i`` that is not a space (or a tab, if tabs do not delimit)."""
    while i < end and (buf[i] == _SPACE or (buf[i] == _TAB and delimiter != _TAB)):
        i += 1
    return i


@njit(cache=True, inline="always")
def _cell(buf, i, end, delimiter):
    """The number cell at ``i``: (stop, float64 bits, exact). ``stop``: the position of the
    delimiter or LF after it (of the LF of a CRLF), -1 if the cell is not of the grammar or
    overflows. Not exact: more than MAX_DIGITS significant digits whose first MAX_DIGITS do
    not decide the double (the bits are then meaningless)."""
    i = _blanks(buf, i, end, delimiter)
    negative = i < end and buf[i] == _MINUS
    if i < end and (buf[i] == _PLUS or buf[i] == _MINUS):
        i += 1
    i, w, digits, dropped, n_int = significant_digits(buf, i, end, np.uint64(0), 0, False)
    q = max(digits - MAX_DIGITS, 0)  # integer digits beyond the significand's scale it up
    n_frac = 0
    if i < end and buf[i] == _DOT:
        beyond = max(digits - MAX_DIGITS, 0)
        i, w, digits, dropped, n_frac = significant_digits(buf, i + 1, end, w, digits, dropped)
        q -= n_frac - (max(digits - MAX_DIGITS, 0) - beyond)  # fraction digits in w
    if n_int + n_frac == 0:
        return -1, np.uint64(0), False
    if i < end and (buf[i] == _e or buf[i] == _E):
        i += 1
        negative_exponent = i < end and buf[i] == _MINUS
        if i < end and (buf[i] == _PLUS or buf[i] == _MINUS):
            i += 1
        i, e, n_exp = exponent_digits(buf, i, end)
        if n_exp == 0:
            return -1, np.uint64(0), False
        q += -e if negative_exponent else e
    i = _blanks(buf, i, end, delimiter)
    if i < end and buf[i] == _CR:
        i += 1
        if i >= end or buf[i] != _LF:
            return -1, np.uint64(0), False
    elif i >= end or (buf[i] != _LF and buf[i] != delimiter):
        return -1, np.uint64(0), False
    bits = eisel_lemire(w, q, negative, POW5_HI, POW5_LO)
    if bits & _EXPONENT_MASK == _EXPONENT_MASK:  # inf: the true value is at least this
        return -1, bits, False
    # fast_float's test: w and w + 1 bound the truncated value; one double for both decides it
    exact = not dropped or bits == eisel_lemire(w + np.uint64(1), q, negative, POW5_HI, POW5_LO)
    return i, bits, exact


@njit(cache=True, nogil=True)
def parse_rows(buf, delimiter, fields, want, out, slow):
    """Parse ``buf`` (uint8, shape (nbytes,), whole rows of ``fields`` fields each ending in
    LF or CRLF) into ``out`` (uint64 bits of float64, shape (len(want), >= rows)): out[c, r] =
    the number in field want[c] (0-based, distinct) of row r. A cell that is not exact (see
    ``_cell``) is left to Python: its (c, r, start, stop) byte range goes into the next row of
    ``slow`` (shape (cap, 4)) while there is room. Returns the number of such cells, or
    UNUSUAL if a row does not have ``fields`` fields or a wanted cell is not of the grammar."""
    slot = np.full(fields, -1, dtype=np.int64)
    for c in range(len(want)):
        slot[want[c]] = c
    end, i, row, n_slow = len(buf), 0, 0, 0
    while i < end:
        f = 0
        while True:
            c = slot[f]
            if c >= 0:
                start = i
                i, bits, exact = _cell(buf, i, end, delimiter)
                if i < 0:
                    return UNUSUAL
                out[c, row] = bits
                if not exact:
                    if n_slow < len(slow):
                        slow[n_slow, 0], slow[n_slow, 1] = c, row
                        slow[n_slow, 2], slow[n_slow, 3] = start, i
                    n_slow += 1
            else:
                while i < end and buf[i] != delimiter and buf[i] != _LF:
                    i += 1
                if i >= end:
                    return UNUSUAL
            f += 1
            if buf[i] == _LF:
                break
            if f == fields:  # a delimiter after the last field
                return UNUSUAL
            i += 1
        if f != fields:
            return UNUSUAL
        i += 1
        row += 1
    return n_slow
