"""numba kernels of the bulk MCAP path (imported lazily by ``mcap_bulk``): the record walk of
a decompressed chunk, the fixed-layout check of CDR payloads, and the JSON template match
that finds the number tokens of flat-or-nested JSON messages of one shape.

Buffers are uint8 arrays (shape (nbytes,)); message payloads are [start, end) byte ranges."""

from __future__ import annotations

import numpy as np
from numba import njit

from fdi_audit.logs.mcap_decimal import (MAX_DIGITS, POW5_HI, POW5_LO, eisel_lemire,
                                         exponent_digits, significant_digits)

OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x03, 0x04, 0x05
MALFORMED = -1
#: kind of a JSON number token
INT, FLOAT, UNSUPPORTED = 0, 1, 2
_MAX_INT_DIGITS, _MAX_EXP_DIGITS = 18, 4


@njit(cache=True, inline="always")
def _u64(buf, p, n):
    v = np.uint64(0)
    for k in range(n):
        v |= np.uint64(buf[p + k]) << np.uint64(8 * k)
    return v


@njit(cache=True, nogil=True)
def walk_records(buf, pos, last, op, cid, log_time, pub_time, start, end):
    """Fill the records of chunk bytes ``buf`` from byte ``pos`` on into the output arrays
    (each (m,): at most m records): opcode and body [start, end); for messages also the
    channel id, log_time and publish_time, with the payload as [start, end). Returns (record
    count, byte where the next record starts). A record that does not end inside ``buf``:
    MALFORMED if ``buf`` is the ``last`` part of the chunk, else the walk stops before it;
    MALFORMED too for a message shorter than its header."""
    n, k, m = len(buf), 0, len(op)
    while pos < n and k < m:
        at = pos
        if n - pos < 9:
            return (MALFORMED if last else k), at
        op[k] = buf[pos]
        length = _u64(buf, pos + 1, 8)
        pos += 9
        if length > np.uint64(n - pos):
            return (MALFORMED if last else k), at
        stop = pos + np.int64(length)
        start[k], end[k], cid[k], log_time[k], pub_time[k] = pos, stop, -1, 0, 0
        if op[k] == OP_MESSAGE:
            if stop - pos < 22:
                return MALFORMED, at
            cid[k] = np.int64(_u64(buf, pos, 2))
            log_time[k] = _u64(buf, pos + 6, 8)
            pub_time[k] = _u64(buf, pos + 14, 8)
            start[k] = pos + 22
        k += 1
        pos = stop
    return k, pos


@njit(cache=True, nogil=True)
def first_mismatch(buf, start, end, size, positions, expected):
    """Index of the first payload whose length is not ``size`` or whose bytes at
    ``positions`` (offsets into the payload) differ from ``expected``; -1 if none."""
    for i in range(len(start)):
        s = start[i]
        if end[i] - s != size:
            return i
        for j in range(len(positions)):
            if buf[s + positions[j]] != expected[j]:
                return i
    return -1


@njit(cache=True, nogil=True)
def gather(buf, start, offset, width):
    """Bytes [offset, offset + width) of every payload, shape (n, width)."""
    out = np.empty((len(start), width), dtype=np.uint8)
    for i in range(len(start)):
        s = start[i] + offset
        for j in range(width):
            out[i, j] = buf[s + j]
    return out


@njit(cache=True, nogil=True)
def _number(buf, p, end):
    """JSON number token at ``p`` (the regex of the json module, longest match):
    (stop, kind, int value, float bits); stop = -1 if no number starts at ``p``."""
    neg = buf[p] == 45  # '-'
    i = p + 1 if neg else p
    if i >= end or not (48 <= buf[i] <= 57):
        return -1, UNSUPPORTED, 0, np.uint64(0)
    w, digits, frac, exp, kind = np.uint64(0), 0, 0, 0, INT
    if buf[i] == 48:
        i += 1
    else:
        i, w, digits, _, _ = significant_digits(buf, i, end, w, digits, False)
    if i + 1 < end and buf[i] == 46 and 48 <= buf[i + 1] <= 57:  # '.' digit
        kind = FLOAT
        i, w, digits, _, frac = significant_digits(buf, i + 1, end, w, digits, False)
    if i < end and (buf[i] == 101 or buf[i] == 69):  # 'e' 'E'
        j = i + 1
        eneg = j < end and buf[j] == 45
        if j < end and (buf[j] == 43 or buf[j] == 45):
            j += 1
        if j < end and 48 <= buf[j] <= 57:
            kind = FLOAT
            j, exp, ed = exponent_digits(buf, j, end)
            if ed > _MAX_EXP_DIGITS:
                digits = MAX_DIGITS + 1
            if eneg:
                exp = -exp
            i = j
    if kind == INT:
        if digits > _MAX_INT_DIGITS:
            return i, UNSUPPORTED, 0, np.uint64(0)
        v = np.int64(w)
        return i, INT, -v if neg else v, np.uint64(0)
    if digits > MAX_DIGITS:
        return i, UNSUPPORTED, 0, np.uint64(0)
    return i, FLOAT, 0, eisel_lemire(w, np.int64(exp - frac), neg, POW5_HI, POW5_LO)


@njit(cache=True, inline="always")
def _string_state(c, in_str, esc):
    """(inside a string, after a backslash) once byte ``c`` (not part of a number) is read."""
    if not in_str:
        return c == 34, False
    if esc:
        return True, False
    return c != 34, c == 92


@njit(cache=True, nogil=True)
def json_template(buf, start, end, template, slots):
    """Split one JSON message into its bytes outside number tokens (``template``) and the
    template position of each number token (``slots``); both outputs (>= end - start,).
    Returns (template length, number of tokens), or (-1, -1) if a token is not a plain
    number (e.g. -Infinity)."""
    j, k, in_str, esc = 0, 0, False, False
    i = start
    while i < end:
        c = buf[i]
        if not in_str and (c == 45 or 48 <= c <= 57):
            stop, kind, _, _ = _number(buf, i, end)
            if stop < 0:
                return -1, -1
            slots[k] = j
            k += 1
            i = stop
            continue
        in_str, esc = _string_state(c, in_str, esc)
        template[j] = c
        j += 1
        i += 1
    return j, k


@njit(cache=True, nogil=True)
def json_match(buf, start, end, template, slots, want, ival, fbits, kind):
    """For every message [start[i], end[i]): check it has the ``template`` with number tokens
    at ``slots``, and write token ``want[c]`` into column c of ``ival`` / ``fbits`` /
    ``kind`` (each (n, len(want))). Returns the index of the first message that does not
    match or has an UNSUPPORTED token, -1 if all do."""
    nt, ns = len(template), len(slots)
    col = np.full(ns, -1, dtype=np.int64)
    for c in range(len(want)):
        col[want[c]] = c
    for m in range(len(start)):
        i, e, j, k, in_str, esc = start[m], end[m], 0, 0, False, False
        while i < e:
            c = buf[i]
            if not in_str and (c == 45 or 48 <= c <= 57):
                if k >= ns or slots[k] != j:
                    return m
                stop, kd, iv, fb = _number(buf, i, e)
                if stop < 0 or kd == UNSUPPORTED:  # json.loads may refuse a huge int
                    return m
                if col[k] >= 0:
                    ival[m, col[k]] = iv
                    fbits[m, col[k]] = fb
                    kind[m, col[k]] = kd
                k += 1
                i = stop
                continue
            if j >= nt or c != template[j]:
                return m
            in_str, esc = _string_state(c, in_str, esc)
            j += 1
            i += 1
        if j != nt or k != ns:
            return m
    return -1
