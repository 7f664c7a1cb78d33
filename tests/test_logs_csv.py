"""CSV dialects (BOM, CRLF, quotes, comments, delimiters, no header), time units and
ISO-8601 datetimes, block-wise parsing, gaps and jitter; hypothesis over CSV contents."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fdi_audit.errors import FdiAuditError, LogReadError
from fdi_audit.logs import csv_source, read_log


def write(tmp_path, text, name="run.csv", encoding="utf-8"):
    p = tmp_path / name
    p.write_bytes(text.encode(encoding))
    return p


def rows(n=50, ts=0.02, fmt=lambda t: f"{t!r}", sep=","):
    return "".join(f"{fmt(k * ts)}{sep}{k % 3}{sep}{k * 0.5}\n" for k in range(n))


@pytest.mark.parametrize("text", [
    "\ufefft,u,y\r\n" + rows().replace("\n", "\r\n"),
    "# exported by bench 3\n\nt;u;y\n" + rows(sep=";"),
    "t\tu\ty\n" + rows(sep="\t"),
    "t|u|y\n" + rows(sep="|"),
    '"t","u","y"\n' + "".join(f'"{k * 0.02!r}","{k % 3}","{k * 0.5}"\n' for k in range(50)),
    "t,u,y\n" + rows()[:-1],  # no final newline
])
def test_dialects(tmp_path, text):
    log = read_log(write(tmp_path, text))
    assert len(log) == 50 and log.sample_time == pytest.approx(0.02)
    assert np.array_equal(log.u, np.arange(50) % 3) and np.array_equal(log.y, np.arange(50) * 0.5)


@pytest.mark.parametrize("unit,scale", [("s", 1), ("ms", 1e3), ("us", 1e6), ("ns", 1e9)])
def test_time_units(tmp_path, unit, scale):
    p = write(tmp_path, "t,u,y\n" + rows(fmt=lambda t: f"{t * scale:.6f}" if unit == "s"
                                          else f"{round(t * scale)}"))
    log = read_log(p, time_unit=unit)
    assert log.sample_time == pytest.approx(0.02) and len(log) == 50


def test_iso_datetimes(tmp_path):
    p = write(tmp_path, "time,u,y\n" + rows(fmt=lambda t: f"2026-03-01T12:00:{t:09.6f}Z"))
    log = read_log(p, time_col="time")
    assert log.sample_time == pytest.approx(0.02, rel=1e-6)
    assert log.t0 == pytest.approx(1772366400.0)
    p = write(tmp_path, "time,u,y\n" + rows(fmt=lambda t: f"2026-03-01 12:00:{t:09.6f}"))
    assert read_log(p, time_col="time").t0 == pytest.approx(1772366400.0)


def test_no_header_column_numbers(tmp_path):
    p = write(tmp_path, rows())
    with pytest.raises(LogReadError, match="--input 2"):
        read_log(p)
    log = read_log(p, time_col="1", input_col="2", output_col="3")
    assert len(log) == 50 and np.array_equal(log.u, np.arange(50) % 3)


def test_block_parsing_matches(tmp_path, monkeypatch):
    p = write(tmp_path, "t,u,y\n" + rows(1000))
    whole = read_log(p)
    monkeypatch.setattr(csv_source, "BLOCK_BYTES", 64)
    blocks = read_log(p)
    assert np.array_equal(whole.u, blocks.u) and np.array_equal(whole.y, blocks.y)
    assert np.array_equal(whole.t, blocks.t)
    bad = write(tmp_path, "t,u,y\n" + rows(30) + "# a comment\n\n0.6,x,1\n", "bad.csv")
    with pytest.raises(FdiAuditError, match=r"data row 31 \(line 34\)"):
        read_log(bad)


def test_gap_splits_into_pieces_and_jitter_reported(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(400) * 0.02
    t = np.r_[t[:200], t[200:] + 1.0] + rng.uniform(-1e-3, 1e-3, 400)
    text = "t,u,y\n" + "".join(f"{a:.9f},{k % 2},{np.sin(a):.12f}\n" for k, a in enumerate(t))
    log = read_log(write(tmp_path, text))
    assert len(log.pieces) == 2 and any("gap" in w for w in log.warnings)
    assert log.sample_time == pytest.approx(0.02, rel=1e-2)
    assert 0.3e-3 < log.jitter["output"]["std"] < 1.5e-3
    (a, b), (c, d) = log.pieces
    assert b == c and d == len(log) and log.t[c] - log.t[b - 1] > 0.9
    assert np.allclose(log.y, np.sin(log.t + (t[0])), atol=2e-3)


ALPHABET = list("tuy0123456789.,;|\t\n\r#-+eE :TZ\"x") + ["\ufeff", "\u00e9"]


@settings(max_examples=200, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.text(alphabet=st.sampled_from(ALPHABET), max_size=400),
       header=st.sampled_from(["t,u,y\n", "\ufefft;u;y\r\n", '"t","u","y"\n', ""]),
       unit=st.sampled_from(["s", "ms"]), sample_time=st.sampled_from([None, 0.01]))
def test_fuzz_csv_only_our_errors(tmp_path, body, header, unit, sample_time):
    p = write(tmp_path, header + body, "f.csv")
    try:
        log = read_log(p, time_unit=unit, sample_time=sample_time)
    except FdiAuditError as e:
        assert str(e) and "\n" not in str(e)
        return
    n = len(log)
    assert n >= 2 or sample_time and n >= 1
    assert log.u.shape == log.y.shape == log.t.shape == (n,) and log.t[0] == 0.0
    assert np.isfinite(log.t).all() and np.isfinite(log.u).all() and np.isfinite(log.y).all()
    assert all(0 <= a < b <= n for a, b in log.pieces)
