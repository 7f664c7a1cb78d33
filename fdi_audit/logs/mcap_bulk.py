"""The MCAP reader's one pass over a file: whole chunks at a time where it can, message by
message where it must, salvaging what a damaged file holds.

``collect_bulk(f, size, collector)`` walks the top-level records like ``mcap_scan.scan``
(the same summary lookup for channels the data lacks, the same damage lines, the same
counts), but decompresses each chunk once, finds its records in one C pass
(``_mcap.walk_records``) and, for every selected channel whose first message gave a layout
(``mcap_layout``), checks and extracts the selected numbers of all its messages in the chunk
at once. The collector's own ``message`` (the one-by-one path) still decodes:

- every chunk that holds the first message of a channel, or schema/channel records;
- the messages of a topic without a layout, on several channels, or not selected;
- a topic's messages in a chunk where one of them does not match the layout;
- the messages of a window of records with a log or publish time >= 2**63.

So the signals get the same numbers in the same order, and errors are raised at the same
message, as message by message. A chunk that is corrupt (it does not decompress, fails its
CRC, holds a malformed record or a payload over ``MAX_PAYLOAD``) is checked whole before any
of its records is used, and then handed to the salvage scan's ``salvaged`` from its bytes in
memory: each byte of the file is read once. Memory: one decompressed chunk (at most
``BULK_CHUNK``; larger ones are walked in blocks of ``BLOCK``, decompressed once to check
and once to use) and the record arrays of ``WINDOW`` records; the chunks count against the
same budget as the scan's (``ScanState.charge``)."""

from __future__ import annotations

import io
import itertools
import struct
import zlib

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Chunk

from fdi_audit.logs import _mcap as K
from fdi_audit.logs.fields import header_stamp, resolve
from fdi_audit.logs.mcap_layout import ITok, layout_of, place_of
from fdi_audit.logs.mcap_scan import (CORRUPT, MAX_PAYLOAD, Msg, Truncated, cut, decompress,
                                      inflate, records, route, salvaged, scan_end, small)

_BATCH = 1 << 16          #: top-level messages of an unchunked file walked at once
WINDOW = 1 << 16          #: records of a chunk walked at once
BULK_CHUNK = 16 * 2**20   #: largest chunk decompressed whole [bytes]; larger: in blocks of
BLOCK = 8 * 2**20         #: ... this many bytes (plus a record that runs past a block)
_HEAD = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_LOOKUP = (KeyError, IndexError, TypeError, ValueError, AttributeError)
_MAX_SEC = 9_000_000_000  #: |header.stamp.sec| above which sec * 1e9 + nsec may overflow int64


def collect_bulk(f, size: int, collector) -> dict:
    """Feed every message of MCAP file ``f`` (``size`` bytes, at offset 0) to ``collector``,
    noting damage in its warnings and state as ``mcap_scan.scan`` does. Returns {"bulk":
    messages extracted in bulk, "single": handed on one by one}."""
    stats = None
    for stats in walk_steps(f, size, collector):
        pass
    return stats


def walk_steps(f, size: int, collector):
    """``collect_bulk`` one batch of messages at a time: yields the running stats after each
    chunk (or batch of top-level messages), so the caller can take the values collected so
    far."""
    return _Walk(collector).steps(f, size)


class _Walk:
    def __init__(self, collector):
        self.c = collector
        self.first: dict[int, bytes] = {}   # first payload per channel id
        self.plans: dict[tuple, object] = {}
        self.stats = {"bulk": 0, "single": 0}
        self.out = np.empty((6, WINDOW), dtype=np.int64)  # walk_records' outputs, reused
        self.scratch = np.empty((6, WINDOW), dtype=np.int64)  # for checking a chunk first

    def steps(self, f, size: int):
        c, state = self.c, self.c.state
        state.summary_from(f)
        stream = records(f, size)
        k, pending = 0, []  # pending: top-level messages (record number, body, end byte)
        while not state.complete:
            try:
                op, body = next(stream)
            except StopIteration:
                break
            except (Truncated, *CORRUPT) as e:
                self.top_messages(pending)
                cut(e, state, size, c.warnings, c.source)
                yield self.stats
                return
            k += 1
            if op == Opcode.MESSAGE:
                pending.append((k, body, f.tell()))
                if len(pending) >= _BATCH:
                    self.top_messages(pending)
                    yield self.stats
                continue
            if pending:
                self.top_messages(pending)
                yield self.stats
            if op != Opcode.CHUNK or not self.chunk(body):
                self.salvage(op, body, k)
            state.good_bytes = f.tell()
            yield self.stats
        self.top_messages(pending)
        scan_end(state, size, c.warnings, c.source)
        yield self.stats

    def salvage(self, op: int, body: bytes, k: int) -> None:
        """Top-level record ``k`` as the salvage scan reads it, one record at a time."""
        c = self.c
        for ch, msg in salvaged(op, body, k, c.state, c.wants, c.source, c.warnings):
            self.single(ch, msg)

    def top_messages(self, pending: list) -> None:
        """The top-level messages ``pending`` (emptied): in one window if they are sound."""
        if not pending:
            return
        data = b"".join(_HEAD.pack(Opcode.MESSAGE, len(b)) + b for _, b, _ in pending)
        n, pos = K.walk_records(data, 0, True, self.out)
        if n == len(pending) and pos == len(data) and self.sound(data, n):
            self.window(data, n)
            self.c.state.good_bytes = pending[-1][2]
        else:
            for k, body, end in pending:
                self.salvage(Opcode.MESSAGE, body, k)
                self.c.state.good_bytes = end
        pending.clear()

    def chunk(self, body: bytes) -> bool:
        """Chunk record ``body`` in bulk; False (nothing used, nothing charged) if it is not
        sound: the salvage scan then reads it."""
        state = self.c.state
        try:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        except CORRUPT:
            return False
        state.charge(chunk, self.c.source)  # raises Bomb, as the scan does
        try:
            if chunk.uncompressed_size > BULK_CHUNK:
                if not self.sound_pieces(inflate(chunk), chunk.uncompressed_crc):
                    raise ValueError
                self.blocks(inflate(chunk))
                return True
            data = decompress(chunk)
            n, pos = K.walk_records(data, 0, True, self.out)
            if n == K.MALFORMED or not self.sound(data, n) or \
                    (pos < len(data) and not self.sound_pieces([data[pos:]], 0)):
                raise ValueError
        except CORRUPT:
            state.inflated -= chunk.uncompressed_size  # the scan charges it again
            return False
        if pos == len(data):
            self.window(data, n)  # the common case: the whole chunk in the first window
        else:
            self.walk(data, True)
        return True

    def sound(self, data: bytes, n: int, out=None) -> bool:
        """Whether the ``n`` records in ``out`` (default ``self.out``) are used as the scan
        would: schema/channel records that parse, payloads of at most ``MAX_PAYLOAD``."""
        op, _, _, _, start, end = (self.out if out is None else out)[:, :n]
        if n and int((end - start).max()) > MAX_PAYLOAD:
            return False
        try:
            for k in np.flatnonzero((op == K.OP_SCHEMA) | (op == K.OP_CHANNEL)).tolist():
                small(int(op[k]), data[int(start[k]):int(end[k])])
        except CORRUPT:
            return False
        return True

    def sound_pieces(self, pieces, crc: int) -> bool:
        """Whether the records bytes ``pieces`` walk to their end as ``sound`` records (and
        match ``crc`` if not 0); raises on pieces that do not decompress."""
        carry, got = b"", 0
        for p in itertools.chain(pieces, [None]):
            if p is not None:
                got = zlib.crc32(p, got)
            data, pos = carry + (p or b""), 0
            while pos < len(data):
                n, pos = K.walk_records(data, pos, p is None, self.scratch)
                if n == K.MALFORMED or not self.sound(data, n, self.scratch):
                    return False
                if n == 0:
                    break
            carry = data[pos:]
            if len(carry) > MAX_PAYLOAD + 31:
                return False
        return not crc or got == crc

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

    def walk(self, data: bytes, last: bool) -> int:
        """The records of ``data`` (``last``: the end of its chunk; checked ``sound``),
        ``WINDOW`` at a time; returns where the first record that runs past ``data``
        starts."""
        pos = 0
        while pos < len(data):
            n, pos = K.walk_records(data, pos, last, self.out)
            if n == 0:
                break  # a record runs past the block
            self.window(data, n)
        return pos

    def window(self, data: bytes, n: int) -> None:
        """The ``n`` records in ``self.out``: one by one up to the last schema/channel record
        and first message of a channel (all of them if a time is >= 2**63: the one-by-one
        path turns those into floats), the rest in bulk."""
        op, cid, log, pub, start, end = self.out[:, :n]
        log, pub = log.view(np.uint64), pub.view(np.uint64)
        if n and max(int(log.max()), int(pub.max())) >= 2**63:
            split = n
        else:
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
        state = self.c.state
        for i in _ids(cid):
            if i not in self.first and (len(other) or i in state.channels
                                        or i in state.spare_channels):  # (reads the summary)
                split = max(split, int(np.argmax(cid == i)) + 1)
        return split

    def record(self, data: bytes, op: int, start: int, end: int) -> None:
        """One record of a chunk, as the salvage scan hands it on."""
        if op in (K.OP_SCHEMA, K.OP_CHANNEL):
            route(small(op, data[start:end]), self.c.state)
        elif op == K.OP_MESSAGE:
            cid, seq, log_time, pub = _MSG.unpack_from(data, start - 22)
            r = Msg(cid, seq, log_time, pub, data[start:end])
            ch = route(r, self.c.state)  # None: on an undefined channel, dropped
            if ch is not None:
                self.single(ch, r)

    def single(self, ch, msg) -> None:
        if msg.data is not None:
            self.first.setdefault(ch.id, msg.data)
        self.stats["single"] += 1
        self.c.message(ch, msg)

    def bulk_topics(self, data, cid, log, pub, start, end):
        """Extract the messages (after ``split``) of the topics that can go in bulk and count
        them (and those of unselected topics) as the scan does; returns the channel ids left
        for one by one."""
        c, state = self.c, self.c.state
        by_topic: dict[str, list[int]] = {}
        count = np.bincount(cid[cid >= 0], minlength=1)
        ids = np.flatnonzero(count).tolist()
        for i in ids:
            ch = state.channel(i)  # a channel the data lacks: from the summary
            if ch is not None and ch.topic not in c.skip:
                by_topic.setdefault(ch.topic, []).append(i)
        slow: list[int] = []
        for topic, got_ids in by_topic.items():
            owners = [s for s in c.sigs if s.topic == topic]
            plan = self.plan(topic, got_ids[0], owners) \
                if len(got_ids) == 1 and owners and got_ids[0] in self.first else None
            sel = np.flatnonzero(cid == got_ids[0])
            got = None if plan is None else _extract(plan, data, start[sel], end[sel],
                                                    log[sel], pub[sel])
            if got is None:
                slow += got_ids
                continue
            times, values = got
            for sig, v in zip(owners, values):
                sig.extend(v, times)
            self.stats["bulk"] += len(times)
        for i in ids:
            if i not in slow:  # the slow ones are counted one by one
                if i in state.channels:
                    state.messages += int(count[i])
                else:
                    state.orphans += int(count[i])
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
