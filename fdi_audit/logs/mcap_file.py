"""An MCAP file below its records: the top-level records read front to back (``records``),
chunks decompressed within bounds, the summary section, the file's sha256 from the bytes
read (``HashedFile``), and what a walk saw and lost (``ScanState``, the damage lines). The
walk itself (``mcap_walk``) never seeks backwards through the data, so a truncated file yields
every message before the cut; a channel or schema whose record was lost with a skipped chunk
is taken from the summary section, if the file has an intact one.

Bounds (decompression bombs): a chunk is decompressed ``PIECE`` bytes at a time; a payload
is at most ``MAX_PAYLOAD`` bytes (a longer one is not read). No record is longer than the
file, no chunk decompresses to more than ``MAX_CHUNK`` bytes, or
(above 16 MiB) to ``MAX_RATIO`` times its compressed size, or to more than its declared
size; and all chunks together may declare at most ``ScanState.budget`` bytes
(``BUDGET_RATIO`` times the file size, at least ``BUDGET_FLOOR``), else ``Bomb`` is raised
before the chunk that would exceed it is decompressed.
"""

from __future__ import annotations

import hashlib
import io
import os
import struct
import zlib
from dataclasses import dataclass, field
from typing import Iterator

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Schema

from fdi_audit.errors import LogReadError

MAX_CHUNK = 256 * 2**20
MAX_RATIO = 1000
PIECE = 2**20              #: bytes decompressed at a time from a large chunk
MAX_PAYLOAD = 32 * 2**20   #: largest message payload read into memory [bytes]
BUDGET_RATIO = 32          #: all chunks may decompress to this many times the file size ...
BUDGET_FLOOR = 8 * 2**20   #: ... or to this many bytes, whichever is more
MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")
_FOOTER = struct.Struct("<QQI")
_DECLARED = struct.Struct("<QQQ")  # a chunk's message start / end time, uncompressed size
_FOOTER_LEN = 9 + 20  # a footer record with its opcode and length
_KEEP = (Opcode.CHUNK, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.FOOTER)
#: what the mcap package raises on damaged input
CORRUPT = (McapError, struct.error, ValueError, EOFError, KeyError, IndexError, RuntimeError,
           OverflowError, MemoryError, OSError, UnicodeDecodeError, zstandard.ZstdError)


class Bomb(LogReadError):
    """The chunks of a file decompress to more than its budget."""


class Msg:
    """A message record (the fields of ``mcap.records.Message``, lighter to make); ``data``
    None: its payload was not read."""

    __slots__ = ("channel_id", "sequence", "log_time", "publish_time", "data")

    def __init__(self, channel_id, sequence, log_time, publish_time, data):
        self.channel_id, self.sequence, self.data = channel_id, sequence, data
        self.log_time, self.publish_time = log_time, publish_time


@dataclass
class ScanState:
    """What the scan saw: schemas and channels by id, bytes read, chunks skipped, the damage
    found (warning lines), bytes the chunks declared so far (``inflated``), and the schemas
    and channels of the summary section (``spare_*``, used only for ids the data lacks: read
    from the file given to ``summary_from`` when first needed)."""

    size: int
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    good_bytes: int = 0
    skipped_chunks: int = 0
    complete: bool = False
    messages: int = 0
    orphans: int = 0
    inflated: int = 0
    damage: list[str] = field(default_factory=list)
    spares: tuple[dict, dict] | None = None  # (schemas, channels) of the summary, once read
    summary_file: object = None

    def summary_from(self, f) -> None:
        """Take ``spare_*`` from the summary of open file ``f`` when first needed."""
        self.spares, self.summary_file = None, f

    @property
    def spare_schemas(self) -> dict[int, Schema]:
        return self._spares()[0]

    @property
    def spare_channels(self) -> dict[int, Channel]:
        return self._spares()[1]

    def _spares(self) -> tuple[dict, dict]:
        if self.spares is None:
            f = self.summary_file
            if f is None:
                self.spares = ({}, {})
            else:
                at = f.tell()
                self.spares = summary_records(f, self.size)
                f.seek(at)
        return self.spares

    @property
    def budget(self) -> int:
        """Bytes all chunks of the file may decompress to."""
        return max(BUDGET_FLOOR, BUDGET_RATIO * self.size)

    def charge(self, chunk: Chunk, source: str) -> None:
        """Count ``chunk``'s declared size against the budget; raises Bomb beyond it."""
        self.inflated += chunk.uncompressed_size
        if self.inflated > self.budget:
            raise self.bomb(source, f"its chunks decompress to more than "
                                    f"{self.budget / 2**20:.0f} MiB")

    def bomb(self, source: str, what: str) -> Bomb:
        return Bomb(f"{source}: {what}, over {BUDGET_RATIO} times its {self.size / 2**20:.2f} "
                    f"MiB: refusing it as a possible decompression bomb; if it is a genuine "
                    f"recording, re-export it with less compression or split it")

    def channel(self, cid: int) -> Channel | None:
        """The channel of id ``cid``: from the data, else from the summary (then adopted)."""
        ch = self.channels.get(cid)
        if ch is None and cid in self.spare_channels:
            ch = self.channels[cid] = self.spare_channels[cid]
        return ch

    def schema_of(self, ch: Channel) -> Schema | None:
        """The schema of channel ``ch`` (None if it has none or it is unknown)."""
        s = self.schemas.get(ch.schema_id)
        return s if s is not None else self.spare_schemas.get(ch.schema_id)

    def lose(self, line: str, warnings: list[str]) -> None:
        """Note damage: one warning line."""
        self.damage.append(line)
        warnings.append(line)


class HashedFile:
    """Binary file ``f`` (at offset 0), whose sha256 is taken from the bytes its reader reads
    front to back: a forward skip (``seek(n, 1)``) reads what it passes, bytes read ahead of
    the front (the summary, read first) are hashed when the front reaches them, and
    ``hexdigest`` reads what the reader left (a truncated or damaged file's tail)."""

    def __init__(self, f):
        self.f, self.sha, self.front = f, hashlib.sha256(), 0

    def read(self, n: int = -1) -> bytes:
        at = self.f.tell()
        data = self.f.read(n)
        if at <= self.front < at + len(data):
            self.sha.update(memoryview(data)[self.front - at:])
            self.front = at + len(data)
        return data

    def seek(self, offset: int, whence: int = 0) -> int:
        if whence == 1 and offset > 0 and self.f.tell() == self.front:
            while offset > 0 and (got := len(self.read(min(offset, PIECE)))):
                offset -= got
            return self.f.tell()
        return self.f.seek(offset, whence)

    def tell(self) -> int:
        return self.f.tell()

    def hexdigest(self) -> str:
        """The file's sha256 (reads the bytes not read yet)."""
        self.f.seek(self.front)
        while self.read(PIECE):
            pass
        return self.sha.hexdigest()


def decompress(chunk: Chunk) -> bytes:
    """The records bytes of ``chunk`` in one piece, within the limits; raises on any
    failure."""
    data = b"".join(inflate(chunk))
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    return data


def check_claim(chunk: Chunk) -> int:
    n = chunk.uncompressed_size
    if n > MAX_CHUNK or (n > 16 * 2**20 and n > MAX_RATIO * len(chunk.data)):
        raise ValueError(f"chunk claims {n} uncompressed bytes from {len(chunk.data)}")
    if chunk.compression not in ("", "zstd", "lz4"):
        raise ValueError(f"unsupported chunk compression {chunk.compression!r}")
    return n


def inflate(chunk: Chunk) -> Iterator[bytes]:
    """The records bytes of ``chunk`` in pieces of at most ``PIECE`` bytes, exactly its
    declared size in all; raises when it decompresses to fewer or more bytes."""
    n = check_claim(chunk)
    if chunk.compression == "":
        pieces = (chunk.data[i:i + PIECE] for i in range(0, len(chunk.data), PIECE))
    elif chunk.compression == "zstd":
        pieces = _zstd(chunk.data)
    else:
        pieces = _lz4(chunk.data)
    got = 0
    for p in pieces:
        got += len(p)
        if got > n:
            raise ValueError(f"chunk decompresses beyond its declared {n} bytes")
        yield p
    if got != n:
        raise ValueError(f"chunk decompressed to {got} bytes, expected {n}")


def _zstd(data: bytes) -> Iterator[bytes]:
    """The first zstd frame of ``data``, decompressed in pieces."""
    with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data)) as r:
        while True:
            p = r.read(PIECE)
            if not p:
                return
            yield p


def _lz4(data: bytes) -> Iterator[bytes]:
    """The first lz4 frame of ``data``, decompressed in pieces (fed in pieces too: the
    decompressor copies the input it has not used yet on every call)."""
    import lz4.frame

    d = lz4.frame.LZ4FrameDecompressor()
    view, at, idle = memoryview(data), 0, 0
    while not d.eof:
        if d.needs_input:
            if at >= len(view):
                raise ValueError("lz4 chunk ends inside its frame")
            feed, at = view[at:at + PIECE], at + PIECE
        else:
            feed = b""
        p = d.decompress(feed, max_length=PIECE)
        idle = 0 if p or feed else idle + 1
        if idle > 2:
            raise ValueError("lz4 decompression makes no progress")
        if p:
            yield p


def verified_pieces(chunk: Chunk) -> Iterator[bytes]:
    """The records bytes of ``chunk`` in pieces (``inflate``); a chunk with a CRC is
    decompressed twice, first to check the CRC, so that none of its records is used before
    the whole chunk is known good."""
    if chunk.uncompressed_crc:
        crc = 0
        for p in inflate(chunk):
            crc = zlib.crc32(p, crc)
        if crc != chunk.uncompressed_crc:
            raise ValueError("chunk CRC mismatch")
    return inflate(chunk)


def small(op: int, body: bytes):
    """Schema or Channel record from its body bytes (rare records: the stock parser)."""
    stream = ReadDataStream(io.BytesIO(body))
    return Schema.read(stream) if op == Opcode.SCHEMA else Channel.read(stream)


class Truncated(Exception):
    pass


def records(f, size: int):
    """(opcode, body bytes) of the top-level records that matter; others are skipped.
    No read is longer than what is left of the file."""
    if f.read(8) != MAGIC:
        raise ValueError("missing MCAP magic")
    while True:
        head = f.read(9)
        if len(head) < 9:
            raise Truncated("file ends inside a record header" if head else "file ends")
        op, length = _HEAD.unpack(head)
        if length > size - f.tell():
            raise Truncated(f"a record claims {length} bytes, more than the file holds")
        if op in _KEEP:
            body = f.read(length)
            if len(body) < length:
                raise Truncated("file ends inside a record")
            if op == Opcode.FOOTER and f.read(len(MAGIC)) != MAGIC:
                raise Truncated("no MCAP magic after the footer")
            yield op, body
            if op == Opcode.FOOTER:
                return
        else:
            f.seek(length, 1)


def survey(f, size: int, source: str, records_max: int = 1 << 16) -> int:
    """The bytes the chunks of open file ``f`` (``size`` bytes) declare they decompress to,
    from the top-level record headers alone (at most ``records_max`` records, read with
    ``os.pread``: no buffer fills; it stops at the first damage); raises Bomb when that is over
    the budget, before anything is decompressed. Leaves ``f`` at offset 0."""
    state, total, at = ScanState(size), 0, len(MAGIC)
    try:
        fd = f.fileno()
        for _ in range(records_max):
            head = os.pread(fd, 9, at)
            if len(head) < 9:
                break
            op, length = _HEAD.unpack(head)
            at += 9
            if length > size - at or op == Opcode.FOOTER:
                break
            if op == Opcode.CHUNK and length >= 24:
                total += _DECLARED.unpack(os.pread(fd, 24, at))[2]
            at += length
    except CORRUPT:
        pass
    f.seek(0)
    if total > state.budget:
        raise state.bomb(source, f"its chunks declare {total / 2**20:.0f} MiB of data")
    return total


def summary_records(f, size: int) -> tuple[dict, dict]:
    """({id: Schema}, {id: Channel}) of the summary section of open file ``f`` (``size``
    bytes), if its footer is intact and the summary's CRC (when it has one) holds; else
    empty. Leaves ``f`` at offset 0."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    try:
        got = _summary(f, size, schemas, channels)
    except CORRUPT:
        got = False
    f.seek(0)
    return (schemas, channels) if got else ({}, {})


def _summary(f, size: int, schemas: dict, channels: dict) -> bool:
    footer = size - len(MAGIC) - _FOOTER_LEN
    if footer < 2 * len(MAGIC):
        return False
    f.seek(footer)
    tail = f.read(_FOOTER_LEN + len(MAGIC))
    op, length = _HEAD.unpack_from(tail, 0)
    if op != Opcode.FOOTER or length != 20 or tail[_FOOTER_LEN:] != MAGIC:
        return False
    start, offsets, crc = _FOOTER.unpack_from(tail, 9)
    if not len(MAGIC) < start <= footer:
        return False
    end = offsets if start <= offsets <= footer else footer
    if crc and _crc_of(f, start, footer + 9 + 16) != crc:
        return False
    f.seek(start)
    while f.tell() + 9 <= end:
        op, length = _HEAD.unpack(f.read(9))
        if length > end - f.tell():
            return False
        if op in (Opcode.SCHEMA, Opcode.CHANNEL):
            r = small(op, f.read(length))
            (schemas if op == Opcode.SCHEMA else channels)[r.id] = r
        else:
            f.seek(length, 1)
    return True


def _crc_of(f, start: int, end: int) -> int:
    """CRC32 of bytes [start, end) of ``f``, read in pieces."""
    f.seek(start)
    crc = 0
    while start < end:
        p = f.read(min(PIECE, end - start))
        if not p:
            break
        crc = zlib.crc32(p, crc)
        start += len(p)
    return crc


def scan_end(state: ScanState, size: int, warnings: list[str], source: str) -> None:
    """The damage lines of a scan that read to the end of the file or its footer."""
    if not state.complete:
        state.lose(f"{source} ends without a footer after byte {state.good_bytes} of {size}"
                   f" ({state.messages} messages read); the recording may be cut short",
                   warnings)
    if state.orphans:
        state.lose(f"{source}: {state.orphans} message(s) on channels that the file does not "
                   f"define were dropped", warnings)


def cut(e: Exception, state: ScanState, size: int, warnings: list[str], source: str) -> None:
    """Note where the file became unreadable (raises if nothing before it was)."""
    why = str(e)[:60] or type(e).__name__
    if state.good_bytes <= 8 and not state.channels:
        if isinstance(e, Truncated):
            raise LogReadError(f"{source} is truncated or damaged before its first message "
                               f"({why}; {size} bytes): none of its messages could be read; "
                               f"re-export or re-record it") from None
        raise LogReadError(f"{source} is not a readable MCAP file ({why}); re-export "
                           f"it") from None
    pct = 100.0 * state.good_bytes / max(size, 1)
    state.lose(f"{source} is truncated or damaged after byte {state.good_bytes} of {size} "
               f"({pct:.1f} % read, {state.messages} messages; {why}); analysing what could "
               f"be read", warnings)
