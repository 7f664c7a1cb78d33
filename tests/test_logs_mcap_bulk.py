"""The bulk MCAP path (mcap_walk) against the stock mcap reader and against the message-by-
message path, on every layout the mcap writers produce: chunked or not, zstd / lz4 / none,
with or without summary and message indexes, CDR alignment padding, skipped records,
out-of-order chunks, interleaved channels; JSON numbers against json.loads; fallbacks."""

from __future__ import annotations

import io
import json
import re
from decimal import Decimal

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from fdi_audit.errors import FdiAuditError
from fdi_audit.logs.mcap_walk import collect as collect_bulk
from fdi_audit.logs.mcap_reader import _Collector, _read
from fdi_audit.logs.mcap_file import ScanState

from test_logs_mcap import COMPRESSIONS, JOINT_STATE, write_proto

N = 1500
ROS2_SEL = ("/cmd:data", "/joint_states:position[name=servo]")
JSON_SEL = ("/servo:u", "/servo:y")
LAYOUTS = [dict(compression=c, chunked=True, summary=s, chunk_size=k)
           for c in COMPRESSIONS for s in (True, False) for k in (4096, 64 * 1024)] + \
          [dict(compression="none", chunked=False, summary=s, chunk_size=4096)
           for s in (True, False)]
LAYOUT_IDS = [f"{d['compression']}-{'chunked' if d['chunked'] else 'unchunked'}-"
              f"{'summary' if d['summary'] else 'bare'}-{d['chunk_size']}" for d in LAYOUTS]


def signal(n=N, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    return u, np.cumsum(u) * 0.01 + rng.standard_normal(n) * 1e-3


def ros2_source(n=N, *, names=None, frames=None, late_ns=0, extra=True) -> bytes:
    """u as std_msgs/Float64 on /cmd, y as JointState position[name=servo] on /joint_states
    (odd-length strings: alignment padding), an unselected /extra topic interleaved.
    ``names(k)`` / ``frames(k)``: per-message joint names / frame_id (variable layout)."""
    u, y = signal(n)
    f = io.BytesIO()
    w = Ros2Writer(f, chunk_size=1 << 30, compression=CompressionType.NONE)
    fl = w.register_msgdef("std_msgs/msg/Float64", "float64 data")
    js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
    for k in range(n):
        ns = 10**9 + k * 20_000_000
        w.write_message("/cmd", fl, {"data": u[k]}, log_time=ns, publish_time=ns + 7, sequence=k)
        nm = names(k) if names else ["wheel", "servo"]
        w.write_message("/joint_states", js, {
            "header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9},
                       "frame_id": frames(k) if frames else "base"},
            "name": nm, "position": [0.5 * i for i in range(len(nm) - 1)] + [y[k]],
            "velocity": [u[k]] * len(nm), "effort": []},
            log_time=ns + late_ns, publish_time=ns + 11, sequence=k)
        if extra and k % 3 == 0:
            w.write_message("/extra", fl, {"data": -u[k]}, log_time=ns + 1)
    w.finish()
    return f.getvalue()


def json_source(n=N, *, payload=None) -> bytes:
    """{"t", "u", "y", "tag"} on /servo (``payload(k, u, y)`` instead), /extra interleaved."""
    u, y = signal(n)
    f = io.BytesIO()
    w = Writer(f, chunk_size=1 << 30, compression=CompressionType.NONE)
    w.start()
    sid = w.register_schema("s", "jsonschema", b"{}")
    cid = w.register_channel("/servo", "json", sid)
    xid = w.register_channel("/extra", "json", sid)
    for k in range(n):
        ns = k * 20_000_000
        data = payload(k, u[k], y[k]) if payload else \
            json.dumps({"t": k * 0.02, "u": u[k], "y": y[k], "tag": "a\"b,1"}).encode()
        w.add_message(cid, log_time=ns, publish_time=ns + 5, sequence=k, data=data)
        if k % 4 == 0:
            w.add_message(xid, log_time=ns, publish_time=ns, data=b'{"u": 1, "q": [1, 2]}')
    w.finish()
    return f.getvalue()


def relayout(src: bytes, *, compression="zstd", chunked=True, summary=True, chunk_size=4096,
             reverse_halves=False, junk=False) -> bytes:
    """The messages of ``src`` rewritten by the mcap writer in another layout (file order
    kept, or the second half first: chunks out of log-time order); ``junk``: metadata and
    attachment records between them."""
    reader = make_reader(io.BytesIO(src))
    msgs = list(reader.iter_messages(log_time_order=False))
    if reverse_halves:
        msgs = msgs[len(msgs) // 2:] + msgs[:len(msgs) // 2]
    out = io.BytesIO()
    w = Writer(out, compression=COMPRESSIONS[compression], use_chunking=chunked,
               chunk_size=chunk_size, use_summary_offsets=summary, use_statistics=summary,
               index_types=IndexType.ALL if summary else IndexType.NONE,
               repeat_channels=summary, repeat_schemas=summary)
    w.start(profile="", library="test")
    ids = {}
    for schema, channel, m in msgs:
        if channel.id not in ids:
            sid = 0 if schema is None else w.register_schema(schema.name, schema.encoding,
                                                            schema.data)
            ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
        if junk and m.sequence % 50 == 0:  # top-level records between chunks, skipped
            w.add_metadata("note", {"k": str(m.sequence)})
            w.add_attachment(m.log_time, m.log_time, "a.bin", "application/octet-stream",
                             b"\x00" * 13)
        w.add_message(ids[channel.id], log_time=m.log_time, publish_time=m.publish_time,
                      sequence=m.sequence, data=m.data)
    w.finish()
    return out.getvalue()


def stock_signals(data: bytes, selectors, time="log_time"):
    """(values, times) per selector in file order, from the stock reader and decoders."""
    reader = make_reader(io.BytesIO(data))
    decoders = DecoderFactory()
    out = []
    for sel in selectors:
        topic, path = sel.split(":")
        vals, times = [], []
        for schema, channel, m in reader.iter_messages(topics=[topic], log_time_order=False):
            d = json.loads(m.data) if channel.message_encoding == "json" else \
                decoders.decoder_for(channel.message_encoding, schema)(m.data)
            vals.append(_pick(d, path))
            times.append({"log_time": m.log_time, "publish_time": m.publish_time}[time])
        out.append((np.array(vals, dtype=np.float64), np.array(times, dtype=np.int64)))
    return out


def _pick(d, path):
    if path == "position[name=servo]":
        return d.position[list(d.name).index("servo")]
    return d[path] if isinstance(d, dict) else getattr(d, path)


def bulk_collect(path, selectors, time="log_time"):
    """The collector filled by the bulk path, and its stats."""
    size = path.stat().st_size
    c = _Collector(path.name, ScanState(size), [], selectors[0], selectors[1], time, 1.0)
    with open(path, "rb") as f:
        stats = collect_bulk(f, size, c)
    return c, stats


def same_log(a, b):
    for name in ("t", "u", "y"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name  # -0.0, bits
    assert (a.sample_time, a.t0, a.pieces, a.jitter, a.warnings) == \
        (b.sample_time, b.t0, b.pieces, b.jitter, b.warnings)


def read_both(path, selectors, time="t"):
    kw = dict(time_col=time, input_col=selectors[0], output_col=selectors[1], time_unit="s",
              sample_time=None)
    fast, stats = _read(path, bulk=True, **kw)
    slow, none = _read(path, bulk=False, **kw)
    assert none is None
    same_log(fast, slow)
    return fast, stats


@pytest.fixture(scope="module")
def sources():
    return {"ros2": ros2_source(), "json": json_source()}


@pytest.mark.parametrize("layout", LAYOUTS, ids=LAYOUT_IDS)
@pytest.mark.parametrize("kind", ["ros2", "json"])
def test_bulk_equals_stock_reader_and_one_by_one(sources, tmp_path, kind, layout):
    sel = ROS2_SEL if kind == "ros2" else JSON_SEL
    p = tmp_path / "a.mcap"
    p.write_bytes(relayout(sources[kind], **layout))
    c, stats = bulk_collect(p, sel)
    ref = stock_signals(p.read_bytes(), sel)
    for sig, (v, t) in zip(c.sigs, ref):
        assert np.frombuffer(sig.values).tobytes() == v.tobytes()
        assert np.array_equal(np.frombuffer(sig.times, dtype=np.int64), t)
    assert stats["bulk"] > 0.9 * N * (2 if kind == "ros2" else 1)  # the bulk path did the work
    log, _ = read_both(p, sel)
    assert len(log) == N


@pytest.mark.parametrize("time", ["t", "log_time", "publish_time", "header"])
def test_time_bases_out_of_order_chunks_and_skipped_records(tmp_path, time):
    p = tmp_path / "o.mcap"
    p.write_bytes(relayout(ros2_source(late_ns=3_000_000), reverse_halves=True, junk=True))
    log, stats = read_both(p, ROS2_SEL, time)
    assert len(log) >= N - 1 and stats["bulk"] > 1.8 * N  # y 3 ms late: one sample less
    assert np.all(np.diff(log.t) > 0)
    pj = tmp_path / "j.mcap"
    pj.write_bytes(relayout(json_source(), reverse_halves=True, junk=True))
    for t in (time, "/servo:t"):
        if t != "header":
            log, stats = read_both(pj, JSON_SEL, t)
            assert len(log) == N and stats["bulk"] > 0.9 * N


def test_variable_layouts_fall_back_per_chunk(tmp_path):
    """Joint names or frame_id changing mid-file, keys reordered, a nested value: the same
    result as one by one, with the odd chunks decoded one by one."""
    cases = {
        "names": ros2_source(names=lambda k: ["wheel", "servo"] if k < N // 2 else
                             ["arm", "wheel", "servo"]),
        "frames": ros2_source(frames=lambda k: "base" if k % 200 else "base_link_long"),
        "json-keys": json_source(payload=lambda k, u, y: json.dumps(
            {"u": u, "y": y} if k % 300 != 150 else {"y": y, "u": u}).encode()),
        "json-nested": json_source(payload=lambda k, u, y: json.dumps(
            {"u": u, "y": y, "q": [1, {"a": k}] if k % 97 != 5 else [{"b": 2.5}]}).encode()),
    }
    for name, src in cases.items():
        p = tmp_path / f"{name}.mcap"
        p.write_bytes(relayout(src, chunk_size=2048))
        sel = ROS2_SEL if not name.startswith("json") else JSON_SEL
        log, stats = read_both(p, sel, "log_time")
        assert stats["single"] > 10 and stats["bulk"] > N // 2, name


def test_protobuf_and_undecodable_channels_one_by_one(tmp_path):
    u, y = signal()
    p = write_proto(tmp_path / "p.mcap", np.arange(N) * 0.02, u, y, compression="lz4")
    log, stats = read_both(p, JSON_SEL)
    assert stats["bulk"] == 0 and np.array_equal(log.u, u)


@pytest.mark.parametrize("odd,why", [('{"u": 0.5}', "message 901"),
                                     ('{"u": 0.5, "y": 1.0, "n": 1' + "0" * 5000 + "}",
                                      "not valid JSON"),
                                     ('{"u": 0.5, "y": "1.0", "n": 7}', "message 901")])
def test_later_odd_message_same_error(tmp_path, odd, why):
    """Message 901 lacks y, carries an int json.loads refuses, or a string: the bulk path
    leaves its chunk to the one-by-one path, which raises the same error."""
    def payload(k, u, y):
        return (json.dumps({"u": u, "y": y, "n": 7}) if k != 900 else odd).encode()

    p = tmp_path / "m.mcap"
    p.write_bytes(relayout(json_source(payload=payload)))
    errors = []
    for bulk in (True, False):
        with pytest.raises(FdiAuditError) as e:
            _read(p, "t", "/servo:u", "/servo:y", "s", None, bulk)
        errors.append(str(e.value))
    assert errors[0] == errors[1] and why in errors[0]


@pytest.mark.parametrize("cut", [0.3, 0.77, 0.999])
def test_damaged_files_are_salvaged_in_the_same_pass(tmp_path, cut):
    """A truncated file, a chunk whose CRC fails, a malformed record inside a chunk, a
    message on a channel only the summary defines: the one pass gives the log, warnings
    included, of the salvage scan message by message, and reads the sound chunks in bulk."""
    data = relayout(json_source(), chunk_size=2048)
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: int(cut * len(data))])
    log, stats = read_both(p, JSON_SEL)
    assert stats["bulk"] > 0.2 * cut * N
    assert any("truncated" in w or "footer" in w for w in log.warnings)
    bad = bytearray(relayout(json_source(), chunk_size=2048, compression="none"))
    i = bad.index(b'"u": ', len(bad) // 2)
    bad[i + 7] ^= 0x10  # a digit changes: that chunk's CRC fails
    p.write_bytes(bytes(bad))
    log, stats = read_both(p, JSON_SEL)
    assert stats["bulk"] > 0.9 * N and any("corrupt" in w for w in log.warnings)
    bad = bytearray(relayout(json_source(), chunk_size=2048, compression="none"))
    _no_crc_malformed(bad, int(min(cut, 0.6) * len(bad)))
    p.write_bytes(bytes(bad))
    log, stats = read_both(p, JSON_SEL)
    assert stats["bulk"] > 0.8 * N and any("rest of it skipped" in w for w in log.warnings)


def _no_crc_malformed(data: bytearray, near: int) -> None:
    """Zero the CRC of the first uncompressed chunk from byte ``near`` on and make the length
    of its third record overrun the chunk."""
    u64 = lambda at: int.from_bytes(data[at:at + 8], "little")  # noqa: E731
    chunk = near
    while True:
        chunk = data.index(b"\x06", chunk + 1)  # a chunk record (opcode 6)? its body:
        body = chunk + 9  # start, end time, uncompressed size, crc, "" (no compression), size
        if u64(body + 16) == u64(body + 32) > 0 and data[body + 28:body + 32] == bytes(4) and \
                u64(chunk + 1) == 40 + u64(body + 32):
            break
    data[body + 24:body + 28] = bytes(4)  # uncompressed_crc 0: not checked
    at = body + 40  # the records
    for _ in range(2):
        at += 9 + u64(at + 1)
    data[at + 1:at + 9] = (2**40).to_bytes(8, "little")


NUMBERS = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.floats(allow_nan=False, allow_infinity=False).map(lambda x: f"{x:.17e}"),
    st.floats(allow_nan=False, allow_infinity=False, width=32).map(lambda x: f"{x:.9g}"),
    st.integers(-10**19, 10**19).map(str),
    st.tuples(st.integers(0, 10**19), st.integers(-400, 400)).map(lambda t: f"{t[0]}e{t[1]}"),
    st.tuples(st.integers(0, 10**6), st.text("0123456789", min_size=1, max_size=22),
              st.sampled_from(["", "E+3", "e-07", "E0"])).map(lambda t: f"-{t[0]}.{t[1]}{t[2]}"),
    st.sampled_from(["-0", "0", "-0.0", "0e0", "1E400", "-1e400", "2.4703282292062328e-324",
                     "4.9406564584124654e-324", "2.2250738585072011e-308", "1.7976931348623158e308",
                     "9007199254740993", "0.1", "123456789012345678901234567890"]))


@settings(max_examples=60, deadline=None)
@given(st.lists(NUMBERS, min_size=1, max_size=40))
def test_json_numbers_are_json_loads_floats(numbers):
    """Bulk-extracted JSON numbers are bit for bit float(json.loads(...)), ints included."""
    from fdi_audit.logs.mcap_layout import layout_of
    from mcap.records import Channel
    msgs = [f'{{"k": [1, "x\\"9"], "v": {t}}}'.encode() for t in ["1.5"] + numbers]
    ch = Channel(id=1, topic="/j", message_encoding="json", metadata={}, schema_id=0)
    layout, tapped = layout_of(ch, None, msgs[0], None)
    buf = np.frombuffer(b"".join(msgs), dtype=np.uint8)
    ends = np.cumsum([len(m) for m in msgs])
    starts = ends - [len(m) for m in msgs]
    got = layout.extract(buf, starts, ends, [tapped["v"].place])
    want = [float(json.loads(m)["v"]) for m in msgs]
    if got is None:  # a number beyond the kernel's digits: decoded one by one instead
        assert any(_beyond_kernel(t) for t in numbers)
        return
    assert got[0].astype(np.float64).tobytes() == np.array(want).tobytes()


def _beyond_kernel(token: str) -> bool:
    """More than 18 digits of an int, 19 significant digits or 4 exponent digits."""
    m = re.fullmatch(r"-?(\d+)(?:\.(\d+))?(?:[eE][-+]?(\d+))?", token)
    whole, frac, exp = m.groups()
    if frac is None and exp is None:
        return len(whole) > 18
    return len((whole + (frac or "")).lstrip("0")) > 19 or len(exp or "") > 4


def test_json_floats_are_float_of_the_text():
    """Random doubles as repr / %.17e / %.10g, exact halfway points between neighbouring
    doubles (round half to even), subnormals, overflow: the bulk path gives the bits of
    float(text) for every one of <= 19 significant digits."""
    from fdi_audit.logs.mcap_layout import layout_of
    from mcap.records import Channel
    rng = np.random.default_rng(5)
    x = rng.integers(0, 2**63, 20_000, dtype=np.int64).view(np.float64)
    x = np.concatenate([x[np.isfinite(x)], rng.standard_normal(5000), rng.uniform(0, 2e-308, 3000)])
    texts = [repr(v) for v in x.tolist()] + [f"{v:.17e}" for v in x[:5000]] + \
        [f"{v:.10g}" for v in x[5000:10000]] + \
        [format(Decimal(2**53 + 2 * int(k) + 1) * Decimal(2) ** int(e), "f")  # halfway
         for k, e in zip(rng.integers(0, 2**52, 3000), rng.integers(-3, 11, 3000))] + \
        ["5e-324", "2.4703282292062327e-324", "2.4703282292062328e-324", "1e-400", "1e308",
         "1.7976931348623157e308", "1.7976931348623159e308", "9007199254740993", "1e23"]
    texts = [t + "e0" if re.fullmatch(r"-?\d+", t) else t for t in texts]  # floats, not ints
    texts = [t for t in texts if not _beyond_kernel(t)]
    assert len(texts) > 30_000
    msgs = [f'{{"v": {t}}}'.encode() for t in ["1.5"] + texts]
    ch = Channel(id=1, topic="/j", message_encoding="json", metadata={}, schema_id=0)
    layout, tapped = layout_of(ch, None, msgs[0], None)
    ends = np.cumsum([len(m) for m in msgs])
    got = layout.extract(b"".join(msgs), ends - [len(m) for m in msgs], ends, [tapped["v"].place])
    want = np.array([1.5] + [float(t) for t in texts])
    assert got[0].view(np.uint64).tolist() == want.view(np.uint64).tolist()


def test_the_c_loops_refuse_arguments_that_do_not_fit():
    """A range, offset, position or token outside its buffer is a ValueError naming it,
    never a read or write out of bounds."""
    from fdi_audit.logs import _mcap as K
    from fdi_audit.logs.mcap_layout import pow5
    buf, i8 = bytes(64), lambda *v: np.array(v, dtype=np.int64)
    out = np.zeros((6, 4), dtype=np.int64)
    calls = {
        "pos lies outside": lambda: K.walk_records(buf, 65, True, out),
        "not a C-contiguous writable": lambda: K.walk_records(buf, 0, True, out.T.copy().T),
        "items of 4 bytes": lambda: K.walk_records(buf, 0, True, out.astype(np.int32)),
        "payload range lies outside": lambda: K.first_mismatch(buf, i8(60), i8(70), 10, i8(0),
                                                               np.zeros(1, np.uint8)),
        "position lies outside": lambda: K.first_mismatch(buf, i8(0), i8(10), 10, i8(10),
                                                          np.zeros(1, np.uint8)),
        "fewer than 1": lambda: K.first_mismatch(buf, i8(0), i8(), 10, i8(), np.zeros(0, np.uint8)),
        "field lies outside": lambda: K.gather(buf, i8(60), 2, np.zeros((1, 4), np.uint8)),
        "message lies outside": lambda: K.json_template(buf, 0, 65, np.zeros(65, np.uint8),
                                                        np.zeros(65, np.int64), pow5()),
        "pow5": lambda: K.json_template(buf, 0, 1, np.zeros(1, np.uint8), np.zeros(1, np.int64),
                                        pow5()[:10]),
        "want names a token": lambda: K.json_match(b"[1]", i8(0), i8(3), b"[]", i8(1), i8(1),
                                                   *(np.zeros((1, 1), t) for t in "qQq"), pow5()),
    }
    for what, call in calls.items():
        with pytest.raises(ValueError, match=what):
            call()
    assert K.walk_records(buf, 0, True, out) == (4, 36, 0)  # records of 0 bytes, 4 fill ``out``
    short = bytes([K.OP_MESSAGE]) + (10).to_bytes(8, "little") + bytes(10)
    assert K.walk_records(short, 0, False, out) == (0, 0, 1)  # malformed
    assert K.walk_records(short[:-1], 0, False, out) == (0, 0, 0)  # runs past a block: stops
    assert K.json_match(b"[12]", i8(0), i8(4), b"[]", i8(1), i8(0),
                        *(np.zeros((1, 1), t) for t in "qQq"), pow5()) == -1


def test_the_c_loops_release_their_buffers():
    """Each loop lets go of every buffer it was given, after a result and after an error: a
    buffer kept by ``gather`` once kept every decompressed chunk of a streamed log alive
    (1 M message pairs: 130 MB more RSS, growing with the log)."""
    import sys
    from fdi_audit.logs import _mcap as K
    from fdi_audit.logs.mcap_layout import pow5
    i8 = lambda *v: np.array(v, dtype=np.int64)  # noqa: E731
    buf = bytes([K.OP_MESSAGE]) + (30).to_bytes(8, "little") + bytes(30)
    calls = [
        (K.walk_records, buf, 0, True, np.zeros((6, 4), dtype=np.int64)),
        (K.walk_records, buf, 99, True, np.zeros((6, 4), dtype=np.int64)),
        (K.first_mismatch, buf, i8(31), i8(39), 8, i8(0), np.zeros(1, np.uint8)),
        (K.first_mismatch, buf, i8(31), i8(60), 8, i8(0), np.zeros(1, np.uint8)),
        (K.gather, buf, i8(31, 35), 0, np.zeros((2, 4), np.uint8)),
        (K.gather, buf, i8(60), 2, np.zeros((1, 4), np.uint8)),
        (K.json_template, b"[1]", 0, 3, np.zeros(3, np.uint8), np.zeros(3, np.int64), pow5()),
        (K.json_template, buf, 0, 65, np.zeros(65, np.uint8), np.zeros(65, np.int64), pow5()),
        (K.json_match, b"[12]", i8(0), i8(4), b"[]", i8(1), i8(0),
         *(np.zeros((1, 1), t) for t in "qQq"), pow5()),
        (K.json_match, b"[1]", i8(0), i8(3), b"[]", i8(1), i8(1),
         *(np.zeros((1, 1), t) for t in "qQq"), pow5()),
    ]
    for f, *args in calls:
        before = [sys.getrefcount(a) for a in args]
        try:
            f(*args)
        except ValueError:
            pass
        assert [sys.getrefcount(a) for a in args] == before, f.__name__


def _bytes_read() -> int:
    with open("/proc/self/io") as f:
        return int(next(line for line in f if line.startswith("rchar:")).split()[1])


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/io"), reason="Linux's /proc")
def test_each_byte_is_read_once_and_hashed(tmp_path):
    """The sha256 is taken from the bytes the one pass reads (skipped records, a damaged
    file's tail included): read_mcap and stream_log read the file about once, not twice."""
    import hashlib

    from fdi_audit.logs import stream_log
    from test_stream import Recorder
    data = relayout(json_source(4 * N), chunk_size=64 * 1024, compression="none", junk=True)
    cases = {"whole": data, "cut": data[:len(data) * 2 // 3] + b"\x05" * 100}
    for name, content in cases.items():
        p = tmp_path / f"{name}.mcap"
        p.write_bytes(content)
        want = hashlib.sha256(content).hexdigest()
        for bulk in (True, False):
            assert _read(p, "t", *JSON_SEL, "s", None, bulk)[0].sha256 == want, (name, bulk)
        before = _bytes_read()
        log, _ = _read(p, "t", *JSON_SEL, "s", None, True)
        assert _bytes_read() - before < 1.15 * len(content), name
        before = _bytes_read()
        log, _ = stream_log(p, Recorder, input_col=JSON_SEL[0], output_col=JSON_SEL[1])
        assert _bytes_read() - before < 1.15 * len(content) and log.sha256 == want, name
