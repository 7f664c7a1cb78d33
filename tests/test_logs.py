"""Log readers and writers on real files (CSV text, MCAP via the mcap package)."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from fdi_audit.errors import (FdiAuditError, LogDataError, LogReadError, LogWriteError,
                              SelectorError)
from fdi_audit.logs import LogData, read_log, write_csv, write_log, write_mcap, write_truth


def signals(n=500, ts=0.02, seed=0):
    rng = np.random.default_rng(seed)
    return np.arange(n) * ts, rng.normal(size=n), rng.normal(size=n) * 1e-7 + 3.0


def csv_file(tmp_path, text, name="run.csv"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def raises(cls, path, *words, **kw):
    with pytest.raises(cls) as info:
        read_log(path, **kw)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w.lower() in msg.lower(), msg
    return msg


def json_mcap(path, messages, *, topic="/servo", encoding="json", log_times=None):
    """Write dict messages on one channel; log_time = 10 ms steps unless given."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        cid = w.register_channel(topic, encoding, sid)
        for k, m in enumerate(messages):
            ns = log_times[k] if log_times is not None else k * 10_000_000
            data = m if isinstance(m, bytes) else json.dumps(m).encode()
            w.add_message(cid, log_time=ns, data=data, publish_time=ns)
        w.finish()
    return path


# ---------------------------------------------------------------- round trips

def test_csv_round_trip_exact(tmp_path):
    t, u, y = signals()
    p = tmp_path / "run.csv"
    write_csv(p, t, u, y)
    assert p.read_text().splitlines()[0] == "t,u,y"
    log = read_log(p)
    assert isinstance(log, LogData)
    assert np.array_equal(log.t, t) and np.array_equal(log.u, u) and np.array_equal(log.y, y)
    assert log.t.dtype == log.u.dtype == log.y.dtype == np.float64
    assert log.sample_time == pytest.approx(0.02) and log.t0 == 0.0 and log.path == str(p)


def test_mcap_round_trip_exact(tmp_path):
    n = 400
    t = np.arange(n) * 20_000_000 / 1e9  # exactly representable in ns
    _, u, y = signals(n)
    p = tmp_path / "run.mcap"
    write_mcap(p, t, u, y)
    log = read_log(p)
    assert np.array_equal(log.t, t) and np.array_equal(log.u, u) and np.array_equal(log.y, y)
    assert log.sample_time == pytest.approx(0.02)
    # any t: round trip to the nanosecond
    t2, _, _ = signals(n)
    write_mcap(p, t2 + 5.0, u, y, topic="/bench")
    log = read_log(p)
    assert np.max(np.abs(log.t - t2)) < 1e-9 and log.t0 == pytest.approx(5.0)
    assert np.array_equal(log.u, u)


def test_mcap_structure(tmp_path):
    from mcap.reader import make_reader

    t, u, y = signals(50)
    p = tmp_path / "run.mcap"
    write_mcap(p, t, u, y)
    with open(p, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        assert s is not None and s.chunk_indexes
        (ch,) = s.channels.values()
        assert ch.topic == "/servo" and ch.message_encoding == "json"
        sch = s.schemas[ch.schema_id]
        assert sch.encoding == "jsonschema"
        assert json.loads(sch.data)["properties"] == {"u": {"type": "number"},
                                                     "y": {"type": "number"}}
        msgs = list(r.iter_messages(topics=["/servo"]))
    assert len(msgs) == 50
    _, _, m = msgs[3]
    assert json.loads(m.data) == {"u": u[3], "y": y[3]}
    assert m.log_time == m.publish_time == round(t[3] * 1e9)


def test_sha256_matches_file_bytes(tmp_path):
    t, u, y = signals(100)
    for name, write in (("a.csv", write_csv), ("a.mcap", write_mcap)):
        p = tmp_path / name
        write(p, t, u, y)
        assert read_log(p).sha256 == hashlib.sha256(p.read_bytes()).hexdigest()


def test_write_log_by_suffix(tmp_path):
    t, u, y = signals(20)
    for name in ("a.csv", "a.mcap"):
        write_log(tmp_path / name, t, u, y)
        assert np.array_equal(read_log(tmp_path / name).u, u)
    with pytest.raises(LogWriteError, match="csv or .mcap"):
        write_log(tmp_path / "a.parquet", t, u, y)
    with pytest.raises(LogWriteError, match="cannot write"):
        write_csv(tmp_path / "missing" / "a.csv", t, u, y)


def test_write_truth(tmp_path):
    truth = {"schema": "x", "b": [1, 2], "a": np.float64(0.5)}
    out = write_truth(tmp_path / "run.csv", truth)
    assert out == tmp_path / "run.truth.json"
    text = out.read_text()
    assert list(json.loads(text)) == ["schema", "b", "a"] and json.loads(text)["a"] == 0.5
    assert text.startswith('{\n  "schema"')


# ---------------------------------------------------------------- time handling

@pytest.mark.parametrize("unit,scale", [("s", 1), ("ms", 1e3), ("us", 1e6), ("ns", 1e9)])
def test_csv_time_units(tmp_path, unit, scale):
    rows = "\n".join(f"{(100 + k) * 0.01 * scale!r},{k},{2 * k}" for k in range(50))
    p = csv_file(tmp_path, "t,u,y\n" + rows + "\n")
    log = read_log(p, time_unit=unit)
    assert log.t[0] == 0.0
    assert log.sample_time == pytest.approx(0.01, rel=1e-9)
    assert log.t0 == pytest.approx(1.0, rel=1e-9)
    assert np.allclose(log.t, np.arange(50) * 0.01, rtol=0, atol=1e-9)


def test_mcap_time_field_and_units(tmp_path):
    msgs = [{"u": k, "y": -k, "stamp": 5000 + 20 * k} for k in range(30)]
    p = json_mcap(tmp_path / "run.mcap", msgs)
    log = read_log(p, time_col="stamp", time_unit="ms")
    assert log.sample_time == pytest.approx(0.02) and log.t0 == pytest.approx(5.0)
    log = read_log(p)  # 't' is not a field: falls back to log_time (10 ms steps)
    assert log.sample_time == pytest.approx(0.01) and log.t0 == 0.0
    log = read_log(p, time_col=None)
    assert log.sample_time == pytest.approx(0.01)


def test_no_time_column_with_sample_time(tmp_path):
    p = csv_file(tmp_path, "u,y\n1,2\n3,4\n5,6\n")
    log = read_log(p, time_col=None, sample_time=0.5)
    assert np.array_equal(log.t, [0.0, 0.5, 1.0]) and log.sample_time == 0.5
    assert np.array_equal(log.u, [1, 3, 5]) and np.array_equal(log.y, [2, 4, 6])
    # the default time_col 't' absent: sample_time is used
    assert np.array_equal(read_log(p, sample_time=0.5).t, log.t)
    raises(LogDataError, p, "no time column", "--sample-time", time_col=None)
    raises(SelectorError, p, "'t'", "available columns: u, y", "--time")


def test_sample_time_wins_over_time_column(tmp_path):
    p = csv_file(tmp_path, "t,u,y\n10,1,1\n10.5,2,2\n13,3,3\n13,4,4\n")  # irregular + dup
    log = read_log(p, sample_time=0.1)
    assert np.allclose(log.t, [0, 0.1, 0.2, 0.3]) and log.sample_time == 0.1 and log.t0 == 10.0


def test_delimiters_comments_and_column_selection(tmp_path):
    body = "# exported by bench\n\ntime;cmd;pos\n# comment\n0;1;2\n0.1;3;4\n\n0.2;5;6\n"
    p = csv_file(tmp_path, body)
    log = read_log(p, time_col="time", input_col="cmd", output_col="pos")
    assert np.array_equal(log.u, [1, 3, 5]) and np.array_equal(log.y, [2, 4, 6])
    p = csv_file(tmp_path, body.replace(";", "\t"), "run.tsv")
    assert np.array_equal(read_log(p, time_col="time", input_col="cmd", output_col="pos").y,
                          [2, 4, 6])
    p = csv_file(tmp_path, "\ufeff t , u , y \r\n0,1,2\r\n1,3,4\r\n", "run.txt")
    assert np.array_equal(read_log(p).u, [1, 3])


# ---------------------------------------------------------------- bad input

def test_missing_file_and_directory(tmp_path):
    raises(LogReadError, tmp_path / "nope.csv", "not found")
    raises(LogReadError, tmp_path, "directory")


def test_unknown_format_and_not_a_log(tmp_path):
    p = tmp_path / "blob.bin"
    p.write_bytes(np.random.default_rng(0).bytes(1000))
    raises(LogReadError, p, "unknown log format", "csv", "mcap")
    p = tmp_path / "blob.mcap"
    p.write_bytes(b"hello, world\n")
    raises(LogReadError, p, "not an mcap file")
    p = tmp_path / "bin.csv"
    p.write_bytes(b"\xff\xfe\x00\x81" * 50)
    raises(LogReadError, p, "utf-8")


def test_truncated_mcap(tmp_path):
    t, u, y = signals(3000)
    p = tmp_path / "run.mcap"
    write_mcap(p, t, u, y)
    data = p.read_bytes()
    for cut in (9, 100, len(data) // 2, len(data) - 10):
        p.write_bytes(data[:cut])
        try:  # one chunk: a cut inside it loses every message; a cut in the summary none
            log = read_log(p)
        except (LogReadError, LogDataError) as e:
            assert "\n" not in str(e)
            continue
        assert len(log) == 3000 and any("truncated" in w or "footer" in w for w in log.warnings)


def test_bad_time_unit_and_sample_time(tmp_path):
    t, u, y = signals(10)
    p = tmp_path / "run.csv"
    write_csv(p, t, u, y)
    raises(LogReadError, p, "unknown time unit", "'min'", "s, ms, us, ns", time_unit="min")
    for bad in (0, -1, float("nan")):
        raises(LogReadError, p, "--sample-time", sample_time=bad)


def test_missing_column(tmp_path):
    p = csv_file(tmp_path, "t,cmd,pos\n0,1,2\n")
    msg = raises(SelectorError, p, "column 'u' not found in run.csv", "t, cmd, pos", "--input")
    assert "available columns" in msg
    raises(SelectorError, p, "column 'y'", "--output", input_col="cmd")
    p = csv_file(tmp_path, "t,u,u,y\n0,1,2,3\n")
    raises(SelectorError, p, "'u'", "2 times", "rename")


@pytest.mark.parametrize("text,words", [
    ("", ["empty", "header"]),
    ("# only a comment\n\n", ["empty"]),
    ("t,u,y\n", ["no data rows"]),
    ("t,u,y\n0,1,2\n0.1,abc,2\n", ["column 'u'", "non-numeric", "'abc'", "data row 2", "line 3"]),
    ("t,u,y\n0,1,2\n0.1,,2\n", ["column 'u'", "empty", "data row 2"]),
    ("t,u,y\n0,1,2\n0.1,1\n", ["data row 2", "2 fields", "header has 3"]),
    ("t,u,y\n0,1,2\n0.1,nan,2\n", ["column 'u'", "nan", "data row 2"]),
    ("t,u,y\n0,1,2\n0.1,1,inf\n", ["column 'y'", "inf", "data row 2"]),
    ("t,u,y\n0,1,2\nnan,1,2\n0.2,1,2\n", ["time column 't'", "nan", "data row 2"]),
    ("t,u,y\n0,1,2\n0.1,1,2\n0.1,1,2\n", ["data row 3", "repeats the previous", "strictly"]),
    ("t,u,y\n0,1,2\n0.1,1,2\n0.05,1,2\n", ["data row 3", "goes back in time", "--sample-time"]),
    ("t,u,y\n0,1,2\n", ["only 1 sample", "--sample-time"]),
])
def test_bad_csv_data(tmp_path, text, words):
    raises(LogDataError, csv_file(tmp_path, text), *words)


def test_csv_without_header(tmp_path):
    raises(LogReadError, csv_file(tmp_path, "0,1,2\n1,2,3\n"), "no header row", "t,u,y")


def test_mcap_selectors(tmp_path):
    p = json_mcap(tmp_path / "run.mcap", [{"cmd": k, "pos": k} for k in range(5)])
    raises(SelectorError, p, "'u'", "/servo:cmd", "/servo:pos", "--input TOPIC:FIELD")
    raises(SelectorError, p, "'y'", "/servo:cmd", "--output TOPIC:FIELD", input_col="cmd")
    log = read_log(p, input_col="cmd", output_col="/servo:pos")
    assert np.array_equal(log.u, np.arange(5))
    raises(SelectorError, p, "topic /a", "not in", "/servo:cmd", input_col="/a:cmd",
           output_col="/servo:pos")
    raises(SelectorError, p, "/servo:stamp", "not found", "--time", input_col="cmd",
           output_col="pos", time_col="/servo:stamp")


def test_mcap_ambiguous_topics(tmp_path):
    p = tmp_path / "two.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        a = w.register_channel("/a", "json", 0)
        b = w.register_channel("/b", "json", 0)
        c = w.register_channel("/img", "cdr", 0)
        for k in range(5):
            for cid in (a, b):
                w.add_message(cid, k * 1000, json.dumps({"u": k, "y": k}).encode(), k * 1000)
            w.add_message(c, k * 1000, b"\x00\x01", k * 1000)
        w.finish()
    raises(SelectorError, p, "several topics", "/a, /b", "--input /a:u")
    assert read_log(p, input_col="/b:u").sample_time == pytest.approx(1e-6)


def test_mcap_bad_messages(tmp_path):
    p = json_mcap(tmp_path / "a.mcap", [{"u": 1, "y": 2}, {"u": "x", "y": 2}])
    raises(LogDataError, p, "field 'u'", "message 2 on /servo", "not a float64 number")
    p = json_mcap(tmp_path / "b.mcap", [{"u": 1, "y": 2}, {"u": 1}])
    raises(LogDataError, p, "message 2", "'y'", "missing")
    p = json_mcap(tmp_path / "c.mcap", [{"u": 1, "y": 2}, b"{not json"])
    raises(LogReadError, p, "not valid json")
    p = json_mcap(tmp_path / "d.mcap", [{"u": 1, "y": 2}, {"u": 1e999, "y": 2}])
    raises(LogDataError, p, "field 'u'", "inf", "message 2")
    p = json_mcap(tmp_path / "e.mcap", [{"u": 1, "y": 2}] * 3, log_times=[0, 5, 5])
    raises(LogDataError, p, "log_time", "message 3", "repeats")
    p = json_mcap(tmp_path / "f.mcap", [{"u": 1, "y": 2}] * 3, encoding="cdr")
    raises(LogReadError, p, "/servo", "can be decoded", "cdr")
    p = json_mcap(tmp_path / "g.mcap", [])
    raises(LogDataError, p, "no messages")


# ---------------------------------------------------------------- property

_ALPHABET = list("tuy0123456789.,;\t\n\r#-+eE nainf\"x") + ["\x00", "\u00e9"]
CSVISH = st.text(alphabet=st.sampled_from(_ALPHABET), max_size=300)


@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.one_of(st.text(max_size=300), CSVISH, CSVISH.map(lambda s: "t,u,y\n" + s)),
       sample_time=st.sampled_from([None, 0.01]), time_col=st.sampled_from(["t", None]))
def test_arbitrary_text_never_crashes(tmp_path, body, sample_time, time_col):
    p = tmp_path / "fuzz.csv"
    p.write_text(body, encoding="utf-8", errors="surrogatepass")
    try:
        log = read_log(p, sample_time=sample_time, time_col=time_col)
    except FdiAuditError as e:
        assert "\n" not in str(e) and str(e)
        return
    n = len(log.t)
    assert n >= 1 and log.u.shape == log.y.shape == (n,) and log.t[0] == 0.0
    assert np.all(np.isfinite(log.t)) and np.all(np.diff(log.t) > 0)
    assert np.isfinite(log.sample_time) and log.sample_time > 0
