"""Malformed and hostile MCAP logs: truncated at many offsets, flipped bytes, bad CRCs,
bad magic, decompression bombs, bad ROS 2 schemas, missing topics, restarting
timestamps, channels only in the summary. Each through analyze, inspect and calibrate."""

from __future__ import annotations

import io
import json
import re
import struct

import numpy as np

from .harness import Case, check_json_if_ok
from .inputs import ROS2_SELECT, write_ros2

AREA = "mcap"
MAGIC = b"\x89MCAP0\r\n"
OP_CHUNK, OP_DATA_END, OP_FOOTER, OP_SCHEMA = 0x06, 0x0F, 0x02, 0x03
MiB = 2**20


def json_mcap(u, y, chunk_size=8 * 1024, compression="zstd", chunked=True, dt=0.02,
              log_times=None, payload=None, junk=None) -> bytes:
    """A JSON MCAP: /servo {"u", "y"} per sample; ``junk`` = (bytes, count, chunk_size):
    messages on /junk interleaved, to make a decompression bomb."""
    from mcap.writer import CompressionType, Writer

    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    f = io.BytesIO()
    w = Writer(f, chunk_size=chunk_size, compression=comp, use_chunking=chunked)
    w.start()
    sid = w.register_schema("fdi.Sample", "jsonschema", b'{"type": "object"}')
    cid = w.register_channel("/servo", "json", sid)
    jid = w.register_channel("/junk", "json", 0) if junk else None
    n = len(u)
    times = [round(k * dt * 1e9) for k in range(n)] if log_times is None else log_times
    per = 0 if not junk else max(1, junk[1] // n)
    left = junk[1] if junk else 0
    for k in range(n):
        data = payload(k) if payload else json.dumps({"u": float(u[k]), "y": float(y[k])}).encode()
        w.add_message(cid, log_time=times[k], publish_time=times[k], sequence=k, data=data)
        for _ in range(min(per, left) if k < n - 1 else left):
            w.add_message(jid, log_time=times[k], publish_time=times[k], sequence=0, data=junk[0])
            left -= 1
    w.finish()
    return f.getvalue()


def records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, content length) of the top-level records after the magic."""
    out, off = [], 8
    while off + 9 <= len(data):
        op, ln = data[off], int.from_bytes(data[off + 1:off + 9], "little")
        out.append((off, op, ln))
        if op == OP_FOOTER or ln > len(data):
            break
        off += 9 + ln
    return out


def patched(data: bytes, offset: int, new: bytes) -> bytes:
    b = bytearray(data)
    b[offset:offset + len(new)] = new
    return bytes(b)


def nth(data: bytes, opcode: int, n: int = 0) -> int:
    return [off for off, op, _ in records(data) if op == opcode][n]


def rewrite(data: bytes, schema=lambda s: (s.name, s.encoding, s.data),
            channel=lambda c: (c.topic, c.message_encoding), message=lambda c, m: m.data,
            keep=lambda c: True) -> bytes:
    """Re-write an MCAP with schemas, channels or message bytes changed."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    out = io.BytesIO()
    w = Writer(out, chunk_size=16 * 1024)
    w.start()
    schemas, channels = {}, {}
    for s, c, m in make_reader(io.BytesIO(data)).iter_messages():
        if not keep(c):
            continue
        if s is not None and s.id not in schemas:
            schemas[s.id] = w.register_schema(*schema(s))
        if c.id not in channels:
            topic, enc = channel(c)
            channels[c.id] = w.register_channel(topic, enc, schemas.get(s.id, 0) if s else 0)
        w.add_message(channels[c.id], log_time=m.log_time, publish_time=m.publish_time,
                      sequence=m.sequence, data=message(c, m))
    w.finish()
    return out.getvalue()


def handmade(*records_) -> bytes:
    from mcap.data_stream import RecordBuilder
    from mcap.records import Header

    b = RecordBuilder()
    Header(profile="", library="hostile").write(b)
    for r in records_:
        r.write(b) if hasattr(r, "write") else b.write(r)
    return MAGIC + b.end()


def inner_records(n=3, payload=b'{"u": 1, "y": 2}') -> bytes:
    from mcap.data_stream import RecordBuilder
    from mcap.records import Channel, Message

    b = RecordBuilder()
    Channel(id=1, topic="/servo", message_encoding="json", metadata={}, schema_id=0).write(b)
    for k in range(n):
        Message(channel_id=1, sequence=k, log_time=k * 10**7, publish_time=k * 10**7, data=payload).write(b)
    return b.end()


def chunk(payload: bytes, claimed: int, compression="zstd"):
    from mcap.records import Chunk

    return Chunk(compression=compression, data=payload, message_start_time=0, message_end_time=0,
                 uncompressed_crc=0, uncompressed_size=claimed)


def _bomb_small_claim(u, y) -> bytes:
    import zstandard

    inner = inner_records(1) + b"\x00" * (64 * MiB)
    return handmade(chunk(zstandard.ZstdCompressor().compress(inner), 1000))


def _one_tib(u, y):
    return handmade(chunk(b"\x00" * 100, 2**40))


def _huge_record_length(u, y):
    return handmade(bytes([OP_CHUNK]) + (2**62).to_bytes(8, "little") + b"\x00" * 64)


def _summary_only_channel(u, y):
    """Defect 18: chunk 1 (which holds the only in-data Channel record) is corrupt; the
    summary repeats the channel, so the later chunks are still readable."""
    n = 4000
    uu, yy = np.tile(u, 2)[:n], np.tile(y, 2)[:n]
    data = json_mcap(uu, yy, chunk_size=40 * 1024, compression="none")
    off = nth(data, OP_CHUNK, 0)
    i = data.index(b'{"u": ', off + 200)
    return patched(data, i, b'{"u":!')


def _crc(which):
    def make(u, y):
        data = json_mcap(u, y, compression="none")
        if which == "chunk":
            return patched(data, nth(data, OP_CHUNK, 1) + 9 + 24, b"\xde\xad\xbe\xef")
        if which == "data-end":
            return patched(data, nth(data, OP_DATA_END) + 9, b"\xde\xad\xbe\xef")
        return patched(data, nth(data, OP_FOOTER) + 9 + 16, b"\xde\xad\xbe\xef")
    return make


def _unknown_compression(u, y):
    data = json_mcap(u, y, compression="lz4")
    off = nth(data, OP_CHUNK, 1) + 9 + 28  # the compression string: u32 length + "lz4"
    return patched(data, off, struct.pack("<I", 3) + b"br0")


def _summary_start_garbage(u, y):
    data = json_mcap(u, y)
    return patched(data, nth(data, OP_FOOTER) + 9, (2**63 - 5).to_bytes(8, "little"))


def junk_json(size: int) -> bytes:
    """A valid JSON message of ``size`` bytes that compresses to almost nothing."""
    return b'{"z": "' + b"0" * (size - 9) + b'"}'


def _bomb(kind):
    """Decompression bombs (each bounded): 64 MiB of valid JSON messages on /junk in one
    chunk (lz4, zstd; large or small records), or 8 chunks of 16 MiB, beside the real
    /servo data (selected explicitly: the junk is never needed)."""
    def make(u, y):
        if kind == "lz4-64MiB-big-records":
            return json_mcap(u, y, compression="lz4", chunk_size=80 * MiB, junk=(junk_json(MiB), 64))
        if kind == "zstd-64MiB-big-records":
            return json_mcap(u, y, compression="zstd", chunk_size=80 * MiB, junk=(junk_json(MiB), 64))
        if kind == "lz4-64MiB-small-records":
            return json_mcap(u, y, compression="lz4", chunk_size=80 * MiB, junk=(junk_json(200), 64 * MiB // 230))
        if kind == "lz4-8x16MiB":
            return json_mcap(u, y, compression="lz4", chunk_size=16 * MiB, junk=(junk_json(256 * 1024), 512))
        raise ValueError(kind)
    return make


SERVO = ["--input", "/servo:u", "--output", "/servo:y"]


def _ros2(fn=None, **kw):
    def make(u, y, inp):
        t, uu, yy = inp.arrays()
        data = write_ros2(None, t, uu, yy, **kw)
        return fn(data) if fn else data
    make.ros2 = True
    return make


def _bad_schema(text: bytes, only="std_msgs/msg/Float64"):
    return lambda data: rewrite(data, schema=lambda s: (s.name, s.encoding, text if s.name == only else s.data))


def _bad_encoding(data):
    return rewrite(data, channel=lambda c: (c.topic, "cbor" if c.topic == "/cmd" else c.message_encoding))


def _cut_cdr(data):
    return rewrite(data, message=lambda c, m: m.data[:6] if c.topic == "/cmd" else m.data)


def _only_cmd(data):
    return rewrite(data, keep=lambda c: c.topic == "/cmd")


def _json_payload(fn):
    return lambda u, y: json_mcap(u, y, payload=lambda k: fn(k, u, y))


def _flips(base: bytes, seed: int, k: int) -> bytes:
    rng = np.random.default_rng([seed, k])
    b = bytearray(base)
    for i in rng.integers(8, len(b), size=int(rng.integers(1, 4))):
        b[int(i)] ^= int(rng.integers(1, 256))
    return bytes(b)


DAMAGE_WORDS = re.compile(r"truncat|corrupt|damag|crc|checksum|invalid|malformed|cut|incomplete|broken|"
                          r"unreadable|skipped|footer|magic", re.I)


def check_damage_named(proc, where) -> str | None:
    """Damage must be named: an accepted damaged log warns; a refused one does not just
    blame the recording ("contains no messages") when damage lost the messages (defect 13)."""
    if proc.exit == 0:
        if "fdi-audit: warning:" not in proc.stderr:
            return "a damaged file was accepted without a warning"
        return check_json_if_ok(proc, where)
    err = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
    if "no messages" in err and not DAMAGE_WORDS.search(err):
        return "damage blamed on the recording: " + err[:200]
    return None


def check_samples(minimum: int):
    def check(proc, where):
        if proc.exit != 0:
            return None
        doc = json.loads(proc.stdout)
        n = sum(lg["samples"] for lg in doc["logs"])
        return None if n >= minimum else f"only {n} samples read (>= {minimum} are intact)"
    return check


def check_inspect_messages(topic: str, minimum: int):
    def check(proc, where):
        if proc.exit != 0:
            return None
        doc = json.loads(proc.stdout)
        n = sum(c["messages"] for c in doc["channels"] if c["topic"] == topic)
        return None if n >= minimum else f"inspect counts {n} messages on {topic} (>= {minimum} are intact)"
    return check


# (name, maker(u, y) -> bytes, expect analyze/calibrate, expect inspect, extra args, smoke, kind)
# kind: "damage" (check that damage is named), "bomb" (5 s CPU budget), "" (plain)
def variants(ctx) -> list:
    out = [
        ("zero-length", lambda u, y: b"", "refuse", "refuse", [], False, ""),
        ("magic-only", lambda u, y: MAGIC, "refuse", "refuse", [], False, ""),
        ("magic-and-garbage", lambda u, y: MAGIC + b"garbage" * 100, "refuse", "refuse", [], False, ""),
        ("bad-leading-magic", lambda u, y: patched(json_mcap(u, y), 1, b"X"), "refuse", "refuse", [], False, ""),
        ("bad-trailing-magic", lambda u, y: json_mcap(u, y)[:-3] + b"XYZ", "either", "either", [], False, "damage"),
        ("bad-chunk-crc", _crc("chunk"), "either", "either", [], True, "damage"),
        ("bad-data-end-crc", _crc("data-end"), "either", "either", [], False, ""),
        ("bad-summary-crc", _crc("summary"), "either", "either", [], False, ""),
        ("chunk-claims-1TiB", _one_tib, "refuse", "either", [], False, ""),
        ("record-length-2^62", _huge_record_length, "refuse", "either", [], False, ""),
        ("unknown-chunk-compression", _unknown_compression, "either", "either", [], False, "damage"),
        ("summary-start-garbage", _summary_start_garbage, "either", "either", [], False, ""),
        ("bomb-zstd-64MiB-small-claim", _bomb_small_claim, "refuse", "either", [], False, "bomb"),
        ("no-messages", lambda u, y: json_mcap(u[:0], y[:0]), "refuse", "either", [], False, ""),
        ("not-chunked", lambda u, y: json_mcap(u, y, chunked=False), "accept", "accept", [], False, ""),
        ("lz4-chunks", lambda u, y: json_mcap(u, y, compression="lz4"), "accept", "accept", [], False, ""),
        ("equal-log-times", lambda u, y: json_mcap(u, y, log_times=[5 * 10**9] * len(u)), "refuse", "either", [],
         False, ""),
        ("restarting-log-times", lambda u, y: json_mcap(u, y, log_times=[round((k % 1000) * 0.02e9)
                                                                          for k in range(len(u))]),
         "either", "either", [], False, ""),
        ("restarting-log-times+sample-time", lambda u, y: json_mcap(u, y, log_times=[
            round((k % 1000) * 0.02e9) for k in range(len(u))]), "accept", "either", ["--sample-time", "0.02"],
         False, ""),
        ("json-deep-nesting", _json_payload(lambda k, u, y: b"[" * 200_000), "refuse", "either", [], False, ""),
        ("json-u-is-text", _json_payload(lambda k, u, y: b'{"u": "abc", "y": 1.0}'), "refuse", "either", [],
         False, ""),
        ("json-u-null", _json_payload(lambda k, u, y: b'{"u": null, "y": 1.0}'), "refuse", "either", [], False, ""),
        ("json-u-list", _json_payload(lambda k, u, y: b'{"u": [1, 2], "y": 1.0}'), "refuse", "either", [], False, ""),
        ("json-y-missing-in-one", _json_payload(lambda k, u, y: json.dumps(
            {"u": float(u[k])} if k == 700 else {"u": float(u[k]), "y": float(y[k])}).encode()),
         "either", "either", [], False, ""),
        ("json-u-nan-literal", _json_payload(lambda k, u, y: json.dumps(
            {"u": float("nan") if k == 300 else float(u[k]), "y": float(y[k])}).encode()),
         "refuse", "either", [], False, ""),
        ("json-5MB-string", _json_payload(lambda k, u, y: b'{"u": "' + b"x" * (5 * MiB) + b'"}' if k == 3
                                          else json.dumps({"u": float(u[k]), "y": float(y[k])}).encode()),
         "refuse", "either", [], False, ""),
        ("missing-topic-selector", lambda u, y: json_mcap(u, y), "refuse", "accept",
         ["--input", "/nope:u", "--output", "/servo:y"], False, ""),
        ("missing-field-selector", lambda u, y: json_mcap(u, y), "refuse", "accept",
         ["--input", "/servo:nope", "--output", "/servo:y"], False, ""),
        ("channels-only-in-summary", _summary_only_channel, "accept", "accept", [], True, "summary"),
    ]
    for kind in ("lz4-64MiB-big-records", "zstd-64MiB-big-records", "lz4-64MiB-small-records", "lz4-8x16MiB"):
        out.append((f"bomb-{kind}", _bomb(kind), "either", "either", SERVO, kind == "lz4-64MiB-big-records", "bomb"))
    for frac in (0.002, 0.02, 0.1, 0.25, 0.4, 0.5, 0.75, 0.9, 0.995, 0.9995):
        out.append((f"truncated-at-{frac:g}", lambda u, y, frac=frac: (lambda d: d[:int(len(d) * frac)])(
            json_mcap(u, y)), "either", "either", [], frac == 0.5, "damage"))
    for k in range(6):
        out.append((f"flipped-bytes-{k}", lambda u, y, k=k: _flips(json_mcap(u, y), ctx.seed, k),
                    "either", "either", [], False, ""))
    ros2 = [
        ("ros2-good", _ros2(), "accept", "accept", ROS2_SELECT, False, ""),
        ("ros2-schema-syntax-error", _ros2(_bad_schema(b"float64 data\nthis is ! not ros2 ;;")), "refuse", "either",
         ROS2_SELECT, True, ""),
        ("ros2-schema-unknown-type", _ros2(_bad_schema(b"foo_msgs/Bar data")), "refuse", "either", ROS2_SELECT,
         False, ""),
        ("ros2-schema-empty", _ros2(_bad_schema(b"")), "refuse", "either", ROS2_SELECT, False, ""),
        ("ros2-jointstate-schema-garbage", _ros2(_bad_schema(b"\xff\xfe garbage \x00",
                                                             only="sensor_msgs/msg/JointState")),
         "refuse", "either", ROS2_SELECT, False, ""),
        ("ros2-unknown-message-encoding", _ros2(_bad_encoding), "refuse", "either", ROS2_SELECT, False, ""),
        ("ros2-truncated-cdr", _ros2(_cut_cdr), "refuse", "either", ROS2_SELECT, False, ""),
        ("ros2-missing-output-topic", _ros2(_only_cmd), "refuse", "accept", ROS2_SELECT, False, ""),
        ("ros2-missing-topic-selector", _ros2(), "refuse", "accept",
         ["--input", "/nope:data", "--output", "/joint_states:position[name=servo]"], False, ""),
        ("ros2-missing-joint-name", _ros2(), "refuse", "accept",
         ["--input", "/cmd:data", "--output", "/joint_states:position[name=nope]"], False, ""),
        ("ros2-restarting-time", _ros2(restart_at=1000), "either", "either", ROS2_SELECT, False, ""),
        ("ros2-restarting-time+sample-time", _ros2(restart_at=1000), "accept", "either",
         ROS2_SELECT + ["--sample-time", "0.02"], False, ""),
        ("ros2-truncated-at-0.5", _ros2(lambda d: d[:len(d) // 2]), "either", "either", ROS2_SELECT, False, "damage"),
    ]
    for k in range(4):
        ros2.append((f"ros2-flipped-bytes-{k}", _ros2(lambda d, k=k: _flips(d, ctx.seed + 1, k)), "either", "either",
                     ROS2_SELECT, False, ""))
    return out + ros2


#: variants also run through `calibrate` (it reads the whole log through the other read path)
CALIBRATED = {"zero-length", "bad-chunk-crc", "bomb-lz4-64MiB-big-records", "bomb-zstd-64MiB-big-records",
              "bomb-lz4-8x16MiB", "bomb-zstd-64MiB-small-claim", "truncated-at-0.5", "truncated-at-0.9",
              "channels-only-in-summary", "restarting-log-times+sample-time", "json-u-is-text",
              "ros2-good", "ros2-schema-syntax-error", "ros2-restarting-time+sample-time", "ros2-truncated-cdr",
              "flipped-bytes-0"}


def cases(ctx, inp) -> list[Case]:
    out = []
    for name, maker, expect, expect_inspect, extra, smoke, kind in variants(ctx):
        fname = f"mcap/{name}.mcap"

        def make(path, maker=maker):
            if getattr(maker, "ros2", False):
                path.write_bytes(maker(None, None, inp))
            else:
                t, u, y = inp.arrays()
                path.write_bytes(maker(u, y))
        inputs = {fname: make}
        log = "{IN}/" + fname
        budget = 5.0 if kind == "bomb" else None
        check = {"damage": check_damage_named, "summary": check_samples(2400)}.get(kind, check_json_if_ok)
        icheck = {"damage": check_damage_named, "summary": check_inspect_messages("/servo", 2400)}.get(kind)
        timeout = 60 if kind == "bomb" else 40
        mem = 300.0 if kind == "bomb" else None  # the bound for bombs
        out.append(Case(f"mcap/{name}/analyze", AREA, ["analyze", log, "--json", *extra], expect, inputs,
                        check=check, smoke=smoke, cpu_budget=budget, timeout=timeout, memory_mb=mem))
        out.append(Case(f"mcap/{name}/inspect", AREA, ["inspect", log, "--json"], expect_inspect, inputs,
                        readonly=True, check=icheck, cpu_budget=budget, timeout=timeout, memory_mb=mem))
        if name in CALIBRATED:
            out.append(Case(f"mcap/{name}/calibrate", AREA, ["calibrate", log, *extra], expect, inputs,
                            readonly=True, cpu_budget=budget, timeout=timeout, memory_mb=mem))
    return out
