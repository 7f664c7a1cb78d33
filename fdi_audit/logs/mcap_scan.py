"""Linear, salvaging, bounded-memory scan of an MCAP file's records.

``scan(f, size, topics, warnings)`` yields ``(channel, message)`` in file order. It never
seeks backwards, so a truncated file yields every message before the cut; a chunk that fails to
decompress, fails its CRC or holds malformed records is skipped. Each loss appends one
line to ``warnings``. Limits: no record longer than the file, no chunk that decompresses
to more than ``MAX_CHUNK`` bytes, or (above 16 MiB) to ``MAX_RATIO`` times its compressed
size; decompression never produces more than the chunk's declared size.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema

from fdi_audit.errors import LogReadError

MAX_CHUNK = 256 * 2**20
MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_KEEP = (Opcode.CHUNK, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.FOOTER)
MAX_RATIO = 1000
#: what the mcap package raises on damaged input
CORRUPT = (McapError, struct.error, ValueError, EOFError, KeyError, IndexError, RuntimeError,
           OverflowError, MemoryError, OSError, UnicodeDecodeError, zstandard.ZstdError)


@dataclass
class ScanState:
    """What the scan saw: schemas and channels by id, bytes read, chunks skipped."""

    size: int
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    good_bytes: int = 0
    skipped_chunks: int = 0
    complete: bool = False
    messages: int = 0


def decompress(chunk: Chunk) -> bytes:
    """The records bytes of ``chunk``, within the limits; raises on any failure."""
    n = chunk.uncompressed_size
    if n > MAX_CHUNK or (n > 16 * 2**20 and n > MAX_RATIO * len(chunk.data)):
        raise ValueError(f"chunk claims {n} uncompressed bytes from {len(chunk.data)}")
    if chunk.compression == "zstd":
        data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=n)
    elif chunk.compression == "lz4":
        import lz4.frame
        d = lz4.frame.LZ4FrameDecompressor()
        data = d.decompress(chunk.data, max_length=n)
        if not d.eof:
            raise ValueError(f"lz4 chunk decompresses beyond its declared {n} bytes")
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unsupported chunk compression {chunk.compression!r}")
    if len(data) != n:
        raise ValueError(f"chunk decompressed to {len(data)} bytes, expected {n}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    return data


def message(data: bytes, pos: int, end: int) -> Message:
    if end - pos < 22:
        raise ValueError("message record shorter than its header")
    cid, seq, log_time, pub = _MSG.unpack_from(data, pos)
    return Message(channel_id=cid, sequence=seq, log_time=log_time, publish_time=pub,
                   data=data[pos + 22:end])


def small(op: int, body: bytes):
    """Schema or Channel record from its body bytes (rare records: the stock parser)."""
    stream = ReadDataStream(io.BytesIO(body))
    return Schema.read(stream) if op == Opcode.SCHEMA else Channel.read(stream)


def _chunk_records(chunk: Chunk) -> list:
    """Schema/Channel/Message records of ``chunk``; raises on any malformed record."""
    data = decompress(chunk)
    n, pos, out = len(data), 0, []
    while pos < n:
        if n - pos < 9:
            raise ValueError("chunk ends inside a record header")
        op, length = _HEAD.unpack_from(data, pos)
        pos += 9
        end = pos + length
        if end > n:
            raise ValueError(f"record of {length} bytes overruns its chunk")
        if op == Opcode.MESSAGE:
            out.append(message(data, pos, end))
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
            out.append(small(op, data[pos:end]))
        pos = end
    return out


def route(record, state: ScanState) -> Channel | None:
    """Register a Schema/Channel record in ``state``; for a Message, its channel (None if the
    channel is unknown, then the message is dropped)."""
    if isinstance(record, Message):
        ch = state.channels.get(record.channel_id)
        state.messages += ch is not None
        return ch
    if isinstance(record, Schema):
        state.schemas[record.id] = record
    else:
        state.channels[record.id] = record
    return None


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
            yield op, body
            if op == Opcode.FOOTER:
                return
        else:
            f.seek(length, 1)


def _batch(op: int, body: bytes, k: int, state: ScanState, warnings: list[str], source: str):
    """The records inside top-level record ``k``; a corrupt chunk is skipped with a warning."""
    if op == Opcode.MESSAGE:
        return [message(body, 0, len(body))]
    if op == Opcode.FOOTER:
        state.complete = True
        return []
    if op != Opcode.CHUNK:
        return [small(op, body)]
    chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
    try:
        return _chunk_records(chunk)
    except CORRUPT as e:
        state.skipped_chunks += 1
        warnings.append(f"{source}: chunk {k} (log time {chunk.message_start_time}.."
                        f"{chunk.message_end_time} ns) is corrupt ({type(e).__name__}: "
                        f"{str(e)[:60]}); skipped")
        return []


def scan(f, size: int, topics: set[str] | None, warnings: list[str], state: ScanState,
         source: str):
    """Yield (channel, message) for messages on ``topics`` (None: all) of open file ``f``."""
    stream = records(f, size)
    k = 0
    while not state.complete:
        try:
            op, body = next(stream)
        except StopIteration:
            break
        except (Truncated, *CORRUPT) as e:
            why = str(e)[:60] or type(e).__name__
            if state.good_bytes <= 8 and not state.channels:
                raise LogReadError(f"{source} is not a readable MCAP file ({why}); re-export "
                                   f"it") from None
            pct = 100.0 * state.good_bytes / max(size, 1)
            warnings.append(f"{source} is truncated or damaged after byte {state.good_bytes} of "
                            f"{size} ({pct:.1f} % read, {state.messages} messages; {why}); "
                            f"analysing what could be read")
            return
        k += 1
        try:
            batch = _batch(op, body, k, state, warnings, source)
        except CORRUPT as e:
            warnings.append(f"{source}: record {k} at byte {state.good_bytes} is malformed "
                            f"({type(e).__name__}); skipped")
            batch = []
        for r in batch:
            ch = route(r, state)
            if ch is not None and (topics is None or ch.topic in topics):
                yield ch, r
        state.good_bytes = f.tell()
    if not state.complete:
        warnings.append(f"{source} ends without a footer after byte {state.good_bytes} of {size}"
                        f" ({state.messages} messages read); the recording may be cut short")
