"""The bulk path of the MCAP reader: whole chunks at a time instead of message by message.

``collect_bulk(f, size, collector)`` walks the file forward like ``mcap_scan.scan``, but
decompresses each chunk once, finds its message records in one C pass
(``_mcap.walk_records``) and, for every selected channel whose first message gave a
layout (``mcap_layout``), checks and extracts the selected numbers of all its messages in
the chunk at once. The collector's own ``message`` (the one-by-one path) still decodes:

- every chunk that holds the first message of a channel, or schema/channel records;
- the messages of a topic without a layout, on several channels, or not selected;
- a topic's messages in a chunk where one of them does not match the layout.

So the signals get the same numbers in the same order, and errors are raised at the same
message, as message by message. A damaged or unusual file (truncated, a corrupt chunk, no
footer, log times >= 2**63, a message on an undefined channel or over ``MAX_PAYLOAD``, a
chunk over ``BULK_CHUNK``) returns None: the caller reads it again with the salvage scan.
Memory: one decompressed chunk (at most ``BULK_CHUNK``) and the record arrays of ``WINDOW``
records; the chunks count against the same budget as the scan's (``ScanState.charge``)."""

from __future__ import annotations

import io
import itertools
import struct

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Chunk

from fdi_audit.logs import _mcap as K
from fdi_audit.logs.fields import resolve
from fdi_audit.logs.mcap_layout import ITok, layout_of, place_of
from fdi_audit.logs.mcap_reader import header_stamp
from fdi_audit.logs.mcap_scan import (CORRUPT, MAX_PAYLOAD, Truncated, decompress, message,
                                      records, route, small, verified_pieces)

_BATCH = 1 << 16          #: top-level messages of an unchunked file walked at once
WINDOW = 1 << 16          #: records of a chunk walked at once
BULK_CHUNK = 16 * 2**20   #: largest chunk decompressed whole [bytes]; larger: in blocks of
BLOCK = 8 * 2**20         #: ... this many bytes (plus a record that runs past a block)
_HEAD = struct.Struct("<BQ")
_LOOKUP = (KeyError, IndexError, TypeError, ValueError, AttributeError)
_MAX_SEC = 9_000_000_000  #: |header.stamp.sec| above which sec * 1e9 + nsec may overflow int64


class _Unusual(Exception):
    """The file needs the salvage scan."""


#: what ``walk_steps`` raises for a file that needs the salvage scan
FAILURES = (Truncated, _Unusual, *CORRUPT)


def collect_bulk(f, size: int, collector) -> dict | None:
    """Feed every message of MCAP file ``f`` (``size`` bytes, at offset 0) to ``collector``.
    Returns {"bulk": messages extracted in bulk, "single": decoded one by one}, or None if
    the file needs the salvage scan (``collector`` is then half filled: discard it)."""
    try:
        stats = None
        for stats in walk_steps(f, size, collector):
            pass
    except FAILURES:
        return None
    return stats if collector.state.complete else None


def walk_steps(f, size: int, collector):
    """``collect_bulk`` one batch of messages at a time: yields the running stats after each
    chunk (or batch of top-level messages), so the caller can take the values collected so
    far; raises one of ``FAILURES`` where ``collect_bulk`` returns None, and ends with
    ``collector.state.complete`` False if the file has no footer."""
    return _Walk(collector).steps(f, size)


class _Walk:
    def __init__(self, collector):
        self.c = collector
        self.first: dict[int, bytes] = {}   # first payload per channel id
        self.plans: dict[tuple, object] = {}
        self.stats = {"bulk": 0, "single": 0}
        self.out = np.empty((6, WINDOW), dtype=np.int64)  # walk_records' outputs, reused

    def steps(self, f, size: int):
        pending: list[bytes] = []
        for op, body in records(f, size):
            if op == Opcode.MESSAGE:
                pending.append(_HEAD.pack(op, len(body)) + body)
                if len(pending) >= _BATCH:
                    self.chunk(b"".join(pending))
                    pending.clear()
                    yield self.stats
                continue
            if pending:
                self.chunk(b"".join(pending))
                pending.clear()
                yield self.stats
            if op == Opcode.CHUNK:
                chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
                self.c.state.charge(chunk, self.c.source)
                if chunk.uncompressed_size > BULK_CHUNK:
                    self.blocks(verified_pieces(chunk))
                else:
                    self.chunk(decompress(chunk))
                yield self.stats
            elif op == Opcode.FOOTER:
                self.c.state.complete = True
                yield self.stats
                return
            else:
                route(small(op, body), self.c.state)

    def chunk(self, data: bytes) -> None:
        """All records of decompressed chunk ``data``."""
        self.walk(data, True)

    def blocks(self, pieces) -> None:
        """All records of a large chunk, decompressed in ``pieces``, a block at a time."""
        carry, parts, have = b"", [], 0
        for p in itertools.chain(pieces, [None]):  # None: the end
            if p is not None:
                parts.append(p)
                have += len(p)
                if have < BLOCK:
                    continue
            data = carry + b"".join(parts)
            carry = data[self.walk(data, p is None):]
            parts, have = [], 0
            if len(carry) > MAX_PAYLOAD + 31:
                raise _Unusual  # the scan does not read such payloads

    def walk(self, data: bytes, last: bool) -> int:
        """The records of ``data`` (``last``: the end of its chunk), ``WINDOW`` at a time;
        returns where the first record that runs past ``data`` starts."""
        pos = 0
        while pos < len(data):
            n, pos = K.walk_records(data, pos, last, self.out)
            if n == K.MALFORMED:
                raise _Unusual
            if n == 0:
                break  # a record runs past the block
            self.window(data, n)
        return pos

    def window(self, data: bytes, n: int) -> None:
        """The ``n`` records in ``self.out``: one by one up to the last schema/channel record
        and first message of a channel, the rest in bulk."""
        op, cid, log, pub, start, end = self.out[:, :n]
        log, pub = log.view(np.uint64), pub.view(np.uint64)
        if n and max(int(log.max()), int(pub.max())) >= 2**63:
            raise _Unusual  # the one-by-one path turns such times into floats
        split = self.split(op, cid)
        for k in range(split):
            self.record(data, int(op[k]), int(start[k]), int(end[k]))
        cid, start, end = cid[split:], start[split:], end[split:]  # cid -1: not a message
        slow = self.bulk_topics(data, cid, log[split:].view(np.int64),
                                pub[split:].view(np.int64), start, end)
        if slow:
            for k in np.flatnonzero(np.isin(cid, slow)).tolist():
                self.record(data, K.OP_MESSAGE, int(start[k]), int(end[k]))

    def split(self, op, cid) -> int:
        """Number of leading records to go one by one: through the last schema/channel record
        and the first message of every channel seen for the first time."""
        other = np.flatnonzero((op == K.OP_SCHEMA) | (op == K.OP_CHANNEL))
        split = int(other[-1]) + 1 if len(other) else 0
        known = self.c.state.channels
        for i in _ids(cid):
            if i not in self.first and (len(other) or i in known):
                split = max(split, int(np.argmax(cid == i)) + 1)
        return split

    def record(self, data: bytes, op: int, start: int, end: int) -> None:
        """One record of a chunk, as the salvage scan handles it."""
        if op in (K.OP_SCHEMA, K.OP_CHANNEL):
            route(small(op, data[start:end]), self.c.state)
        elif op == K.OP_MESSAGE:
            r = message(data, start - 22, end)
            ch = route(r, self.c.state)
            if ch is None:
                raise _Unusual  # an undefined channel: the scan looks in the summary
            if end - start > MAX_PAYLOAD and ch.topic not in self.c.skip:
                raise _Unusual  # the scan does not read such payloads
            self.single(ch, r)

    def single(self, ch, msg) -> None:
        self.first.setdefault(ch.id, msg.data)
        self.stats["single"] += 1
        self.c.message(ch, msg)

    def bulk_topics(self, buf, cid, log, pub, start, end):
        """Extract the messages (after ``split``) of the topics that can go in bulk; returns
        the channel ids left for one by one."""
        c, channels = self.c, self.c.state.channels
        by_topic: dict[str, list[int]] = {}
        for i in _ids(cid):
            ch = channels.get(i)
            if ch is None:
                raise _Unusual  # an undefined channel: the scan looks in the summary
            if ch.topic not in c.skip:
                by_topic.setdefault(ch.topic, []).append(i)
        slow: list[int] = []
        for topic, ids in by_topic.items():
            owners = [s for s in c.sigs if s.topic == topic]
            plan = self.plan(topic, ids[0], owners) if len(ids) == 1 and owners else None
            sel = np.flatnonzero(cid == ids[0])
            got = None if plan is None else _extract(plan, buf, start[sel], end[sel],
                                                    log[sel], pub[sel])
            if got is None:
                slow += ids
                continue
            times, values = got
            for sig, v in zip(owners, values):
                sig.extend(v, times)
            self.stats["bulk"] += len(times)
        return slow

    def plan(self, topic: str, cid: int, owners):
        """(layout, value places, time source) of channel ``cid``, or None."""
        c = self.c
        ok = c.tfield_ok.get(topic)
        key = (cid, tuple(s.flag for s in owners), ok)
        if key not in self.plans:
            ch = c.state.channels[cid]
            self.plans[key] = _plan(layout_of(ch, c.state.schema_of(ch),
                                              self.first[cid]), owners, c.mode, c.tsel, ok)
        return self.plans[key]


def _ids(cid: np.ndarray) -> list[int]:
    """The channel ids (uint16, -1 for other records) present in ``cid``."""
    return np.flatnonzero(np.bincount(cid[cid >= 0], minlength=1)).tolist()


def _plan(got, owners, mode, tsel, ok):
    if got is None:
        return None
    layout, tapped = got
    places = [place_of(_resolve(tapped, s.sel.steps)) for s in owners]
    if mode == "log_time" or (mode in ("header", "field") and not ok):
        when = ("log_time",)
    elif mode == "publish_time":
        when = ("publish_time",)
    elif mode == "header":
        try:
            stamp = header_stamp(tapped)
        except _LOOKUP:
            return None
        if not all(isinstance(s, ITok) for s in stamp):
            return None  # int(float) seconds: one by one
        when = ("header", *map(place_of, stamp))
    else:
        when = ("field", place_of(_resolve(tapped, tsel.steps)))
    times = list(when[1:])
    if None in places or None in times or any(_unsigned64(p) for p in times):
        return None
    return layout, places, when


def _unsigned64(place) -> bool:
    """A uint64 time: the one-by-one path turns those above 2**63 into floats."""
    return isinstance(place, tuple) and place[1].kind == "u" and place[1].itemsize == 8


def _resolve(msg, steps):
    try:
        return resolve(msg, steps)
    except _LOOKUP:
        return None


def _extract(plan, buf, start, end, log, pub):
    """(times, [float64 values per owner]) of one channel's messages in a chunk, or None if
    one of them does not fit the plan."""
    layout, places, when = plan
    got = layout.extract(buf, start, end, places + list(when[1:]))
    if got is None:
        return None
    values = [v.astype(np.float64) for v in got[:len(places)]]
    extra = got[len(places):]
    if when[0] == "log_time":
        return log, values
    if when[0] == "publish_time":
        return pub, values
    if when[0] == "field":
        t = extra[0]
        return (t.astype(np.int64) if t.dtype.kind in "iu" else t.astype(np.float64)), values
    sec, nsec = extra
    if sec.dtype.kind not in "iu" or nsec.dtype.kind not in "iu":
        return None
    sec, nsec = sec.astype(np.int64), nsec.astype(np.int64)
    if len(sec) and (np.abs(sec).max() > _MAX_SEC or np.abs(nsec).max() > _MAX_SEC):
        return None
    return sec * 1_000_000_000 + nsec, values
