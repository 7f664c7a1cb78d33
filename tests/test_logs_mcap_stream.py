"""Streamed MCAP reading (mcap_stream) against the whole-file read (read_mcap + feed_log): the
same samples, pieces, times, warnings and errors on the layouts test_logs_mcap_bulk writes,
on jittered / gappy logs on two topics, on what the stream cannot prove (it reads whole
then), and the same segments and clusters through analyze on simulated logs with faults."""

from __future__ import annotations

import io
import json

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType, Writer

from fdi_audit.analysis import Selectors, analyze
from fdi_audit.config import load_config
from fdi_audit.errors import FdiAuditError
from fdi_audit.logs import mcap_reader, mcap_stream, read_log, stream_log, write_mcap
from fdi_audit.logs.align import align as product_align, log_of, stream_aligned
from fdi_audit.logs.mcap_stream import stream_mcap
from fdi_audit.report.json_report import analysis_to_json
from fdi_audit.sim import get_plant, parse_schedule, simulate

from test_logs_mcap_bulk import (JSON_SEL, LAYOUT_IDS, LAYOUTS, N, ROS2_SEL, json_source, relayout,
                                 ros2_source, signal, sources)  # noqa: F401 (sources: a fixture)
from oracle.align import align
from test_stream import Recorder, times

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
        assert np.array_equal(log.seconds(k), whole.seconds(k))
        for side in ("output", "input"):
            a, b = log.jitter[side], whole.jitter[side]
            assert a["median_step"] == b["median_step"]
            assert a["max_dev"] == pytest.approx(b["max_dev"], rel=1e-9, abs=1e-15)
            assert a["std"] == pytest.approx(b["std"], rel=1e-9, abs=1e-15)
    else:
        assert log.jitter == whole.jitter
    return log, passes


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
def test_time_bases_and_chunks_out_of_order(tmp_path, time):
    """ROS 2 with y 3 ms late (log times differ, the header stamps not; publish_time differs
    by 4 ns), metadata between chunks; JSON with a time field: streamed, as the whole read;
    chunks out of time order: read whole."""
    late = tmp_path / "late.mcap"
    late.write_bytes(relayout(ros2_source(late_ns=3_000_000), junk=True))
    log, _ = same_as_whole(late, ROS2_SEL, time)
    assert log.u is None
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


def two_topic_log(path, t, u, y, *, shuffle=0, grouped=1, chunk_size=8192, seed=0, cdr=True,
                  ty=None):
    """u on /u and y on /y as std_msgs/msg/Float64 (or JSON {"data": x} if not ``cdr``) at
    times ``t`` [s] (y at ``ty`` if given, same length), zstd; ``shuffle``: messages written
    in an order shuffled within windows of that many samples (out of order within and
    across chunks); ``grouped``: in windows of that many samples, all u messages before the
    y messages (u ahead of y)."""
    ty = t if ty is None else ty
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
        for cid, v, tv in ((cu, u, t), (cy, y, ty)):
            for k in order[a:a + grouped].tolist():
                ns = round(tv[k] * 1e9)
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


@pytest.mark.parametrize("kind", ["clean", "gaps", "jitter", "big-jitter", "jitter+gaps"])
@pytest.mark.parametrize("lag", [0.0031, -0.0117])
def test_two_topics_at_their_own_times(tmp_path, monkeypatch, kind, lag):
    """y ``lag`` s after (or before) u, each with its own jitter, gaps in y only or in both,
    local disorder: resampled onto align's grid (ZOH u, interpolated y) block by block."""
    monkeypatch.setattr(mcap_stream, "BLOCK", 211)
    rng = np.random.default_rng(len(kind) + 7)
    n = 3000
    tu = times(kind, n, rng)
    ty = times(kind if lag > 0 else "jitter", n, rng) + lag + 0.02  # no gaps in y if lag < 0
    u, y = rng.standard_normal(n), np.cumsum(rng.standard_normal(n))
    p = two_topic_log(tmp_path / "own.mcap", tu, u, y, ty=ty, shuffle=5)
    log, passes = same_as_whole(p, ("/u:data", "/y:data"))
    assert log.u is None and len(passes) == 2  # the pass that found u, y apart, then aligned


def own_times(rng, n, offset):
    """n timestamps [s], 20 ms apart with jitter of up to 30 %, a few gaps of 2-6 steps."""
    d = 0.02 * (1 + rng.uniform(-0.3, 0.3, n))
    d[rng.integers(0, n, 3)] *= rng.uniform(2, 6, 3)
    return offset + np.cumsum(d)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40))
def test_pair_aligner_equals_align_for_any_blocks(seed, splits):
    """Random own times of u and y (jitter, gaps in either), cut into blocks anywhere
    (either side of a block may be empty): the samples, pieces and warnings of ``align``."""
    rng = np.random.default_rng(seed)
    nu, ny = rng.integers(20, 400, 2)
    tu, ty = own_times(rng, nu, 0.0), own_times(rng, ny, rng.uniform(-0.05, 0.05))
    base = min(tu[0], ty[0])
    tu, ty = tu - base, ty - base  # seconds since the first sample, as the readers give
    u, y = rng.standard_normal(nu), rng.standard_normal(ny)
    try:
        whole = align(tu, u, ty, y)
    except FdiAuditError:
        return  # no overlap: the whole read's error

    def blocks():
        cu, cy = (np.sort(rng.integers(0, n + 1, splits)) for n in (nu, ny))
        for a, b, c, d in zip(np.r_[0, cu], np.r_[cu, nu], np.r_[0, cy], np.r_[cy, ny]):
            yield tu[a:b], u[a:b], ty[c:d], y[c:d]

    one = product_align(Path("the log"), tu, u, ty, y, 0.0)  # the whole log: one block
    assert one.u.tobytes() == whole.u.tobytes() and one.y.tobytes() == whole.y.tobytes()
    assert one.t.tobytes() == (whole.t - whole.t[0]).tobytes() and one.jitter == whole.jitter
    assert (one.pieces, one.sample_time, one.warnings) == \
        (whole.pieces, whole.sample_time, whole.warnings)
    s = stream_aligned(blocks, Recorder, shared=False)
    log = log_of(Path("the log"), s, 0.0)
    assert log.sample_time == whole.sample_time and log.pieces == whole.pieces
    assert np.concatenate(s.sink.u).tobytes() == whole.u.tobytes()
    assert np.concatenate(s.sink.y).tobytes() == whole.y.tobytes()
    k = np.arange(len(whole.t))
    assert np.array_equal(log.seconds(k), whole.t - whole.t[0])  # as LogData.t, bitwise
    assert log.warnings == whole.warnings and log.t0 == whole.t[0]
    for side in ("output", "input"):
        assert log.jitter[side]["median_step"] == whole.jitter[side]["median_step"]
        assert log.jitter[side]["max_dev"] == pytest.approx(whole.jitter[side]["max_dev"], rel=1e-9)


def test_lookahead_disorder_and_other_rates(tmp_path, monkeypatch):
    """A signal held back longer than LOOKAHEAD (u written 400 samples ahead of y) or samples
    out of order by more than a chunk: read whole; input and output at other rates:
    streamed; the whole read's result in each case."""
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
    assert log.u is None and len(log) == n - 1  # the last u is at sample n - 2


@pytest.mark.parametrize("cut", [0.4, 0.999])
def test_damaged_files_and_late_errors_as_the_whole_read(tmp_path, cut):
    data = relayout(json_source(), chunk_size=2048)
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: int(cut * len(data))])
    log, _ = same_as_whole(p, JSON_SEL)  # streamed in the one pass that salvages it
    assert log.u is None and any("truncated" in w or "footer" in w for w in log.warnings)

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
    assert log.u is not None  # under BULK_MIN_BYTES: read whole
    log, passes = same_as_whole(p, JSON_SEL)
    assert log.u is None


def servo_mcap(tmp_path, name, seed, schedule, *, cdr=True, gaps=False, jitter=0.0, lag=None):
    plant = get_plant("servo")
    r = simulate(parse_schedule(schedule, plant), seed=seed, sample_time=0.02, snr_db=40)
    t = r.t + 3.0
    if gaps:
        t[len(t) // 2:] += 1.0
    t = t + jitter * np.random.default_rng(seed).uniform(-1, 1, len(t))
    ty = None if lag is None else t + lag
    return str(two_topic_log(tmp_path / name, t, r.u, r.y, shuffle=3, cdr=cdr, ty=ty))


def test_streamed_analysis_equals_whole_array_analysis(tmp_path, monkeypatch):
    """Simulated servo logs with faults on two topics (JSON or ROS 2), a gap, jitter used as
    recorded and resampled, y 7 ms after u: the same segments, decisions and clusters
    streamed as from the whole arrays."""
    paths = [servo_mcap(tmp_path, "a.mcap", 5, "nominal:30,a:30,c:30", gaps=True, cdr=False),
             servo_mcap(tmp_path, "b.mcap", 6, "c:30,nominal:30,b:30", jitter=0.008),
             servo_mcap(tmp_path, "c.mcap", 7, "b:30,a:30,nominal:30", jitter=0.002),
             servo_mcap(tmp_path, "d.mcap", 8, "a:30,nominal:30", lag=0.007)]
    cfg = load_config(None, "default")
    sel = Selectors(input="/u:data", output="/y:data")
    whole = analysis_to_json(analyze(paths, cfg, sel, arrays=True))
    monkeypatch.setattr(mcap_reader, "BULK_MIN_BYTES", 0)
    monkeypatch.setattr(mcap_stream, "BLOCK", 1009)
    got = analyze(paths, cfg, sel)
    assert all(r.log.u is None for r in got.logs)
    assert analysis_to_json(got) == whole
    assert len(whole["logs"][0]["pieces"]) == 2 and len(whole["clusters"]) >= 3


def test_stored_run_reports_the_same_seconds(tmp_path, monkeypatch):
    """A log analysed before is read again and its stored segments reported: off-grid
    samples used as recorded keep their own seconds."""
    from fdi_audit.registry import Registry
    from fdi_audit.registry.persist import analyze_with_registry

    monkeypatch.setattr(mcap_reader, "BULK_MIN_BYTES", 0)
    path = servo_mcap(tmp_path, "c.mcap", 7, "b:30,a:30", jitter=0.002)
    cfg, sel = load_config(None, "default"), Selectors(input="/u:data", output="/y:data")
    with Registry(str(tmp_path / "reg.sqlite")) as reg:
        first = analysis_to_json(analyze_with_registry([path], cfg, reg, selectors=sel))
        again = analyze_with_registry([path], cfg, reg, selectors=sel)
    assert again.logs[0].stored and again.logs[0].log.timeline.off_grid is not None
    times = lambda doc: [(s["start"], s["end"], s["t_start"], s["t_end"], s["t_detected"])  # noqa: E731
                         for s in doc["logs"][0]["segments"]]
    assert times(analysis_to_json(again)) == times(first) and len(times(first)) > 2
