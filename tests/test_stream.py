"""Streaming CSV: every dialect reads the same samples whole and streamed, values are
Python's floats, the sha256 is the file's, the block-wise aligner equals ``align`` bit for
bit (gaps, jitter, block boundaries anywhere), and streamed analyses equal the whole-array
ones (segments, clusters, JSON)."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fdi_audit.analysis import analyze
from fdi_audit.errors import FdiAuditError
from fdi_audit.config import load_config
from fdi_audit.logs import csv_source, read_log, write_csv
from fdi_audit.logs.reader import stream_csv
from fdi_audit.logs.timeline import decode, encode
from oracle.align import align as reference_align
from fdi_audit.report.json_report import analysis_to_json
from fdi_audit.sim import get_plant, parse_schedule, simulate


def rows(n=50, ts=0.02, fmt=repr, sep=","):
    return "".join(f"{fmt(k * ts)}{sep}{k % 3}{sep}{k * 0.5}\n" for k in range(n))


DIALECTS = [
    "t,u,y\n" + rows(),
    "\ufefft,u,y\r\n" + rows().replace("\n", "\r\n"),
    "t;u;y\n" + rows(sep=";"),
    "t\tu\ty\n" + rows(sep="\t"),
    "t|u|y\n" + rows(sep="|"),
    "t,u,y\n" + rows()[:-1],  # no final newline
    "t,u,y\r\n" + rows().replace("\n", "\r\n")[:-2],
    "t,u,y\n" + rows().replace("\n", "\r"),
    "t,u,y,note\n" + "".join(f"{k * 0.02!r},{k % 3},{k * 0.5},x{k}\n" for k in range(50)),
    " t , u , y \n" + "".join(f" {k * 0.02!r} , {k % 3:+d} ,{k * 0.5:.3e}\n" for k in range(50)),
    "u\tnote\tt\ty\n" + "".join(f"{k % 3}\t\t {k * 0.02:.25f}\t{k * 0.5:.40e}\n" for k in range(50)),
    rows(),  # no header: columns by number
    "t,u,y\n\n" + rows() + "\n  \n,,\n",  # blank lines, a row of empty cells
    "# exported by bench 3\n\nt;u;y\n" + rows(sep=";"),
    '"t","u","y"\n' + "".join(f'"{k * 0.02!r}","{k % 3}","{k * 0.5}"\n' for k in range(50)),
    "t,u,y\n" + "# a comment\n".join("".join(rows().splitlines(keepends=True)[k:k + 10])
                                      for k in range(0, 50, 10)),
]


def selectors(text):
    numbered = text[0].isdigit()
    return dict(zip(("time_col", "input_col", "output_col"),
                    ("1", "2", "3") if numbered else ("t", "u", "y")))


def write(tmp_path, text, name="run.csv"):
    p = tmp_path / name
    p.write_bytes(text.encode("utf-8"))
    return p


@pytest.mark.parametrize("text", DIALECTS)
def test_every_dialect_reads_the_same_samples(tmp_path, text):
    p = write(tmp_path, text)
    log = read_log(p, **selectors(text))
    assert np.array_equal(log.u, np.arange(50) % 3) and np.array_equal(log.y, np.arange(50) * 0.5)
    assert log.t.dtype == np.float64 and log.sample_time == pytest.approx(0.02)
    streamed, rec = stream_csv(p, Recorder, **selectors(text))
    assert np.array_equal(np.concatenate(rec.y), log.y) and streamed.sha256 == log.sha256


def test_the_sha256_is_the_files_read_once(tmp_path):
    p = write(tmp_path, "# note\nt,u,y\n" + rows(3000))
    expected = hashlib.sha256(p.read_bytes()).hexdigest()
    assert read_log(p).sha256 == expected
    assert stream_csv(p, Recorder, block_bytes=700)[0].sha256 == expected
    assert stream_csv(p, Recorder, sample_time=0.1)[0].sha256 == expected


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=2, max_size=40),
       st.sampled_from(["{!r}", "{:.17g}", "{:.3e}", "{:.25f}", "{:.0f}", "{:.9g}", "{:.40e}"]))
def test_values_are_pythons_floats(tmp_path, values, fmt):
    text = "t,u,y\n" + "".join(f"{k},{fmt.format(v)},{fmt.format(-v / 3)}\n"
                               for k, v in enumerate(values))
    p = write(tmp_path, text)
    expected = [[float(line.split(",")[i]) for line in text.splitlines()[1:]] for i in (1, 2)]
    if not np.isfinite(expected).all():  # rounded up to inf
        with pytest.raises(FdiAuditError, match="inf"):
            read_log(p)
        return
    try:
        log = read_log(p)
    except FdiAuditError as e:  # only the magnitude check may refuse these
        assert "rescale" in str(e)
        return
    assert np.array_equal(log.u, expected[0]) and np.array_equal(log.y, expected[1])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0, 1e12), min_size=1, max_size=50), st.integers(-2**40, 2**40),
       st.sampled_from([1, 100, 40_000, 2**31 + 5]))
def test_times_are_kept_exactly_in_few_bytes(values, shift, spread):
    """The encoding every kept time goes through (timeline.encode): exact, any values;
    times a few ulps off their grid take a byte each."""
    t = np.array(values)
    ref = np.abs(t + shift * 1e-3)
    near = (t.view(np.int64) + np.arange(len(t)) % spread - spread // 2).view(np.float64)
    for x, r in ((t, ref), (np.abs(near), t), (t, t)):
        stored = encode(x, r)
        assert np.array_equal(decode(stored, r).view(np.int64), x.view(np.int64))
    grid = 0.02 * np.arange(3000)
    written = np.array([float(f"{v:.9g}") for v in grid])
    assert encode(written, grid).dtype == np.int8


class Recorder:
    """A sink that keeps what it was fed (and asks for the time of every sample)."""

    lookback = 0

    def __init__(self):
        self.u, self.y, self.starts, self.ends = [], [], [], []

    def referenced(self, lo, hi):
        return range(lo, hi + 1)

    def start_piece(self, start):
        self.starts.append(start)

    def feed(self, u, y):
        self.u.append(u)
        self.y.append(y)

    def end_piece(self):
        self.ends.append(sum(map(len, self.y)))


def times(kind, n, rng):
    """Timestamps [s] of n samples at 0.02 s: clean, with gaps (one of a single sample
    between two gaps), jittered (regular or resampled), both."""
    t = np.arange(n) * 0.02
    if kind in ("gaps", "jitter+gaps"):
        t[n // 3:] += 0.5
        t[n // 3 + 1:] += 0.3  # sample n // 3 sits alone between two gaps
        t[2 * n // 3:] += 1.0
        t[2 * n // 3 + 7:] += 0.07  # a step of 4.5 sample times
    if kind == "jitter":
        t += 0.002 * rng.uniform(-1, 1, n)  # steps within 25 %: used as recorded
    if kind in ("big-jitter", "jitter+gaps"):
        t += 0.006 * rng.uniform(-1, 1, n)  # resampled
    return t if kind == "from-zero" else 12.5 + t


@pytest.mark.parametrize("kind", ["from-zero", "clean", "gaps", "jitter", "big-jitter", "jitter+gaps"])
@pytest.mark.parametrize("block_bytes", [700, 4099, 1 << 20])
def test_streamed_alignment_equals_align(tmp_path, kind, block_bytes):
    rng = np.random.default_rng(len(kind))
    n = 2000
    t = times(kind, n, rng)
    p = tmp_path / "log.csv"
    write_csv(p, t, rng.standard_normal(n), np.cumsum(rng.standard_normal(n)))
    whole = read_log(p)
    src = csv_source.CsvSource(p)
    tr = np.concatenate([b[0] for b in src.blocks()])
    ref_u, ref_y = (np.concatenate([b[i] for b in src.blocks()]) for i in (1, 2))
    ref = reference_align(tr, ref_u, tr, ref_y, source="log.csv")
    assert whole.u.tobytes() == ref.u.tobytes() and whole.y.tobytes() == ref.y.tobytes()
    assert (whole.pieces, whole.sample_time, whole.warnings, whole.t0) == \
        (ref.pieces, ref.sample_time, ref.warnings, src.t0 + float(ref.t[0]))
    assert whole.t.tobytes() == (ref.t - ref.t[0]).tobytes()
    assert whole.jitter == ref.jitter
    passes = []
    log, rec = stream_csv(p, lambda: passes.append(Recorder()) or passes[-1],
                          block_bytes=block_bytes)
    assert log.u is None and log.t is None  # streamed, not read whole
    assert np.array_equal(np.concatenate(rec.u), whole.u)
    assert np.array_equal(np.concatenate(rec.y), whole.y)
    assert rec.starts == [a for a, _ in whole.pieces] and rec.ends == [b for _, b in whole.pieces]
    assert (log.pieces, log.sample_time, log.t0, log.warnings, len(log)) == \
        (whole.pieces, whole.sample_time, whole.t0, whole.warnings, len(whole))
    k = np.arange(len(whole) + 3)
    assert np.array_equal(log.seconds(k), whole.seconds(k))
    assert log.seconds(5) == whole.seconds(5)
    assert log.jitter["output"]["median_step"] == whole.jitter["output"]["median_step"]
    assert log.jitter["output"]["max_dev"] == pytest.approx(whole.jitter["output"]["max_dev"], rel=1e-9)
    # one pass if the first block tells the plan (a clean log's steps are 0.02 to 9 digits)
    assert (len(passes) == 1) == (kind in ("from-zero", "clean") or block_bytes > 100_000)
    # samples used as recorded keep their times unless they lie on the grid
    assert (log.timeline.off_grid is None) == (kind not in ("clean", "jitter"))


def test_streamed_sample_time_and_short_logs(tmp_path):
    p = write(tmp_path, "t,u,y\n" + rows(300, ts=0.013))
    log, rec = stream_csv(p, Recorder, sample_time=0.02, block_bytes=512)
    whole = read_log(p, sample_time=0.02)
    assert np.array_equal(np.concatenate(rec.y), whole.y) and log.t0 == whole.t0
    assert np.array_equal(log.seconds(np.arange(302)), whole.seconds(np.arange(302)))
    one = write(tmp_path, "t,u,y\n0,1,2\n", "one.csv")
    with pytest.raises(Exception, match="only 1 sample"):
        stream_csv(one, Recorder)


def servo_log(tmp_path, name, seed, schedule, gaps=False, jitter=0.0, offset=0.0):
    plant = get_plant("servo")
    r = simulate(parse_schedule(schedule, plant), seed=seed, sample_time=0.02, snr_db=40)
    t = r.t + offset
    if gaps:
        t[len(t) // 2:] += 1.0
    t += jitter * np.random.default_rng(seed).uniform(-1, 1, len(t))
    p = tmp_path / name
    write_csv(p, t, r.u, r.y)
    return str(p)


def test_streamed_analysis_equals_whole_array_analysis(tmp_path, monkeypatch):
    paths = [servo_log(tmp_path, "a.csv", 5, "nominal:30,a:30,c:30", gaps=True),
             servo_log(tmp_path, "b.csv", 6, "c:30,nominal:30,b:30", jitter=0.008),
             # used as recorded, off the grid: the recorded times are kept
             servo_log(tmp_path, "c.csv", 7, "b:30,a:30,nominal:30", jitter=0.002, offset=1.7e9),
             servo_log(tmp_path, "d.csv", 8, "a:30,nominal:30", offset=321.5)]
    cfg = load_config(None, "default")
    whole = analysis_to_json(analyze(paths, cfg, arrays=True))
    monkeypatch.setattr(csv_source, "BLOCK_BYTES", 9973)  # many blocks, cut anywhere
    streamed = analyze(paths, cfg)
    assert all(r.log.u is None for r in streamed.logs)
    assert analysis_to_json(streamed) == whole
    assert len(whole["logs"][0]["pieces"]) == 2 and len(whole["clusters"]) >= 3
    assert "jitter" in whole["logs"][2]["warnings"][0]
    assert [r.log.timeline.off_grid is not None for r in streamed.logs] == [False, False, True, True]


def test_stored_run_reports_the_same_seconds(tmp_path):
    from fdi_audit.registry import Registry
    from fdi_audit.registry.persist import analyze_with_registry

    path = servo_log(tmp_path, "c.csv", 7, "b:30,a:30", jitter=0.002, offset=1.7e9)
    cfg = load_config(None, "default")
    with Registry(str(tmp_path / "reg.sqlite")) as reg:
        first = analysis_to_json(analyze_with_registry([path], cfg, reg))
        again = analyze_with_registry([path], cfg, reg)
    assert again.logs[0].stored and again.logs[0].log.timeline.off_grid is not None
    times = lambda doc: [(s["start"], s["end"], s["t_start"], s["t_end"], s["t_detected"])  # noqa: E731
                         for s in doc["logs"][0]["segments"]]
    assert times(analysis_to_json(again)) == times(first)


def test_quantiles_equal_scipy_stats_bit_for_bit():
    from scipy.stats import chi2, f

    from fdi_audit.stage1.quantiles import chi2_isf, f_isf

    for q in (1e-15, 1e-5, 1e-3, 0.05, 0.5):
        for d in (1, 2, 4, 7, 100, 150):
            assert chi2_isf(q, d) == float(chi2.isf(q, d))
            assert f_isf(q, d, 3 * d + 50) == float(f.isf(q, d, 3 * d + 50))


@pytest.mark.slow
def test_analyze_of_a_csv_imports_only_what_it_needs(tmp_path):
    """scipy.stats, alembic (registry current), matplotlib and the MCAP libraries stay out."""
    import subprocess
    import sys

    path = servo_log(tmp_path, "a.csv", 5, "nominal:20")
    code = ("import sys; from fdi_audit.cli import app\n"
            f"sys.argv = ['fdi-audit', 'analyze', {path!r}, '--json', '--preset', 'paper', "
            f"'--registry', {str(tmp_path / 'r.sqlite')!r}]\n"
            "for _ in range(2):\n"
            "    try:\n        app()\n    except SystemExit:\n        pass\n"
            "heavy = ['scipy.stats', 'scipy.signal', 'alembic', 'matplotlib', 'mcap', 'filterpy']\n"
            "print([m for m in heavy if m in sys.modules])")
    subprocess.run([sys.executable, "-m", "fdi_audit", "db", "upgrade", "--registry",
                    str(tmp_path / "r.sqlite")], check=True, capture_output=True)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.parametrize("bad", ["60.0,x,1\n", "59.0,1,1\n", "inf,1,1\n", "60.0,1\n"])
def test_bad_rows_late_in_a_streamed_file_give_the_whole_reads_error(tmp_path, bad):
    """Non-numeric, going back in time, infinite, a missing field: after 3000 good rows."""
    p = write(tmp_path, "t,u,y\n" + rows(3000) + bad + rows(10, ts=1.0).replace("0.0,", "70.0,"))
    with pytest.raises(FdiAuditError) as whole:
        read_log(p)
    with pytest.raises(FdiAuditError) as streamed:
        stream_csv(p, Recorder, block_bytes=4096)
    assert str(streamed.value) == str(whole.value) and "line 3002" in str(whole.value)


def test_mcap_logs_stream_from_their_arrays(tmp_path):
    from fdi_audit.logs import stream_log, write_mcap

    p = tmp_path / "run.mcap"
    write_mcap(p, np.arange(500) * 0.02, np.arange(500) % 3, np.arange(500) * 0.5)
    log, rec = stream_log(p, Recorder)
    assert np.array_equal(np.concatenate(rec.y), read_log(p).y) and log.u is not None


@pytest.mark.parametrize("jitter", [0.0, 0.0002])
@pytest.mark.parametrize("block_bytes", [700, 4099, 1 << 20])
def test_dropped_samples_are_filled_alike_streamed_and_whole(tmp_path, jitter, block_bytes):
    """Shared timestamps with dropped samples (and 1 % jitter) are used as recorded, each drop
    filled in (u held, y the mean of its neighbours, the time on the grid), the same read
    whole or streamed in blocks of any size (a drop across a block boundary included)."""
    rng = np.random.default_rng(block_bytes)
    n = 3000
    keep = np.ones(n, bool)
    keep[5 + 3 * rng.choice(np.arange((n - 10) // 3), 20, replace=False)] = False  # never two in a row
    t = (12.5 + np.arange(n) * 0.02 + jitter * rng.uniform(-1, 1, n))[keep]
    u, y = rng.standard_normal(n)[keep], np.cumsum(rng.standard_normal(n))[keep]
    p = tmp_path / "log.csv"
    write_csv(p, t, u, y)
    whole = read_log(p)
    assert len(whole) == n and whole.pieces == [(0, n)] and whole.sample_time == pytest.approx(0.02, rel=1e-3)
    assert any("20 dropped sample(s) filled in" in w for w in whole.warnings)
    filled = np.setdiff1d(np.arange(n), np.flatnonzero(keep))
    assert np.array_equal(whole.u[filled], whole.u[filled - 1])
    assert np.array_equal(whole.y[filled], (whole.y[filled - 1] + whole.y[filled + 1]) / 2)
    recorded = np.flatnonzero(keep)
    assert np.array_equal(whole.u[recorded], u) and np.array_equal(whole.y[recorded], y)
    assert np.allclose(whole.t0 + whole.t[recorded], t, rtol=0, atol=1e-12)
    log, rec = stream_csv(p, Recorder, block_bytes=block_bytes)
    assert np.array_equal(np.concatenate(rec.u), whole.u) and np.array_equal(np.concatenate(rec.y), whole.y)
    assert (log.pieces, log.warnings, len(log)) == (whole.pieces, whole.warnings, len(whole))
    assert np.array_equal(log.seconds(np.arange(n)), whole.seconds(np.arange(n)))
