"""Streamed MCAP reading (mcap_stream) against the whole-file read (read_mcap + feed_log): the
same samples, pieces, times, warnings and errors on the layouts test_logs_mcap_bulk writes,
on jittered / gappy logs on two topics, on what the stream cannot prove (it reads whole
then), and the same segments and clusters through analyze on simulated logs with faults."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from fdi_audit.analysis import Selectors, analyze
from fdi_audit.config import load_config
from fdi_audit.errors import FdiAuditError
from fdi_audit.logs import mcap_reader, mcap_stream, read_log, stream_log, write_mcap
from fdi_audit.logs.mcap_stream import stream_mcap
from fdi_audit.report.json_report import analysis_to_json
from fdi_audit.sim import get_plant, parse_schedule, simulate

from test_logs_mcap_bulk import (LAYOUT_IDS, LAYOUTS, N, ROS2_SEL, json_source, relayout,
                                 ros2_source, signal)
from test_stream import Recorder, times

JSON_SEL = ("/servo:u", "/servo:y")
F64 = b"\x00\x01\x00\x00"  # CDR little endian header of a std_msgs/msg/Float64


def streamed(path, sel, time="t", **kw):
    """(LogData, recorder, passes) of stream_mcap in bulk."""
    passes = []
    log, rec = stream_mcap(path, lambda: passes.append(Recorder()) or passes[-1], time_col=time,
                           input_col=sel[0], output_col=sel[1], bulk=True, **kw)
    return log, rec, passes


def same_as_whole(path, sel, time="t", **kw):
    """Stream ``path`` and check it against the whole read; returns (log, passes)."""
    log, rec, passes = streamed(path, sel, time, **kw)
    whole = read_log(path, time_col=time, input_col=sel[0], output_col=sel[1], **kw)
    u, y = np.concatenate(rec.u), np.concatenate(rec.y)
    assert u.tobytes() == whole.u.tobytes() and y.tobytes() == whole.y.tobytes()
    assert rec.starts == [a for a, _ in whole.pieces] and rec.ends == [b for _, b in whole.pieces]
    assert (log.pieces, log.sample_time, log.t0, log.warnings, len(log), log.sha256) == \
        (whole.pieces, whole.sample_time, whole.t0, whole.warnings, len(whole), whole.sha256)
    if log.u is None:  # streamed: the timeline gives the same seconds
        k = np.arange(len(whole) + 2)
        keep = k if log.timeline.kept is None else np.r_[
            np.arange(log.timeline.kept_from), log.timeline.kept, len(whole), len(whole) + 1]
        assert np.array_equal(log.seconds(keep), whole.seconds(keep))
        for side in ("output", "input"):
            a, b = log.jitter[side], whole.jitter[side]
            assert a["median_step"] == b["median_step"]
            assert a["max_dev"] == pytest.approx(b["max_dev"], rel=1e-9, abs=1e-15)
            assert a["std"] == pytest.approx(b["std"], rel=1e-9, abs=1e-15)
    else:
        assert log.jitter == whole.jitter
    return log, passes


@pytest.fixture(scope="module")
def sources():
    return {"ros2": ros2_source(), "json": json_source()}


@pytest.mark.parametrize("layout", LAYOUTS, ids=LAYOUT_IDS)
@pytest.mark.parametrize("kind", ["ros2", "json"])
def test_streamed_equals_whole_on_every_layout(sources, tmp_path, monkeypatch, kind, layout):
    """Chunked or not, zstd / lz4 / none, with or without summary and indexes, JointState
    name selection and an unselected topic interleaved: streamed in one pass, many blocks."""
    monkeypatch.setattr(mcap_stream, "BLOCK", 97)
    p = tmp_path / "a.mcap"
    p.write_bytes(relayout(sources[kind], **layout))
    sel = ROS2_SEL if kind == "ros2" else JSON_SEL
    log, passes = same_as_whole(p, sel)
    assert log.u is None and len(passes) == 1 and len(log) == N


@pytest.mark.parametrize("time", ["t", "log_time", "publish_time", "header"])
def test_time_bases_and_what_cannot_be_streamed(tmp_path, time):
    """ROS 2 with u and y at other times (y 3 ms late; header.stamp / publish_time differ
    between the topics), chunks out of time order, JSON with a time field: the stream reads
    whole where it cannot prove the order or the pairing; same result either way."""
    late = tmp_path / "late.mcap"
    late.write_bytes(relayout(ros2_source(late_ns=3_000_000), junk=True))
    log, _ = same_as_whole(late, ROS2_SEL, time)
    assert (log.u is None) == (time == "header")  # the stamps are shared, the log times not
    rev = tmp_path / "rev.mcap"
    rev.write_bytes(relayout(ros2_source(), reverse_halves=True))
    assert same_as_whole(rev, ROS2_SEL, time)[0].u is not None
    pj = tmp_path / "j.mcap"
    pj.write_bytes(relayout(json_source(), junk=True))
    for t in {time, "/servo:t"} - {"header"}:
        log, _ = same_as_whole(pj, JSON_SEL, t)
        assert log.u is None
    with pytest.raises(FdiAuditError) as whole:
        read_log(pj, time_col="header", input_col=JSON_SEL[0], output_col=JSON_SEL[1])
    with pytest.raises(FdiAuditError) as stream:
        streamed(pj, JSON_SEL, "header")
    assert str(stream.value) == str(whole.value)


def two_topic_log(path, t, u, y, *, shuffle=0, grouped=1, chunk_size=8192, seed=0, cdr=True):
    """u on /u and y on /y as std_msgs/msg/Float64 (or JSON {"data": x} if not ``cdr``) at
    times ``t`` [s] (both topics), zstd;
    ``shuffle``: messages written in an order shuffled within windows of that many samples
    (out of order within and across chunks); ``grouped``: in windows of that many samples,
    all u messages before the y messages (u ahead of y)."""
    order = np.arange(len(t))
    if shuffle:
        rng = np.random.default_rng(seed)
        for a in range(0, len(t), shuffle):
            order[a:a + shuffle] = rng.permutation(order[a:a + shuffle])
    w = Writer(open(path, "wb"), compression=CompressionType.ZSTD, chunk_size=chunk_size)
    w.start(profile="ros2", library="test")
    enc = "cdr" if cdr else "json"
    sid = w.register_schema("std_msgs/msg/Float64", "ros2msg" if cdr else "jsonschema",
                            b"float64 data" if cdr else b"{}")
    cu, cy = w.register_channel("/u", enc, sid), w.register_channel("/y", enc, sid)
    for a in range(0, len(t), grouped):
        for cid, v in ((cu, u), (cy, y)):
            for k in order[a:a + grouped].tolist():
                ns = round(t[k] * 1e9)
                data = F64 + np.float64(v[k]).tobytes() if cdr else \
                    json.dumps({"data": float(v[k])}).encode()
                w.add_message(cid, log_time=ns, publish_time=ns, data=data)
    w.finish()
    return path


@pytest.mark.parametrize("kind", ["clean", "gaps", "jitter", "big-jitter", "jitter+gaps"])
def test_two_topics_jitter_gaps_and_local_disorder(tmp_path, monkeypatch, kind):
    """Shared timestamps on two topics, written out of order within 7-sample windows: gaps
    split pieces across blocks, jitter is used as recorded or resampled (a second pass when
    the first block's plan does not hold), as the whole read aligns them."""
    monkeypatch.setattr(mcap_stream, "BLOCK", 300)
    rng = np.random.default_rng(len(kind))
    n = 3000
    t = times(kind, n, rng)
    u, y = rng.standard_normal(n), np.cumsum(rng.standard_normal(n))
    p = two_topic_log(tmp_path / "two.mcap", t, u, y, shuffle=7)
    log, passes = same_as_whole(p, ("/u:data", "/y:data"))
    assert log.u is None and len(passes) <= 2


def test_lookahead_and_rate_mismatch_read_whole(tmp_path, monkeypatch):
    """A signal held back longer than LOOKAHEAD (u written 400 samples ahead of y), samples
    out of order by more than a chunk, or input and output at other rates: read whole, with
    the whole read's result."""
    n = 2000
    t = np.arange(n) * 0.02
    u, y = signal(n)
    p = two_topic_log(tmp_path / "s.mcap", t, u, y, shuffle=400, chunk_size=2048)
    assert same_as_whole(p, ("/u:data", "/y:data"))[0].u is not None
    p = two_topic_log(tmp_path / "d.mcap", t, u, y, grouped=400, chunk_size=2048)
    assert same_as_whole(p, ("/u:data", "/y:data"))[0].u is None
    monkeypatch.setattr(mcap_stream, "LOOKAHEAD", 50)
    assert same_as_whole(p, ("/u:data", "/y:data"))[0].u is not None
    monkeypatch.undo()
    f = io.BytesIO()
    w = Writer(f, chunk_size=4096)
    w.start()
    sid = w.register_schema("std_msgs/msg/Float64", "ros2msg", b"float64 data")
    cu, cy = w.register_channel("/u", "cdr", sid), w.register_channel("/y", "cdr", sid)
    for k in range(n):  # u at 25 Hz, y at 50 Hz
        ns = k * 20_000_000
        if k % 2 == 0:
            w.add_message(cu, log_time=ns, publish_time=ns, data=F64 + np.float64(u[k]).tobytes())
        w.add_message(cy, log_time=ns, publish_time=ns, data=F64 + np.float64(y[k]).tobytes())
    w.finish()
    (tmp_path / "rates.mcap").write_bytes(f.getvalue())
    log, _ = same_as_whole(tmp_path / "rates.mcap", ("/u:data", "/y:data"))
    assert log.u is not None and len(log) == n - 1  # the last u is at sample n - 2


@pytest.mark.parametrize("cut", [0.4, 0.999])
def test_damaged_files_and_late_errors_as_the_whole_read(tmp_path, cut):
    data = relayout(json_source(), chunk_size=2048)
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: int(cut * len(data))])
    log, _ = same_as_whole(p, JSON_SEL)
    assert log.u is not None and any("truncated" in w or "footer" in w for w in log.warnings)

    def payload(k, u, y):  # message 1201 holds a string: an error after streamed blocks
        return json.dumps({"u": u, "y": y if k != 1200 else "x"}).encode()

    p.write_bytes(relayout(json_source(payload=payload), chunk_size=2048))
    with pytest.raises(FdiAuditError) as whole:
        read_log(p, input_col=JSON_SEL[0], output_col=JSON_SEL[1])
    with pytest.raises(FdiAuditError) as stream:
        streamed(p, JSON_SEL)
    assert str(stream.value) == str(whole.value) and "message 1201" in str(whole.value)


def test_small_files_are_read_whole_unless_asked(tmp_path):
    p = tmp_path / "s.mcap"
    write_mcap(p, np.arange(500) * 0.02, np.arange(500) % 3, np.arange(500) * 0.5)
    log, rec = stream_log(p, Recorder)
    assert log.u is not None  # under BULK_MIN_BYTES: loading the kernels costs more
    log, passes = same_as_whole(p, JSON_SEL)
    assert log.u is None


def servo_mcap(tmp_path, name, seed, schedule, *, cdr=True, gaps=False, jitter=0.0):
    plant = get_plant("servo")
    r = simulate(parse_schedule(schedule, plant), seed=seed, sample_time=0.02, snr_db=40)
    t = r.t + 3.0
    if gaps:
        t[len(t) // 2:] += 1.0
    t = t + jitter * np.random.default_rng(seed).uniform(-1, 1, len(t))
    return str(two_topic_log(tmp_path / name, t, r.u, r.y, shuffle=3, cdr=cdr))


def test_streamed_analysis_equals_whole_array_analysis(tmp_path, monkeypatch):
    """Simulated servo logs with faults on two topics (JSON or ROS 2), a gap, jitter used as
    recorded and resampled: the same segments, decisions and clusters streamed as from the
    whole arrays."""
    paths = [servo_mcap(tmp_path, "a.mcap", 5, "nominal:30,a:30,c:30", gaps=True, cdr=False),
             servo_mcap(tmp_path, "b.mcap", 6, "c:30,nominal:30,b:30", jitter=0.008),
             servo_mcap(tmp_path, "c.mcap", 7, "b:30,a:30,nominal:30", jitter=0.002)]
    cfg = load_config(None, "default")
    sel = Selectors(input="/u:data", output="/y:data")
    whole = analysis_to_json(analyze(paths, cfg, sel, arrays=True))
    monkeypatch.setattr(mcap_reader, "BULK_MIN_BYTES", 0)
    monkeypatch.setattr(mcap_stream, "BLOCK", 1009)
    got = analyze(paths, cfg, sel)
    assert all(r.log.u is None for r in got.logs)
    assert analysis_to_json(got) == whole
    assert len(whole["logs"][0]["pieces"]) == 2 and len(whole["clusters"]) >= 3
