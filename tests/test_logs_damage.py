"""Damaged and hostile MCAP files: salvage with a warning or a clean error, in bounded
time and memory; fuzzed MCAP bytes let only FdiAuditError escape."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Message
from mcap.writer import CompressionType, Writer

from fdi_audit.errors import FdiAuditError, LogReadError
from fdi_audit.logs import read_log

MAGIC = b"\x89MCAP0\r\n"
N = 2000


def json_log(path, n=N, chunk_size=8 * 1024, compression=CompressionType.ZSTD, chunked=True):
    t = np.arange(n) * 0.02
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=compression, use_chunking=chunked)
        w.start()
        cid = w.register_channel("/servo", "json", 0)
        for k in range(n):
            ns = round(t[k] * 1e9)
            w.add_message(cid, log_time=ns, publish_time=ns,
                          data=json.dumps({"u": np.sin(k / 7), "y": np.cos(k / 5)}).encode())
        w.finish()
    return path.read_bytes()


def outcome(path):
    """('ok', LogData) or ('error', message); asserts the error is ours and one line."""
    t = time.perf_counter()
    try:
        log = read_log(path)
        res = ("ok", log)
    except FdiAuditError as e:
        assert str(e) and "\n" not in str(e)
        res = ("error", str(e))
    assert time.perf_counter() - t < 5
    return res


@pytest.mark.parametrize("compression,chunked", [(CompressionType.ZSTD, True),
                                                 (CompressionType.LZ4, True),
                                                 (CompressionType.NONE, False)])
def test_truncation_salvages_with_warning(tmp_path, compression, chunked):
    data = json_log(tmp_path / "full.mcap", compression=compression, chunked=chunked)
    p = tmp_path / "cut.mcap"
    read = []
    for cut in np.linspace(0, len(data) - 1, 41).astype(int):
        p.write_bytes(data[:cut])
        kind, res = outcome(p)
        if kind == "ok":
            assert len(res) <= N
            assert len(res) == N or any("truncated" in w or "footer" in w for w in res.warnings)
            assert np.array_equal(res.u, np.sin(np.arange(len(res)) / 7))
            read.append((cut, len(res)))
    assert read and read[-1][1] > 0.9 * N  # almost all of a file cut near its end
    assert all(b[1] >= a[1] for a, b in zip(read, read[1:]))  # more bytes, more samples


def test_corrupt_chunk_is_skipped_with_warning(tmp_path):
    data = bytearray(json_log(tmp_path / "a.mcap", compression=CompressionType.NONE))
    i = data.index(b'{"u": ', len(data) // 3)
    data[i:i + 6] = b'{"u":!'  # breaks the CRC of one chunk in the middle
    p = tmp_path / "b.mcap"
    p.write_bytes(bytes(data))
    log = read_log(p)
    assert any("corrupt" in w and "skipped" in w for w in log.warnings)
    assert len(log.pieces) == 2  # the lost chunk is a gap, not interpolated over
    assert 0.8 * N < len(log) < N


@pytest.mark.slow
def test_random_byte_corruption_never_crashes(tmp_path):
    data = json_log(tmp_path / "a.mcap")
    rng = np.random.default_rng(1)
    p = tmp_path / "b.mcap"
    for _ in range(60):
        bad = bytearray(data)
        for i in rng.integers(8, len(bad), size=rng.integers(1, 4)):
            bad[i] = rng.integers(0, 256)
        p.write_bytes(bytes(bad))
        outcome(p)


def _file(*records) -> bytes:
    b = RecordBuilder()
    Header(profile="", library="hostile").write(b)
    for r in records:
        r.write(b) if hasattr(r, "write") else b.write(r)
    return MAGIC + b.end()


def _chunk(payload: bytes, claimed: int, compression="zstd") -> Chunk:
    return Chunk(compression=compression, data=payload, message_start_time=0,
                 message_end_time=0, uncompressed_crc=0, uncompressed_size=claimed)


def _inner(n=3) -> bytes:
    b = RecordBuilder()
    Channel(id=1, topic="/s", message_encoding="json", metadata={}, schema_id=0).write(b)
    for k in range(n):
        Message(channel_id=1, sequence=k, log_time=k * 10**7, publish_time=k * 10**7,
                data=b'{"u": 1, "y": 2}').write(b)
    return b.end()


def test_hostile_lengths_and_bombs_are_refused(tmp_path):
    p = tmp_path / "h.mcap"
    huge_len = bytes([Opcode.CHUNK]) + (2**62).to_bytes(8, "little") + b"\x00" * 64
    bomb = zstandard.ZstdCompressor().compress(b"\x00" * (64 * 2**20))  # 64 MiB of zeros
    cases = {
        "record length": _file(huge_len),
        "chunk claims 1 TiB": _file(_chunk(b"\x00" * 100, 2**40)),
        "bomb, small claim": _file(_chunk(bomb, 1000)),
        "bomb, honest claim": _file(_chunk(bomb, 64 * 2**20)),
        "inner record length": _file(_chunk(b"\x05" + (2**61).to_bytes(8, "little"), 9, "")),
    }
    for name, data in cases.items():
        p.write_bytes(data)
        kind, res = outcome(p)
        assert kind == "error" or res.warnings, name


def test_hostile_json_payloads(tmp_path):
    p = tmp_path / "j.mcap"
    for payload in (b"[" * 200_000, b'{"u": ' * 50_000, b'{"u": "' + b"x" * (5 * 2**20) + b'"}',
                    b'{"u": 1' + b"0" * 10_000 + b', "y": 1}'):
        with open(p, "wb") as f:
            w = Writer(f)
            w.start()
            cid = w.register_channel("/s", "json", 0)
            for k in range(3):
                w.add_message(cid, log_time=k * 10**7, publish_time=k * 10**7, data=payload)
            w.finish()
        kind, res = outcome(p)
        assert kind == "error", res


def test_not_a_log(tmp_path):
    p = tmp_path / "x.mcap"
    for data in (MAGIC, MAGIC + b"\x00" * 3, MAGIC + b"garbage" * 100):
        p.write_bytes(data)
        kind, res = outcome(p)
        assert kind == "error"


@pytest.mark.slow
@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.data())
def test_fuzzed_mcap_only_our_errors(tmp_path, data):
    name = data.draw(st.sampled_from(sorted(_FUZZ_BASES)))
    base = _FUZZ_BASES[name]
    kind = data.draw(st.sampled_from(["flip", "cut", "splice"]))
    raw = bytearray(base)
    if kind == "flip":
        for _ in range(data.draw(st.integers(1, 8))):
            raw[data.draw(st.integers(8, len(raw) - 1))] = data.draw(st.integers(0, 255))
    elif kind == "cut":
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    else:
        i = data.draw(st.integers(8, len(raw)))
        raw[i:i] = data.draw(st.binary(max_size=64))
    p = tmp_path / "f.mcap"
    p.write_bytes(bytes(raw))
    sel = {"ros2": dict(input_col="/cmd:data", output_col="/js:position[name=servo]"),
           "proto": dict(input_col="/d:value", output_col="/d:value")}.get(name, {})
    try:
        read_log(p, **sel)
    except FdiAuditError:
        pass


def _fuzz_base() -> bytes:
    import io
    f = io.BytesIO()
    w = Writer(f, chunk_size=512)
    w.start()
    sid = w.register_schema("s", "jsonschema", b"{}")
    cid = w.register_channel("/servo", "json", sid)
    for k in range(120):
        w.add_message(cid, log_time=k * 10**7, publish_time=k * 10**7,
                      data=json.dumps({"u": k % 7, "y": k * 0.5}).encode())
    w.finish()
    return f.getvalue()


def _fuzz_ros2() -> bytes:
    import io

    from mcap_ros2.writer import Writer as Ros2Writer

    from test_logs_mcap import JOINT_STATE
    f = io.BytesIO()
    w = Ros2Writer(f, chunk_size=700)
    fl = w.register_msgdef("std_msgs/msg/Float64", "float64 data")
    js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
    for k in range(60):
        w.write_message("/cmd", fl, {"data": k * 0.1}, log_time=k * 10**7)
        w.write_message("/js", js, {"header": {"stamp": {"sec": 0, "nanosec": k}, "frame_id": ""},
                                    "name": ["a", "servo"], "position": [0.0, k * 1.0],
                                    "velocity": [], "effort": []}, log_time=k * 10**7)
    w.finish()
    return f.getvalue()


def _fuzz_proto() -> bytes:
    import io

    from google.protobuf.wrappers_pb2 import DoubleValue
    from mcap_protobuf.writer import Writer as ProtoWriter
    f = io.BytesIO()
    w = ProtoWriter(f, chunk_size=600)
    for k in range(100):
        w.write_message("/d", DoubleValue(value=k), log_time=k * 10**7, publish_time=k * 10**7)
    w.finish()
    return f.getvalue()


_FUZZ_BASES = {"json": _fuzz_base(), "ros2": _fuzz_ros2(), "proto": _fuzz_proto()}


def test_unreadable_gives_read_error(tmp_path):
    p = tmp_path / "empty.mcap"
    p.write_bytes(b"")
    with pytest.raises(FdiAuditError):
        read_log(p)
    p.write_bytes(MAGIC)
    with pytest.raises(LogReadError):
        read_log(p)
