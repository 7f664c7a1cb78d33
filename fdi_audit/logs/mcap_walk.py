"""The one walk over an MCAP file's records: whole chunks at a time where a layout allows it,
message by message otherwise, salvaging what a damaged file holds.

``Walk(consumer, bulk)`` reads the top-level records front to back (``mcap_file.records``),
decompresses each chunk once (a chunk over ``BULK_CHUNK`` in blocks of ``BLOCK``) and finds
its records in one C pass (``_mcap.walk_records``), ``WINDOW`` records at a time. Each
record goes to ``consumer.message(channel, Msg)`` in file order, except, with ``bulk``, the
messages of a selected channel whose first message gave a layout (``mcap_layout``): their
numbers are checked and extracted for the whole window at once. One by one still go:

- the records up to the last schema/channel record of a window and the first message of a
  channel;
- the messages of a topic without a layout, on several channels, or not selected;
- a topic's messages in a window where one of them does not match the layout;
- the messages of a window with a log or publish time >= 2**63.

So the signals get the same numbers in the same order, and errors are raised at the same
message, as one by one (``bulk`` False, and ``scan``). Damage: a record that cannot be read
ends the walk (``mcap_file.cut``); a chunk that does not decompress, fails its CRC or holds
a malformed record is skipped from there on, after the records before it (a chunk with a
CRC, or up to ``PIECE`` bytes, is decompressed whole before any is used); each loss is one
warning line. A payload over ``MAX_PAYLOAD`` comes with ``data`` None, unread.
"""

from __future__ import annotations

import io
import struct

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Chunk, Schema

from fdi_audit.logs import _mcap as K
from fdi_audit.logs.fields import header_stamp, resolve
from fdi_audit.logs.mcap_file import (CORRUPT, MAX_PAYLOAD, PIECE, Msg, Truncated, check_claim,
                                      cut, decompress, inflate, records, scan_end, small,
                                      verified_pieces)
from fdi_audit.logs.mcap_layout import ITok, layout_of, place_of

_BATCH = 1 << 16          #: top-level messages of an unchunked file walked at once
WINDOW = 1 << 16          #: records of a chunk walked at once (in bulk; one by one: a 16th)
BULK_CHUNK = 16 * 2**20   #: largest chunk decompressed whole [bytes]; larger: in blocks of
BLOCK = 8 * 2**20         #: ... this many bytes (plus a record that runs past a block)
_HEAD = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_ROUTED = (K.OP_SCHEMA, K.OP_CHANNEL, K.OP_MESSAGE)
_LOOKUP = (KeyError, IndexError, TypeError, ValueError, AttributeError)
_MAX_SEC = 9_000_000_000  #: |header.stamp.sec| above which sec * 1e9 + nsec may overflow int64


def collect(f, size: int, collector, bulk: bool = True) -> dict:
    """Feed every message of MCAP file ``f`` (``size`` bytes, at offset 0) to ``collector``
    (``mcap_reader._Collector``), noting damage in its warnings and state. Returns {"bulk":
    messages extracted in bulk, "single": handed on one by one}."""
    stats = None
    for stats in walk_steps(f, size, collector, bulk):
        pass
    return stats


def walk_steps(f, size: int, collector, bulk: bool = True):
    """``collect`` one top-level record (a chunk, or a batch of top-level messages) at a
    time: yields the running stats after each, so the caller can take the values collected
    so far."""
    return (s for s in Walk(collector, bulk).events(f, size) if s is not None)


def scan(f, size: int, warnings: list[str], state, source: str):
    """Yield (channel, Msg) for every message of open MCAP file ``f`` in file order, one by
    one (at most a window of them held), noting damage in ``warnings`` and ``state``."""
    each = _Each(state, warnings, source)
    for _ in Walk(each, bulk=False).events(f, size):
        yield from each.got
        each.got.clear()


class _Each:
    """The consumer of ``scan``: keeps the messages of one window."""

    def __init__(self, state, warnings, source):
        self.state, self.warnings, self.source = state, warnings, source
        self.got: list = []

    def message(self, ch, msg) -> None:
        self.got.append((ch, msg))


class _Raised(Exception):
    """An error of the consumer (not of the file), carried past the salvage handlers."""


def route(record, state) -> object:
    """Register a Schema/Channel record in ``state``; for a Msg, its channel (None if the
    channel is unknown, then the message is dropped and counted in ``state.orphans``)."""
    if isinstance(record, Msg):
        ch = state.channel(record.channel_id)
        if ch is None:
            state.orphans += 1
        else:
            state.messages += 1
        return ch
    (state.schemas if isinstance(record, Schema) else state.channels)[record.id] = record
    return None


class Walk:
    def __init__(self, consumer, bulk: bool = True):
        self.c, self.bulk = consumer, bulk
        self.first: dict[int, bytes] = {}   # first payload per channel id
        self.plans: dict[tuple, object] = {}
        self.stats = {"bulk": 0, "single": 0}
        size = WINDOW if bulk else max(1, WINDOW // 16)  # scan holds a window of messages
        self.out = np.empty((6, size), dtype=np.int64)  # walk_records' outputs, reused
        self.routed = 0  # schema/channel/message records of the current chunk handed on

    def events(self, f, size: int):
        """The walk: yields None after each window, the stats after each top-level record."""
        try:
            yield from self._events(f, size)
        except _Raised as r:
            raise r.__cause__ from None

    def _events(self, f, size: int):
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
                yield from self.top_messages(pending)
                cut(e, state, size, c.warnings, c.source)
                yield self.stats
                return
            k += 1
            if op == Opcode.MESSAGE:
                pending.append((k, body, f.tell()))
                if len(pending) >= _BATCH:
                    yield from self.top_messages(pending)
                continue
            yield from self.top_messages(pending)
            if op == Opcode.CHUNK:
                yield from self.chunk(body, k)
            elif op == Opcode.FOOTER:
                state.complete = True
            else:
                self.lone(op, body, k)
            state.good_bytes = f.tell()
            yield self.stats
        yield from self.top_messages(pending)
        scan_end(state, size, c.warnings, c.source)
        yield self.stats

    def malformed(self, k: int, e: Exception) -> None:
        state = self.c.state
        state.lose(f"{self.c.source}: record {k} at byte {state.good_bytes} is malformed "
                   f"({type(e).__name__}); skipped", self.c.warnings)

    def lone(self, op: int, body: bytes, k: int) -> None:
        """Top-level record ``k`` (a schema, channel or message) one by one."""
        try:
            if op == Opcode.MESSAGE and len(body) < 22:
                raise ValueError("message record shorter than its header")
            got = self.parse(body, op, 22 if op == Opcode.MESSAGE else 0, len(body))
        except CORRUPT as e:
            return self.malformed(k, e)
        self.deliver(got)

    def top_messages(self, pending: list):
        """The top-level messages ``pending`` (emptied): in windows if they are sound."""
        if not pending:
            return
        data = b"".join(_HEAD.pack(Opcode.MESSAGE, len(b)) + b for _, b, _ in pending)
        n, pos, bad = K.walk_records(data, 0, True, self.out)
        if not bad and n == len(pending) and pos == len(data):
            yield from self.window(data, n)
            self.c.state.good_bytes = pending[-1][2]
        else:
            for k, body, end in pending:
                self.lone(Opcode.MESSAGE, body, k)
                self.c.state.good_bytes = end
        pending.clear()
        yield self.stats

    def chunk(self, body: bytes, k: int):
        """Chunk record ``k``: its records, or those before the damage and one warning."""
        state = self.c.state
        try:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        except CORRUPT as e:
            return self.malformed(k, e)
        state.charge(chunk, self.c.source)  # raises Bomb
        self.routed = 0
        try:
            yield from self.chunk_records(chunk)
        except CORRUPT as e:
            state.skipped_chunks += 1
            what = "skipped" if not self.routed else \
                f"the rest of it skipped after {self.routed} records"
            state.lose(f"{self.c.source}: chunk {k} (log time {chunk.message_start_time}.."
                       f"{chunk.message_end_time} ns) is corrupt ({type(e).__name__}: "
                       f"{str(e)[:60]}); {what}", self.c.warnings)

    def chunk_records(self, chunk: Chunk):
        n = check_claim(chunk)
        if n <= BULK_CHUNK:
            try:
                data = decompress(chunk)
            except CORRUPT:
                if chunk.uncompressed_crc or n <= PIECE:
                    raise
                data = None  # no CRC: the records that decompress before the damage count
            if data is not None:
                yield from self.walk(data, n, True)
                return
            pieces = inflate(chunk)
        else:
            pieces = verified_pieces(chunk)
        yield from self.blocks(pieces, n)

    def blocks(self, pieces, n: int):
        """The records of a chunk of ``n`` bytes decompressed in ``pieces``, a block at a time;
        a failing piece raises after the records of those before it."""
        carry, parts, have, at, skip, held, error = b"", [], 0, 0, 0, None, None
        it = iter(pieces)
        while True:
            try:
                p = next(it, None)
            except CORRUPT as e:
                p, error = None, e
            if p is not None:
                if skip:  # the rest of a record not read
                    p, skip = p[skip:], max(0, skip - len(p))
                    if not skip and held:
                        held = self.deliver(self.parse(held[0], K.OP_MESSAGE, 31, held[1]))
                parts.append(p)
                have += len(p)
                if have < BLOCK:
                    continue
            data = carry + b"".join(parts)
            parts, have = [], 0
            pos = yield from self.walk(data, n - at, p is None and error is None)
            head = _fits(data, pos, n - at - pos)
            if p is None:
                if error is not None:
                    raise error
                return
            carry, at = data[pos:], at + pos
            if head and (head[0] not in _ROUTED or head[0] == K.OP_MESSAGE) \
                    and head[1] > MAX_PAYLOAD + 22 and len(carry) >= 31:  # not read
                if head[0] == K.OP_MESSAGE:  # handed on once passed
                    held = (carry[:31], 9 + head[1])
                skip = 9 + head[1] - len(carry)
                at, carry = at + 9 + head[1], b""

    def walk(self, data: bytes, left: int, last: bool):
        """The records of ``data`` (``left`` bytes of the chunk from its start; ``last``: it
        ends the chunk), ``WINDOW`` at a time; raises at a malformed one; returns where the
        first record that runs past ``data`` starts."""
        pos = 0
        while pos < len(data):
            n, pos, bad = K.walk_records(data, pos, last, self.out)
            yield from self.window(data, n)
            if bad:
                raise ValueError(_malformed(data, pos, left - pos))
            if n == 0:
                break  # a record runs past the block
        return pos

    def window(self, data: bytes, n: int):
        """The ``n`` records in ``self.out``: one by one up to the last schema/channel record
        and first message of a channel (all of them if a time is >= 2**63: the one-by-one
        path turns those into floats), the rest in bulk."""
        op, cid, log, pub, start, end = self.out[:, :n]
        log, pub = log.view(np.uint64), pub.view(np.uint64)
        if not self.bulk or (n and max(int(log.max()), int(pub.max())) >= 2**63):
            split = n
        else:
            split = self.split(op, cid)
        for k in range(split):
            o = int(op[k])
            if o in _ROUTED:
                self.deliver(self.parse(data, o, int(start[k]), int(end[k])))
        if split < n:
            cid, start, end = cid[split:], start[split:], end[split:]  # cid -1: not a message
            slow = self.bulk_topics(data, cid, log[split:].view(np.int64),
                                    pub[split:].view(np.int64), start, end)
            one = np.flatnonzero(np.isin(cid, slow)).tolist() if slow else []
            self.routed += int(np.count_nonzero(cid >= 0)) - len(one)
            for k in one:
                self.deliver(self.parse(data, K.OP_MESSAGE, int(start[k]), int(end[k])))
        yield None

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

    def parse(self, data: bytes, op: int, start: int, end: int):
        """(channel, Msg) of a message record whose payload is ``data[start:end]`` (channel
        None: on an undefined channel, dropped), or (None, None) for a schema/channel record,
        routed into the state."""
        if op == K.OP_MESSAGE:
            cid, seq, log_time, pub = _MSG.unpack_from(data, start - 22)
            r = Msg(cid, seq, log_time, pub, data[start:end] if end - start <= MAX_PAYLOAD
                    else None)
        else:
            r = small(op, data[start:end])
        self.routed += 1
        return route(r, self.c.state), r

    def deliver(self, got) -> None:
        ch, msg = got
        if ch is None:
            return
        if msg.data is not None and self.bulk:
            self.first.setdefault(ch.id, msg.data)
        self.stats["single"] += 1
        try:
            self.c.message(ch, msg)
        except CORRUPT as e:
            raise _Raised from e

    def bulk_topics(self, data, cid, log, pub, start, end):
        """Extract the messages (after ``split``) of the topics that can go in bulk and count
        them (and those of unselected topics) as one by one does; returns the channel ids
        left for one by one."""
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
            schema = c.state.schema_of(ch)
            self.plans[key] = _plan(layout_of(ch, schema, self.first[cid], c.decoders), owners,
                                    c.mode, c.tsel, ok)
        return self.plans[key]


def _fits(data: bytes, pos: int, left: int):
    """(opcode, length) of the record at ``pos`` of chunk bytes ``data`` that runs past
    them (``left`` bytes of the chunk from ``pos`` on), None if its header does not fit in
    ``data``; raises if it overruns the chunk."""
    if len(data) - pos < 9:
        return None
    op, length = _HEAD.unpack_from(data, pos)
    if length > left - 9:
        raise ValueError(f"record of {length} bytes overruns its chunk")
    return op, length


def _malformed(data: bytes, pos: int, left: int) -> str:
    """Why the record at ``pos`` of chunk bytes ``data`` is malformed (``left`` bytes of the
    chunk from ``pos`` on)."""
    if left < 9:
        return "chunk ends inside a record header"
    length = _HEAD.unpack_from(data, pos)[1]
    if length > left - 9:
        return f"record of {length} bytes overruns its chunk"
    return "message record shorter than its header"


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
    """(times, [float64 values per owner]) of one channel's messages in a window, or None if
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
