"""Pure pieces of the log layer: selector parsing/resolution, alignment, inspect."""

from __future__ import annotations

import json

from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from fdi_audit.errors import LogDataError, LogReadError, SelectorError
from fdi_audit.logs import format_inspect, inspect_log, write_csv
from fdi_audit.logs.align import align
from fdi_audit.logs.fields import numeric_paths, parse_selector, resolve


@pytest.mark.parametrize("text,topic,steps", [
    ("u", None, (("key", "u"),)),
    ("/servo:u", "/servo", (("key", "u"),)),
    ("/imu:linear_acceleration.x", "/imu", (("key", "linear_acceleration"), ("key", "x"))),
    ("/js:position[1]", "/js", (("key", "position"), ("index", 1))),
    ("/js:position[name=servo]", "/js", (("key", "position"), ("match", "name", "servo"))),
    ("/a/b:m.v[0].w", "/a/b", (("key", "m"), ("key", "v"), ("index", 0), ("key", "w"))),
])
def test_parse_selector(text, topic, steps):
    s = parse_selector(text)
    assert s.topic == topic and s.steps == steps


@pytest.mark.parametrize("bad", ["", "/t:", "/t:a..b", "/t:a.", "/t:[1]", "/t:a[x", "/t:a b"])
def test_bad_selectors(bad):
    with pytest.raises(SelectorError, match="TOPIC:FIELD"):
        parse_selector(bad)


def test_resolve_and_list():
    msg = {"header": {"stamp": {"sec": 1, "nanosec": 5}}, "name": ["a", "servo"],
           "position": [0.5, 1.5], "flag": True, "label": "x"}
    assert resolve(msg, parse_selector("position[name=servo]").steps) == 1.5
    assert resolve(msg, parse_selector("position[-1]").steps) == 1.5
    with pytest.raises(ValueError):
        resolve(msg, parse_selector("position[name=elbow]").steps)
    assert numeric_paths(msg) == ["header.stamp.sec", "header.stamp.nanosec",
                                  "position[name=a]", "position[name=servo]"]
    deep = current = {}
    for _ in range(100):
        current["a"] = current = {}
    assert numeric_paths(deep) == []


def test_align_zoh_interp_and_gap():
    ty = np.r_[np.arange(0, 1, 0.01), np.arange(2, 3, 0.01)]
    tu = np.arange(0, 3, 0.05)
    a = align(Path("a.log"), tu, tu.copy(), ty, 3 * ty, 0.0)
    assert a.sample_time == pytest.approx(0.01) and len(a.pieces) == 2
    assert np.allclose(a.y, 3 * a.t)
    assert np.allclose(a.u, np.floor(a.t / 0.05 + 1e-6) * 0.05)
    same = align(Path("a.log"), ty[:100], ty[:100] + 1, ty[:100], ty[:100], 0.0)
    assert same.u.tobytes() == (ty[:100] + 1).tobytes() and same.pieces == [(0, 100)]
    with pytest.raises(LogDataError, match="do not overlap"):
        align(Path("a.log"), np.arange(5.0) + 100, np.zeros(5), np.arange(5.0), np.zeros(5), 0.0)


def test_inspect_mcap_and_csv(tmp_path):
    p = tmp_path / "a.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        a = w.register_channel("/servo", "json", 0)
        b = w.register_channel("/blob", "x-custom", 0)
        for k in range(11):
            w.add_message(a, k * 10**8, json.dumps({"u": k, "imu": {"x": 1.0}}).encode(),
                          k * 10**8)
            w.add_message(b, k * 10**8, b"?", k * 10**8)
        w.finish()
    doc = inspect_log(p)
    assert doc["format"] == "mcap" and doc["messages"] == 22 and doc["complete"]
    servo = next(c for c in doc["channels"] if c["topic"] == "/servo")
    assert servo["fields"] == ["/servo:u", "/servo:imu.x"] and servo["rate_hz"] == pytest.approx(10)
    blob = next(c for c in doc["channels"] if c["topic"] == "/blob")
    assert not blob["decodable"] and "x-custom" in blob["note"]
    assert doc["time_span"]["duration"] == pytest.approx(1.0)
    text = format_inspect(doc)
    assert "/servo:imu.x" in text and "10 Hz" in text
    json.dumps(doc)
    c = tmp_path / "a.csv"
    write_csv(c, np.arange(10) * 0.02, np.zeros(10), np.ones(10))
    doc = inspect_log(c)
    assert doc["columns"] == ["t", "u", "y"] and doc["rows"] == 10
    assert doc["rate_hz"] == pytest.approx(50)
    with pytest.raises(LogReadError):
        inspect_log(tmp_path / "missing.csv")


def test_sample_seconds_keep_gaps_and_extend_past_the_end():
    import numpy as np

    from fdi_audit.logs import LogData

    t = np.array([0.0, 0.1, 0.2, 5.0, 5.1])  # a gap after 0.2 s
    log = LogData("x", t, np.zeros(5), np.zeros(5), 0.1, 0.0, "", pieces=[(0, 3), (3, 5)])
    assert log.seconds(3) == 5.0
    assert log.seconds(5) == pytest.approx(5.2)  # the end of the last segment
    np.testing.assert_allclose(log.seconds(np.array([0, 2, 4, 6])), [0.0, 0.2, 5.1, 5.3])
