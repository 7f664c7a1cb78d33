"""Issue 14, the MCAP defects: decompression bombs (2), damage that loses every message (13),
the stray line of a bad ROS 2 schema (14), multi-episode time (17) and salvage through the
summary's channels (18). Real MCAP files written with the mcap library's Writer, records
and mcap_ros2's Writer; the bombs with the library's records (the Writer would add a
16-byte index entry per message, which an attacker leaves out)."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import time
import tracemalloc
import zlib
from pathlib import Path

import lz4.frame
import numpy as np
import pytest
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message
from mcap.writer import CompressionType, Writer
from mcap_ros2.writer import Writer as Ros2Writer
from typer.testing import CliRunner

from fdi_audit.cli import app
from fdi_audit.errors import FdiAuditError, LogDataError, LogReadError
from fdi_audit.logs import inspect_log, read_log, stream_log
from fdi_audit.logs import mcap_file as file_mod, mcap_walk
from fdi_audit.logs.mcap_reader import read_mcap
from fdi_audit.logs.align import NullSink
from fdi_audit.sim import parse_schedule, simulate

from test_logs_mcap import JOINT_STATE

MAGIC = b"\x89MCAP0\r\n"
MIB = 2**20
runner = CliRunner()


def _record(write) -> bytes:
    b = RecordBuilder()
    write(b)
    return b.end()


def tiny_messages(size: int, topic="/servo", cid=1, log_time=None) -> bytes:
    """A chunk's records: a JSON channel and about ``size`` bytes of {"u": 1, "y": 2}
    messages (at log time 0, or ``log_time(k)`` ns)."""
    head = _record(Channel(id=cid, topic=topic, message_encoding="json", metadata={},
                           schema_id=0).write)
    one = len(_record(Message(channel_id=cid, sequence=0, log_time=0, publish_time=0,
                              data=b'{"u": 1, "y": 2}').write))
    n = (size - len(head)) // one
    if log_time is None:
        rec = _record(Message(channel_id=cid, sequence=0, log_time=0, publish_time=0,
                              data=b'{"u": 1, "y": 2}').write)
        return head + rec * n
    return head + b"".join(_record(Message(channel_id=cid, sequence=k, log_time=log_time(k),
                                           publish_time=log_time(k),
                                           data=b'{"u": 1, "y": 2}').write)
                           for k in range(n))


def chunk_record(data: bytes, compression="lz4") -> bytes:
    packed = {"lz4": lz4.frame.compress, "zstd": zstandard.ZstdCompressor().compress,
              "": bytes}[compression](data)
    return _record(Chunk(compression=compression, data=packed, message_start_time=0,
                         message_end_time=0, uncompressed_crc=zlib.crc32(data),
                         uncompressed_size=len(data)).write)


def mcap_file(path: Path, *chunks: bytes, pad: int = 0, footer=True) -> Path:
    """Header, ``pad`` random bytes in a record of an unknown opcode (they make the file
    bigger, nothing else), the chunk records, DataEnd and a footer without summary."""
    with open(path, "wb") as f:
        f.write(MAGIC + _record(Header(profile="", library="test").write))
        if pad:
            f.write(bytes([0x80]) + pad.to_bytes(8, "little") +
                    np.random.default_rng(0).bytes(pad))
        for c in chunks:
            f.write(c)
        if footer:
            f.write(_record(DataEnd(0).write) + _record(Footer(0, 0, 0).write) + MAGIC)
    return path


# ------------------------------------------------------------------ defect 2: bombs

@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_defect_2_bomb_is_refused_before_it_is_decompressed(tmp_path, compression):
    """Defect 2: 20 chunks of 4 MiB of tiny messages (~230:1 with lz4; below 16 MiB the
    per-chunk ratio was never checked) were decompressed and turned into one Python object
    per message: now refused at once, by every read path, with one clear error."""
    p = mcap_file(tmp_path / "bomb.mcap", *[chunk_record(tiny_messages(4 * MIB),
                                                          compression)] * 20)
    assert p.stat().st_size < 400_000
    calls = {"inspect": lambda: inspect_log(p), "read": lambda: read_log(p),
             "bulk": lambda: read_mcap(p, bulk=True), "single": lambda: read_mcap(p, bulk=False),
             "stream": lambda: stream_log(p, NullSink)}
    for name, call in calls.items():
        tracemalloc.start()
        t = time.perf_counter()
        with pytest.raises(LogReadError, match="decompression bomb") as e:
            call()
        took, peak = time.perf_counter() - t, tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert "\n" not in str(e.value) and "bomb.mcap" in str(e.value)
        assert took < 2 and peak < 8 * MIB, (name, took, peak)


def test_defect_2_budget_also_holds_chunk_by_chunk(tmp_path, monkeypatch):
    """Defect 2: past the records the up-front survey looks at, every chunk still counts
    against the budget before it is decompressed (a 1 MiB floor: refused at chunk 5)."""
    monkeypatch.setattr(file_mod, "BUDGET_FLOOR", MIB, raising=False)
    from fdi_audit.logs import inspect as inspect_mod, mcap_reader
    for module in (file_mod, inspect_mod, mcap_reader):
        monkeypatch.setattr(module, "survey", lambda f, size, source, records_max=0: 0,
                            raising=False)
    p = mcap_file(tmp_path / "bomb.mcap", *[chunk_record(tiny_messages(MIB // 4))] * 20)
    assert p.stat().st_size < MIB // 32
    for call in (lambda: inspect_log(p), lambda: read_mcap(p, bulk=False),
                 lambda: read_mcap(p, bulk=True)):
        t = time.perf_counter()
        with pytest.raises(LogReadError, match="decompression bomb"):
            call()
        assert time.perf_counter() - t < 3


def small_log(tmp_path) -> Path:
    """A small valid MCAP log."""
    f = io.BytesIO()
    w = Writer(f)
    w.start()
    cid = w.register_channel("/servo", "json", 0)
    for k in range(10):
        w.add_message(cid, log_time=k * 10**7, publish_time=k * 10**7, data=b'{"u": 1, "y": 2}')
    w.finish()
    p = tmp_path / "small.mcap"
    p.write_bytes(f.getvalue())
    return p


def _big_chunk_file(tmp_path, compression="lz4") -> Path:
    """One 6 MiB chunk, mostly records of an unknown opcode (1 KiB each) around 2000 real
    messages on /servo, u and y varying, 10 ms apart."""
    ch = _record(Channel(id=1, topic="/servo", message_encoding="json", metadata={},
                         schema_id=0).write)
    junk = bytes([0x80]) + (1015).to_bytes(8, "little") + b"\x00" * 1015
    msgs = [_record(Message(channel_id=1, sequence=k, log_time=k * 10**7,
                            publish_time=k * 10**7,
                            data=json.dumps({"u": k % 7, "y": k * 0.5}).encode()).write)
            for k in range(2000)]
    per = (6 * MIB // len(junk)) // len(msgs)
    data = ch + b"".join(m + junk * per for m in msgs)
    return mcap_file(tmp_path / "big.mcap", chunk_record(data, compression))


@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_defect_2_large_chunk_is_read_in_pieces(tmp_path, monkeypatch, compression):
    """Defect 2: a chunk was decompressed whole and all its records built at once (the bulk
    path: 48 bytes of arrays per 9 bytes of chunk); now every path holds a few pieces (the
    bulk path: blocks, for chunks over BULK_CHUNK, here 2 MiB), and reads the same samples."""
    monkeypatch.setattr(mcap_walk, "BULK_CHUNK", 2 * MIB, raising=False)
    monkeypatch.setattr(mcap_walk, "BLOCK", MIB, raising=False)
    p = _big_chunk_file(tmp_path, compression)
    read_mcap(small_log(tmp_path), bulk=True)  # the modules of the bulk path, loaded untraced
    limits = {"inspect": 6 * MIB, "single": 6 * MIB, "bulk": 12 * MIB}
    logs = {}
    for name, call in {"inspect": lambda: inspect_log(p),
                       "single": lambda: read_mcap(p, bulk=False),
                       "bulk": lambda: read_mcap(p, bulk=True)}.items():
        tracemalloc.start()
        logs[name] = call()
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < limits[name], (name, peak / MIB)
    assert logs["inspect"]["channels"][0]["messages"] == 2000
    assert np.array_equal(logs["single"].u, np.arange(2000) % 7)
    assert logs["bulk"].u.tobytes() == logs["single"].u.tobytes()
    assert logs["bulk"].y.tobytes() == logs["single"].y.tobytes()


def test_defect_2_records_across_pieces_and_blocks_read_alike(tmp_path, monkeypatch):
    """The pieces and blocks that the fix of defect 2 reads chunks in: records that straddle
    them give the samples of a whole-chunk read (a guard of the fix, not a regression)."""
    rng = np.random.default_rng(4)
    f = io.BytesIO()
    w = Writer(f, chunk_size=300_000, compression=CompressionType.ZSTD)
    w.start()
    cid = w.register_channel("/servo", "json", w.register_schema("s", "jsonschema", b"{}"))
    xid = w.register_channel("/extra", "json", 0)
    for k in range(6000):
        w.add_message(cid, log_time=k * 10**7, publish_time=k * 10**7,
                      data=json.dumps({"u": float(rng.standard_normal()), "y": k * 1.5,
                                       "pad": "x" * int(rng.integers(0, 300))}).encode())
        if k % 5 == 0:
            w.add_message(xid, log_time=k * 10**7, publish_time=k * 10**7, data=b'{"v": 1}')
    w.finish()
    p = tmp_path / "a.mcap"
    p.write_bytes(f.getvalue())
    whole = read_mcap(p, bulk=False)
    monkeypatch.setattr(file_mod, "PIECE", 4099, raising=False)
    monkeypatch.setattr(mcap_walk, "PIECE", 4099, raising=False)
    monkeypatch.setattr(mcap_walk, "BULK_CHUNK", 10_000, raising=False)
    monkeypatch.setattr(mcap_walk, "BLOCK", 7001, raising=False)
    monkeypatch.setattr(mcap_walk, "WINDOW", 97, raising=False)
    for bulk in (False, True):
        log = read_mcap(p, bulk=bulk)
        assert log.u.tobytes() == whole.u.tobytes() and log.y.tobytes() == whole.y.tobytes()
        assert log.warnings == whole.warnings == []


def test_defect_2_payload_over_the_limit_is_not_read(tmp_path, monkeypatch):
    """Defect 2: a message payload over MAX_PAYLOAD is never read into memory: on a selected
    topic that is a clear error, on another topic the topic is left out."""
    monkeypatch.setattr(file_mod, "MAX_PAYLOAD", 1000, raising=False)
    from fdi_audit.logs import mcap_reader
    monkeypatch.setattr(mcap_reader, "MAX_PAYLOAD", 1000, raising=False)
    monkeypatch.setattr(mcap_walk, "MAX_PAYLOAD", 1000, raising=False)
    f = io.BytesIO()
    w = Writer(f, chunk_size=4096)
    w.start()
    a, b = w.register_channel("/servo", "json", 0), w.register_channel("/image", "json", 0)
    for k in range(50):
        w.add_message(a, log_time=k * 10**7, publish_time=k * 10**7,
                      data=json.dumps({"u": k % 3, "y": k}).encode())
        w.add_message(b, log_time=k * 10**7, publish_time=k * 10**7,
                      data=json.dumps({"px": [0] * 2000}).encode())
    w.finish()
    p = tmp_path / "p.mcap"
    p.write_bytes(f.getvalue())
    for bulk in (False, True):
        assert len(read_mcap(p, input_col="/servo:u", output_col="/servo:y", bulk=bulk)) == 50
        with pytest.raises(LogReadError, match="too large to decode"):
            read_mcap(p, input_col="/image:px[0]", output_col="/servo:y", bulk=bulk)
    doc = inspect_log(p)
    image = next(c for c in doc["channels"] if c["topic"] == "/image")
    assert image["messages"] == 50 and "too large" in image["note"]


@pytest.mark.slow
def test_defect_2_full_size_bombs_stay_small_and_fast(tmp_path):
    """Defect 2 as reported: one 256 MiB lz4 chunk in a 1.2 MB file (1.8 GB, 32 s), and 20
    chunks of 16 MiB (350 MB, 36 s): each read path in a fresh process stays under 300 MB
    and 5 s (bench/bombs.py measures more kinds and contents). ``analyze`` imports the whole
    tool and opens the registry before it reads: on a loaded machine that alone can take
    longer, so it may take as long as its run on a small valid log, plus a second."""
    bombs = {"one-256": mcap_file(tmp_path / "one.mcap",
                                  chunk_record(tiny_messages(256 * MIB - 4096))),
             "twenty-16": mcap_file(tmp_path / "twenty.mcap",
                                    *[chunk_record(tiny_messages(16 * MIB))] * 20)}
    assert all(p.stat().st_size < 1.5e6 for p in bombs.values())
    read = ("import sys\nfrom fdi_audit.errors import FdiAuditError\n"
            "from fdi_audit.logs.mcap_reader import read_mcap\n"
            "try:\n    read_mcap(sys.argv[1], bulk=sys.argv[2] == 'bulk')\n"
            "except FdiAuditError as e:\n    sys.exit(f'fdi-audit: error: {e}')\n")

    def analyze(p):
        return ["-m", "fdi_audit.cli", "analyze", str(p), "-q", "--registry",
                str(tmp_path / "r.sqlite")]

    _, baseline, res = _measured([sys.executable, *analyze(small_log(tmp_path))])
    assert "too few" in res.stderr or "needs at least" in res.stderr, res.stderr  # read it
    for name, p in bombs.items():
        for how, argv in {"inspect": ["-m", "fdi_audit.cli", "inspect", str(p)],
                          "analyze": analyze(p), "bulk": ["-c", read, str(p), "bulk"],
                          "single": ["-c", read, str(p), "single"]}.items():
            rss, took, res = _measured([sys.executable, *argv])
            assert res.returncode == 1 and "decompression bomb" in res.stderr, (how, res.stderr)
            limit = max(5.0, baseline + 1) if how == "analyze" else 5.0
            assert rss < 300 and took < limit, (name, how, rss, took, baseline)


def _measured(cmd):
    """(peak RSS [MB], wall [s], CompletedProcess) of ``cmd`` (VmHWM of the child)."""
    wrap = ("import resource, subprocess, sys, time\n"
            "t = time.perf_counter()\n"
            "p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
            "took = time.perf_counter() - t\n"
            "r = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss\n"
            "sys.stdout.write(f'{r} {took}\\n'); sys.stderr.write(p.stderr)\n"
            "sys.exit(p.returncode)\n")
    res = subprocess.run([sys.executable, "-c", wrap, *cmd], capture_output=True, text=True,
                         timeout=120)
    kb, took = res.stdout.split()
    return int(kb) / 1024, float(took), res


# ------------------------------------------------------------------ defect 13: all lost

def json_log(path: Path, n=600, chunk_size=1 << 20, compression=CompressionType.NONE,
             **kw) -> bytes:
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=compression, **kw)
        w.start()
        cid = w.register_channel("/servo", "json", w.register_schema("s", "jsonschema", b"{}"))
        for k in range(n):
            w.add_message(cid, log_time=k * 2 * 10**7, publish_time=k * 2 * 10**7,
                          data=json.dumps({"u": np.sin(k / 7), "y": np.cos(k / 5)}).encode())
        w.finish()
    return path.read_bytes()


def test_defect_13_damage_that_loses_every_message_is_named(tmp_path):
    """Defect 13: a file whose only chunk is corrupt, or that is cut inside its first chunk,
    said "contains no messages" and dropped the damage warning; the error now says what was
    damaged."""
    data = bytearray(json_log(tmp_path / "a.mcap"))
    i = data.index(b'{"u": ', len(data) // 2)
    data[i:i + 6] = b'{"u":!'  # the one chunk fails its CRC
    bad = tmp_path / "crc.mcap"
    bad.write_bytes(bytes(data))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bytes(data[: len(data) // 3]))
    z = bytearray(json_log(tmp_path / "z.mcap", compression=CompressionType.ZSTD))
    z[len(z) // 3:len(z) // 3 + 40] = bytes(40)  # the zstd stream of the one chunk
    zstd = tmp_path / "zstd.mcap"
    zstd.write_bytes(bytes(z))
    for p, what in ((bad, "chunk 1"), (cut, "truncated"), (zstd, "chunk 1")):
        for call in (lambda: read_log(p), lambda: stream_log(p, NullSink),
                     lambda: read_mcap(p, bulk=True)):
            with pytest.raises(LogReadError) as e:
                call()
            text = str(e.value)
            assert "damaged" in text and what in text and "no messages" not in text, text
        res = runner.invoke(app, ["analyze", str(p), "--registry", str(tmp_path / "r.sqlite")])
        assert res.exit_code == 1 and "damaged" in res.stderr and what in res.stderr
        assert len(res.stderr.strip().splitlines()) == 1


def test_defect_13_damage_that_loses_a_topic_is_named(tmp_path):
    """Defect 13: when damage loses all messages of the selected topic, the error says that
    the file is damaged and how."""
    f = io.BytesIO()
    w = Writer(f, chunk_size=1 << 20, compression=CompressionType.NONE)
    w.start()
    a = w.register_channel("/a", "json", 0)
    for k in range(200):
        w.add_message(a, log_time=k * 10**7, publish_time=k * 10**7, data=b'{"u": 1, "y": 2}')
    b = w.register_channel("/b", "json", 0)
    for k in range(200):  # /b starts in the chunk after /a
        w.add_message(b, log_time=k * 10**7, publish_time=k * 10**7, data=b'{"u": 1, "y": 2}')
    w.finish()
    data = bytearray(f.getvalue())
    i = data.index(b'{"u": 1, "y": 2}', len(data) // 2)
    data[i + 2] ^= 0xFF
    p = tmp_path / "t.mcap"
    p.write_bytes(bytes(data))
    with pytest.raises(FdiAuditError) as e:
        read_log(p, input_col="/a:u", output_col="/a:y")
    assert "damaged" in str(e.value) and "corrupt" in str(e.value)


# ------------------------------------------------------------------ defect 14: stray line

def bad_ros2(path: Path) -> Path:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("std_msgs/msg/Float64", "ros2msg", b"float64 data\nfoo/Bar: x y\n")
        cid = w.register_channel("/cmd", "cdr", sid)
        for k in range(5):
            w.add_message(cid, log_time=k * 10**7, publish_time=k * 10**7,
                          data=b"\x00\x01\x00\x00" + np.float64(k).tobytes())
        w.finish()
    return path


def test_defect_14_bad_ros2_schema_gives_one_clear_error(tmp_path, capfd):
    """Defect 14: mcap_ros2's schema parser printed "Error processing 'foo/Bar: x y' of ..."
    to stderr before our error, in analyze and in inspect. Now nothing else is printed and
    our one line names the bad schema line."""
    p = bad_ros2(tmp_path / "bad.mcap")
    for bulk in (False, True):
        with pytest.raises(LogReadError) as e:
            read_mcap(p, input_col="/cmd:data", output_col="/cmd:data", bulk=bulk)
        assert "foo/Bar: x y" in str(e.value) and "schema" in str(e.value)
    doc = inspect_log(p)
    assert "foo/Bar: x y" in doc["channels"][0]["note"]
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    res = runner.invoke(app, ["analyze", str(p), "--input", "/cmd:data", "--output",
                              "/cmd:data", "--registry", str(tmp_path / "r.sqlite")])
    assert res.exit_code == 1 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert res.stderr.startswith("fdi-audit: error:") and "Error processing" not in res.stderr
    res = runner.invoke(app, ["inspect", str(p)])
    assert res.exit_code == 0 and res.stderr == ""


# ------------------------------------------------------------------ defect 17: episodes

def episodes_json(path: Path, lengths=(1000, 500, 500), ts=0.02, repeat_at=None) -> Path:
    """One topic /servo {"u", "y"}, log_time restarting at 0 for each episode (sim time);
    ``repeat_at``: file position (0-based) of a message that repeats its predecessor's time."""
    s = simulate(parse_schedule(f"nominal:{sum(lengths) * ts}"), seed=5, snr_db=40)
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=8192)
        w.start()
        cid = w.register_channel("/servo", "json", 0)
        k = 0
        for n in lengths:
            for j in range(n):
                ns = round(j * ts * 1e9) if k != repeat_at else round((j - 1) * ts * 1e9)
                w.add_message(cid, log_time=ns, publish_time=ns, sequence=k,
                              data=json.dumps({"u": float(s.u[k]), "y": float(s.y[k])}).encode())
                k += 1
        w.finish()
    return path


def test_defect_17_restarting_timestamps_split_into_episodes(tmp_path):
    """Defect 17: log times restarting at 0 (three episodes) failed ("message 2 ... repeats",
    after sorting); now each episode is a piece, with a warning that says so."""
    p = episodes_json(tmp_path / "ep.mcap")
    log = read_log(p)
    assert log.pieces == [(0, 1000), (1000, 1500), (1500, 2000)]
    assert log.sample_time == pytest.approx(0.02)
    s = simulate(parse_schedule("nominal:40.0"), seed=5, snr_db=40)
    assert np.allclose(log.u, s.u[:2000]) and np.allclose(log.y, s.y[:2000])
    assert any("restart 2 time(s)" in w and "message 1001 on /servo" in w and
               "message 1501" in w and "3 episodes" in w for w in log.warnings), log.warnings
    assert np.all(np.diff(log.t) > 0)


def test_defect_17_sample_time_is_honoured(tmp_path):
    """Defect 17: --sample-time failed with the same error; now the messages of each episode
    are uniformly spaced at it, one piece per episode."""
    p = episodes_json(tmp_path / "ep.mcap")
    log = read_log(p, sample_time=0.05)
    assert log.sample_time == 0.05 and log.pieces == [(0, 1000), (1000, 1500), (1500, 2000)]
    assert np.allclose(np.diff(log.t[:1000]), 0.05)
    assert any("--sample-time 0.05" in w for w in log.warnings)


def test_defect_17_error_names_the_file_position(tmp_path):
    """Defect 17: a repeated timestamp was reported at its place after sorting ("message
    2"); it is the 1501st message of the topic in the file."""
    p = episodes_json(tmp_path / "ep.mcap", lengths=(1000, 1000), repeat_at=1500)
    with pytest.raises(LogDataError) as e:
        read_log(p)
    assert "message 1501 on /servo" in str(e.value) and "message 1500" in str(e.value)
    assert "--sample-time" in str(e.value)
    assert len(read_log(p, sample_time=0.02)) == 2000


def cartpole_ros2(path: Path, episodes=(400, 300, 300)) -> Path:
    """A multi-episode cart-pole-like ROS 2 log: /cmd (Float64) and /state (JointState,
    joints cart and pole), log_time and header stamps both in sim time, restarting at 0."""
    s = simulate(parse_schedule(f"nominal:{sum(episodes) * 0.02}"), seed=9, snr_db=40)
    with open(path, "wb") as f:
        w = Ros2Writer(f, chunk_size=16 * 1024)
        fl = w.register_msgdef("std_msgs/msg/Float64", "float64 data")
        js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        k = 0
        for n in episodes:
            for j in range(n):
                ns = j * 20_000_000
                w.write_message("/cmd", fl, {"data": float(s.u[k])}, log_time=ns, sequence=k)
                w.write_message("/state", js, {
                    "header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9},
                               "frame_id": "world"}, "name": ["cart", "pole"],
                    "position": [float(s.y[k]), 0.1], "velocity": [], "effort": []},
                    log_time=ns + 3_000_000, sequence=k)
                k += 1
        w.finish()
    return path


def test_defect_17_multi_episode_cartpole_log_is_analysed(tmp_path):
    """Defect 17: a multi-episode cart-pole log (two topics, sim time) could not be
    analysed at all; now it is, one piece per episode, with the warning on stderr."""
    p = cartpole_ros2(tmp_path / "cartpole.mcap")
    sel = dict(input_col="/cmd:data", output_col="/state:position[name=cart]")
    for time_col in ("t", "header"):
        log = read_log(p, time_col=time_col, **sel)
        assert len(log.pieces) == 3 and abs(len(log) - 1000) <= 6, (log.pieces, len(log))
        assert any("3 episodes" in w for w in log.warnings)
    res = runner.invoke(app, ["analyze", str(p), "--input", "/cmd:data", "--output",
                              "/state:position[name=cart]", "--registry",
                              str(tmp_path / "r.sqlite"), "--json"])
    assert res.exit_code == 0, res.output
    assert "3 episodes" in res.stderr
    assert json.loads(res.stdout)["logs"][0]["samples"] == len(read_log(p, **sel))


def test_defect_17_out_of_order_chunks_are_still_sorted(tmp_path):
    """Defect 17, what must not change: messages out of time order in the file, but not
    restarting (chunks written out of order, local disorder), are sorted as before."""
    t = np.arange(900) * 0.02
    order = np.r_[np.arange(300, 600), np.arange(0, 300), np.arange(600, 900)]
    order[700:707] = order[700:707][::-1]
    f = io.BytesIO()
    w = Writer(f, chunk_size=2048)
    w.start()
    cid = w.register_channel("/servo", "json", 0)
    for k in order.tolist():
        ns = round(t[k] * 1e9)
        w.add_message(cid, log_time=ns, publish_time=ns, data=json.dumps({"u": k, "y": k}).encode())
    w.finish()
    p = tmp_path / "o.mcap"
    p.write_bytes(f.getvalue())
    log = read_log(p)
    assert np.array_equal(log.u, np.arange(900)) and log.pieces == [(0, 900)]
    assert not log.warnings


# ------------------------------------------------------------------ defect 18: summary

def test_defect_18_channels_of_a_skipped_chunk_come_from_the_summary(tmp_path):
    """Defect 18: after a corrupt chunk 1 (which held the channel and schema records), the
    intact later chunks of that channel were dropped (a quarter of the messages kept, or
    "topic is not in" the file); the summary's channel and schema records serve now."""
    data = bytearray(json_log(tmp_path / "a.mcap", n=2000, chunk_size=8 * 1024))
    i = data.index(b'{"u": ', 200)  # inside chunk 1
    data[i:i + 6] = b'{"u":!'
    p = tmp_path / "b.mcap"
    p.write_bytes(bytes(data))
    for call in (lambda: read_log(p), lambda: read_log(p, input_col="/servo:u",
                                                       output_col="/servo:y"),
                 lambda: read_mcap(p, bulk=True)):
        log = call()
        assert 0.9 * 2000 < len(log) < 2000, len(log)
        assert any("chunk 1" in w and "corrupt" in w for w in log.warnings)
        assert np.allclose(log.u[-100:], np.sin(np.arange(1900, 2000) / 7))
    doc = inspect_log(p)
    assert doc["channels"][0]["topic"] == "/servo" and doc["channels"][0]["messages"] > 1800


def test_defect_18_messages_on_undefined_channels_are_not_dropped_silently(tmp_path):
    """Defect 18: without a summary to fall back on, messages whose channel is defined
    nowhere are counted in a warning instead of vanishing."""
    f = io.BytesIO()
    w = Writer(f, chunk_size=8 * 1024, compression=CompressionType.NONE,
               use_summary_offsets=False, repeat_channels=False, repeat_schemas=False)
    w.start()
    cid = w.register_channel("/servo", "json", 0)
    for k in range(2000):
        w.add_message(cid, log_time=k * 10**7, publish_time=k * 10**7,
                      data=json.dumps({"u": k % 5, "y": k}).encode())
    w.finish()
    data = bytearray(f.getvalue())
    i = data.index(b'{"u": ', 200)
    data[i:i + 6] = b'{"u":!'
    p = tmp_path / "n.mcap"
    p.write_bytes(bytes(data))
    with pytest.raises(LogReadError) as e:
        read_log(p)
    assert "damaged" in str(e.value) and "channels that the file does not define" in str(e.value)


def test_bad_trailing_magic_is_read_with_a_damage_warning(tmp_path):
    """Hostile suite, mcap/bad-trailing-magic: a file whose last bytes are not the MCAP
    magic was read as undamaged (exit 0, no warning). Every message is still read, and the
    damage is named, on every read path and in inspect."""
    data = json_log(tmp_path / "a.mcap")
    bad = tmp_path / "tail.mcap"
    bad.write_bytes(data[:-3] + b"XYZ")
    for log in (read_log(bad), stream_log(bad, NullSink)[0], read_mcap(bad, bulk=True)):
        assert len(log) == 600
        assert any("no MCAP magic after the footer" in w for w in log.warnings), log.warnings
    assert not read_log(tmp_path / "a.mcap").warnings
    doc = inspect_log(bad)
    assert doc["complete"] is False
