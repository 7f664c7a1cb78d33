"""The MCAP project's 416 conformance files (``shared/mcap-conformance``, a sibling of the
checkout: see its README) through every MCAP read path of fdi-audit: the inspect path
(``inspect_log``), the message-by-message scan (``mcap_walk.scan``), the bulk walk
(``mcap_walk.collect``) and the whole reader (``read_mcap`` in bulk and one by one,
``stream_log``). Each must yield, per channel, the messages the file's ``.json`` lists
(sequence, log and publish time, payload, in file order), without a crash, a hang or an
exception that is not ours. Skipped when the folder is absent (a user's machine).

A ``.mcap`` that is a Git LFS pointer (the folder as checked out without ``git lfs pull``)
is rebuilt from its ``.json`` by ``rebuild``, a port of the MCAP repository's
``tests/conformance/scripts/generate-inputs.ts`` (with ``@mcap/core``'s McapRecordBuilder
and ChunkBuilder), and used only if its sha256 and size are the pointer's: byte for byte
the published file."""

from __future__ import annotations

import hashlib
import json
import os
import zlib
from pathlib import Path

import pytest

from fdi_audit.errors import FdiAuditError
from fdi_audit.logs import inspect_log, stream_log
from fdi_audit.logs.mcap_walk import collect as collect_bulk
from fdi_audit.logs.mcap_reader import _Collector, read_mcap
from fdi_audit.logs.mcap_file import ScanState
from fdi_audit.logs.mcap_walk import scan
from fdi_audit.logs.align import NullSink

CORPUS = Path(__file__).resolve().parents[2] / "shared" / "mcap-conformance"
FILES = sorted(CORPUS.glob("*/*.mcap")) if CORPUS.is_dir() else []

pytestmark = pytest.mark.skipif(not FILES, reason=f"no MCAP conformance corpus at {CORPUS}")


def expected(path: Path) -> dict[str, list[tuple]]:
    """{topic: [(sequence, log_time, publish_time, data bytes), ...]} from ``path``'s .json."""
    recs = json.loads(path.with_suffix(".json").read_text())["records"]
    return _by_topic(recs)


def _by_topic(recs) -> dict[str, list[tuple]]:
    topics, out = {}, {}
    for r in recs:
        f = dict(r["fields"])
        if r["type"] == "Channel":
            topics[int(f["id"])] = f["topic"]
        elif r["type"] == "Message":
            out.setdefault(topics[int(f["channel_id"])], []).append(
                (int(f["sequence"]), int(f["log_time"]), int(f["publish_time"]),
                 bytes(int(b) for b in f["data"])))
    return out


# ---------------------------------------------------------------- the files, rebuilt if needed

def rebuild(doc: dict) -> bytes:
    """The conformance file described by ``doc`` (its ``.json``): generate-inputs.ts's
    ``generateFile`` for the variant's features and the records of its data section."""
    feats = set(doc["meta"]["variant"]["features"])
    recs = []
    for r in doc["records"]:
        if r["type"] == "DataEnd":
            break
        if r["type"] != "Header":
            recs.append((r["type"], dict(r["fields"])))
    return _File(feats).build(recs)


def _u(n, v) -> bytes:
    return int(v).to_bytes(n, "little")


def _s(text: str) -> bytes:
    b = text.encode()
    return _u(4, len(b)) + b


def _b(values) -> bytes:
    return bytes(int(x) for x in values)


def _pairs(items, key, value) -> bytes:
    body = b"".join(key(k) + value(v) for k, v in items)
    return _u(4, len(body)) + body


_OP = dict(HEADER=1, FOOTER=2, SCHEMA=3, CHANNEL=4, MESSAGE=5, CHUNK=6, MESSAGE_INDEX=7,
           CHUNK_INDEX=8, ATTACHMENT=9, ATTACHMENT_INDEX=10, STATISTICS=11, METADATA=12,
           METADATA_INDEX=13, SUMMARY_OFFSET=14, DATA_END=15)
_MAGIC = b"\x89MCAP0\r\n"


class _Builder:
    """McapRecordBuilder: records appended to ``buf``; ``pad`` adds 01 ff ff to the records
    that may be padded."""

    def __init__(self, pad: bool):
        self.buf, self.pad = bytearray(), pad

    def record(self, op: str, body: bytes, padded: bool = True) -> int:
        if padded and self.pad:
            body += b"\x01\xff\xff"
        self.buf += bytes([_OP[op]]) + _u(8, len(body)) + body
        return 9 + len(body)

    def schema(self, f) -> int:
        data = _b(f["data"])
        return self.record("SCHEMA", _u(2, f["id"]) + _s(f["name"]) + _s(f["encoding"]) +
                           _u(4, len(data)) + data)

    def channel(self, f) -> int:
        return self.record("CHANNEL", _u(2, f["id"]) + _u(2, f["schema_id"]) + _s(f["topic"]) +
                           _s(f["message_encoding"]) +
                           _pairs(f["metadata"].items(), _s, _s))

    def message(self, f) -> int:
        return self.record("MESSAGE", _u(2, f["channel_id"]) + _u(4, f["sequence"]) +
                           _u(8, f["log_time"]) + _u(8, f["publish_time"]) + _b(f["data"]),
                           padded=False)


class _File:
    def __init__(self, feats: set):
        self.f = feats
        self.out = _Builder("pad" in feats)

    def build(self, recs) -> bytes:
        f, out = self.f, self.out
        out.buf += _MAGIC
        out.record("HEADER", _s("") + _s(""))
        chunk = _Builder(False) if "ch" in f else None
        index: dict[int, list] = {}  # the chunk's message index per channel id
        counts: dict[int, int] = {}
        n = {"Schema": 0, "Channel": 0, "Message": 0, "Attachment": 0, "Metadata": 0}
        times: list[int] = []
        att_idx, meta_idx, chunk_idx = [], [], []
        for kind, r in recs:
            n[kind] += 1
            if kind in ("Schema", "Channel", "Message"):
                if kind == "Message":
                    counts[int(r["channel_id"])] = counts.get(int(r["channel_id"]), 0) + 1
                    times.append(int(r["log_time"]))
                    if chunk is not None and "mx" in f:
                        index.setdefault(int(r["channel_id"]), []).append(
                            (int(r["log_time"]), len(chunk.buf)))
                elif kind == "Channel" and chunk is not None and "mx" in f:
                    index.setdefault(int(r["id"]), [])
                getattr(chunk or out, kind.lower())(r)
            elif kind == "Attachment":
                at, data = len(out.buf), _b(r["data"])
                body = (_u(8, r["log_time"]) + _u(8, r["create_time"]) + _s(r["name"]) +
                        _s(r["media_type"]) + _u(8, len(data)) + data)
                length = out.record("ATTACHMENT", body + _u(4, zlib.crc32(body)))
                if "ax" in f:
                    att_idx.append(_u(8, at) + _u(8, length) + _u(8, r["log_time"]) +
                                   _u(8, r["create_time"]) + _u(8, len(data)) +
                                   _s(r["name"]) + _s(r["media_type"]))
            else:
                at = len(out.buf)
                length = out.record("METADATA", _s(r["name"]) +
                                    _pairs(r["metadata"].items(), _s, _s))
                if "mdx" in f:
                    meta_idx.append(_u(8, at) + _u(8, length) + _s(r["name"]))
        if chunk is not None:
            chunk_idx = self.chunk(chunk, index, times)
        out.record("DATA_END", _u(4, zlib.crc32(out.buf)), padded=False)
        return self.summary(recs, n, counts, times, att_idx, meta_idx, chunk_idx)

    def chunk(self, chunk: _Builder, index: dict, times: list) -> list:
        out, data = self.out, bytes(chunk.buf)
        lo, hi = (min(times), max(times)) if times else (0, 0)
        at = len(out.buf)
        length = out.record("CHUNK", _u(8, lo) + _u(8, hi) + _u(8, len(data)) +
                            _u(4, zlib.crc32(data)) + _s("") + _u(8, len(data)) + data,
                            padded=False)
        offsets, index_len = [], 0
        for cid, rows in index.items():
            offsets.append((cid, len(out.buf)))
            index_len += out.record("MESSAGE_INDEX", _u(2, cid) + _u(4, 16 * len(rows)) +
                                    b"".join(_u(8, t) + _u(8, o) for t, o in rows))
        if "chx" not in self.f:
            return []
        return [_u(8, lo) + _u(8, hi) + _u(8, at) + _u(8, length) + _u(4, 10 * len(offsets)) +
                b"".join(_u(2, c) + _u(8, o) for c, o in offsets) + _u(8, index_len) + _s("") +
                _u(8, len(data)) + _u(8, len(data))]

    def summary(self, recs, n, counts, times, att_idx, meta_idx, chunk_idx) -> bytes:
        f, out = self.f, self.out
        start = len(out.buf)
        groups = []

        def group(op: str, bodies) -> None:
            at = len(out.buf)
            for body in bodies:
                out.record(op, body) if isinstance(body, bytes) else body()
            if len(out.buf) > at:
                groups.append((op, at, len(out.buf) - at))

        group("SCHEMA", [lambda r=r: out.schema(r) for k, r in recs if k == "Schema"]
              if "rsh" in f else [])
        group("CHANNEL", [lambda r=r: out.channel(r) for k, r in recs if k == "Channel"]
              if "rch" in f else [])
        if "st" in f:
            lo, hi = (min(times), max(times)) if times else (0, 0)
            group("STATISTICS", [_u(8, n["Message"]) + _u(2, n["Schema"]) +
                                 _u(4, n["Channel"]) + _u(4, n["Attachment"]) +
                                 _u(4, n["Metadata"]) + _u(4, 1 if "ch" in f else 0) +
                                 _u(8, lo) + _u(8, hi) +
                                 _pairs(counts.items(), lambda k: _u(2, k), lambda v: _u(8, v))])
        group("METADATA_INDEX", meta_idx)
        group("ATTACHMENT_INDEX", att_idx)
        group("CHUNK_INDEX", chunk_idx)
        has = len(out.buf) != start
        offsets = 0
        if "sum" in f:
            offsets = len(out.buf)
            for op, at, length in groups:
                out.record("SUMMARY_OFFSET", bytes([_OP[op]]) + _u(8, at) + _u(8, length))
        head = bytes([_OP["FOOTER"]]) + _u(8, 20) + _u(8, start if has else 0) + _u(8, offsets)
        crc = zlib.crc32(head, zlib.crc32(out.buf[start:]))
        out.buf += head + _u(4, crc) + _MAGIC
        return bytes(out.buf)


def _lfs(path: Path) -> tuple[str, int] | None:
    """(sha256, size) of a Git LFS pointer file, None for any other file."""
    head = path.read_bytes()[:300]
    if not head.startswith(b"version https://git-lfs"):
        return None
    fields = dict(line.split(" ", 1) for line in head.decode().splitlines() if " " in line)
    return fields["oid"].removeprefix("sha256:"), int(fields["size"])


@pytest.fixture(scope="session")
def files(tmp_path_factory) -> Path:
    """A folder with every corpus file as it was published (rebuilt where a pointer is)."""
    return tmp_path_factory.mktemp("mcap-conformance")


def real_file(path: Path, folder: Path) -> Path:
    pointer = _lfs(path)
    if pointer is None:
        return path
    out = folder / path.name
    if not out.exists():
        data = rebuild(json.loads(path.with_suffix(".json").read_text()))
        assert (hashlib.sha256(data).hexdigest(), len(data)) == pointer, \
            f"the rebuilt {path.name} differs from the published file"
        out.write_bytes(data)
    return out


def _row(msg) -> tuple:
    return msg.sequence, msg.log_time, msg.publish_time, bytes(msg.data)


class Recorder(_Collector):
    """The reader's collector, recording every message handed to it instead of decoding (no
    signal claims a topic, so the bulk walk hands every message on one by one)."""

    def __init__(self, source, size):
        super().__init__(source, ScanState(size), [], "u", "y", "t", 1.0)
        self.got: dict[str, list[tuple]] = {}

    def message(self, ch, msg) -> None:
        self.got.setdefault(ch.topic, []).append(_row(msg))


def _ids(files):
    return [f.stem for f in files]


@pytest.mark.parametrize("source", FILES, ids=_ids(FILES))
def test_every_read_path_yields_the_messages(source, files):
    """Per channel the messages of the .json, on each path; ours the only errors."""
    path, want = real_file(source, files), expected(source)
    assert _scanned(path) == want, "mcap_walk.scan"
    assert _bulk(path) == want, "mcap_walk.collect"
    assert _inspected(path) == {t: (len(m), min(r[1] for r in m) / 1e9,
                                    max(r[1] for r in m) / 1e9) for t, m in want.items()}
    for how in ("bulk", "single", "stream"):
        _whole_read_fails_cleanly(path, bool(want), how)


def _scanned(path: Path) -> dict[str, list[tuple]]:
    got: dict[str, list[tuple]] = {}
    size = os.path.getsize(path)
    state, warnings = ScanState(size), []
    with open(path, "rb") as f:
        for ch, msg in scan(f, size, warnings, state, path.name):
            got.setdefault(ch.topic, []).append(_row(msg))
    assert state.complete and not warnings, warnings
    return got


def _bulk(path: Path) -> dict[str, list[tuple]]:
    size = os.path.getsize(path)
    rec = Recorder(path.name, size)
    with open(path, "rb") as f:
        stats = collect_bulk(f, size, rec)
    assert stats is not None, "the bulk walk gave up on a valid file"
    return rec.got


def _inspected(path: Path) -> dict[str, tuple]:
    doc = inspect_log(path)
    assert doc["complete"] and not doc["warnings"], doc["warnings"]
    return {c["topic"]: (c["messages"], c["first"], c["last"]) for c in doc["channels"]}


def _whole_read_fails_cleanly(path: Path, messages: bool, how: str) -> None:
    """The payloads are opaque (encodings ``a``, ``text``): reading u and y must fail with
    one of our errors, on one line, naming the file and why."""
    with pytest.raises(FdiAuditError) as e:
        if how == "stream":
            stream_log(path, NullSink)
        else:
            read_mcap(path, bulk=how == "bulk")
    text = str(e.value)
    assert path.name in text and "\n" not in text, (how, text)
    assert ("cannot be decoded" in text or "no channel" in text) if messages else \
        "no messages" in text, (how, text)
