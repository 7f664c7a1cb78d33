"""Issue 14, hardening of the log inputs: extra CSV fields (defect 7), magnitudes the
analysis is not exact for (defect 8), non-regular files (defect 9) and sample times of a
streamed log (defect 20). Real files, the real simulator, the CLI in process."""

from __future__ import annotations

import json
import math
import os
import shutil
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fdi_audit.cli import app
from fdi_audit.errors import LogDataError, LogReadError
from fdi_audit.logs import read_log, stream_log, write_log
from fdi_audit.logs.align import NullSink
from fdi_audit.sim import parse_schedule, simulate

REGRESSION = Path("/work/shared/regressions/ms-timeline-crash.csv")
MS_ARGS = ["--time", "time_ms", "--time-unit", "ms", "--input", "cmd_rad", "--output", "pos_rad"]
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def one_error_line(res) -> str:
    """The single ``fdi-audit: error:`` line of a failed run (no traceback, no internal error)."""
    assert res.exit_code not in (0, None), res.output
    assert not isinstance(res.exception, Exception) or isinstance(res.exception, SystemExit), \
        repr(res.exception)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("fdi-audit: error: "), lines[0]
    assert "internal error" not in lines[0] and "Traceback" not in res.output
    return lines[0]


def ms_csv(path: Path, schedule: str = "nominal:20,nominal@hold:10,nominal:20", seed: int = 1):
    """A servo log with input holds (``unexcited`` spans), time in integer milliseconds at
    20 ms steps: t = ms / 1000 is off the 0.02 s grid at scattered samples."""
    r = simulate(parse_schedule(schedule), seed=seed, snr_db=40)
    rows = "".join(f"{20 * k:.3f},{float(u)!r},{float(y)!r}\n" for k, (u, y) in
                   enumerate(zip(r.u, r.y)))
    path.write_text("time_ms,cmd_rad,pos_rad\n" + rows)
    return path


# ------------------------------------------------------------------ defect 20

def _check_table_and_json(log: Path):
    res = run("analyze", log, *MS_ARGS)
    assert res.exit_code == 0, res.output
    assert "from [s]" in res.stdout and "unexcited" in res.stdout, res.stdout
    res = run("analyze", log, *MS_ARGS, "--json", "--force")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    segs = doc["logs"][0]["segments"]
    assert any(s["kind"] == "unexcited" for s in segs)
    assert segs[-1]["end"] == doc["logs"][0]["samples"]


def test_defect_20_ms_csv_with_holds_gives_table_and_json(tmp_path):
    """Defect 20: a regular ms CSV with input holds crashed with LookupError after the
    commit (the time of a segment boundary was not kept while streaming)."""
    _check_table_and_json(ms_csv(tmp_path / "holds.csv"))


@pytest.mark.skipif(not REGRESSION.exists(), reason="the shared regression logs are absent")
def test_defect_20_the_regression_file_gives_table_and_json(tmp_path):
    """Defect 20 on the file that showed it (12 000 rows, 20 ms steps, holds)."""
    _check_table_and_json(Path(shutil.copy(REGRESSION, tmp_path / REGRESSION.name)))


def test_defect_20_every_streamed_sample_has_the_whole_reads_time(tmp_path):
    """Defect 20: a streamed log knows the time of every sample, bit-equal to the whole read."""
    p = ms_csv(tmp_path / "holds.csv")
    kw = dict(time_col="time_ms", input_col="cmd_rad", output_col="pos_rad", time_unit="ms")
    whole = read_log(p, **kw)
    streamed, _ = stream_log(p, NullSink, **kw)
    assert streamed.t is None
    k = np.arange(len(whole) + 3)
    assert np.array_equal(streamed.seconds(k), whole.seconds(k))
    assert all(streamed.seconds(int(i)) == whole.seconds(int(i)) for i in (0, 1, 1049, 2499, 2500))
    assert np.count_nonzero(whole.t != 0.02 * np.arange(len(whole))) > 100  # off the grid


# ------------------------------------------------------------------ defect 7

def sim_csv(path: Path, *, ms: bool = False, seconds: float = 40.0, scale: float = 1.0,
            seed: int = 3) -> Path:
    """A servo log (u, y times ``scale``) at 0.02 s, time in s or integer ms."""
    r = simulate(parse_schedule(f"nominal:{seconds / 2:g},high-friction:{seconds / 2:g}"),
                 seed=seed, snr_db=40)
    t = [f"{20 * k}" if ms else repr(float(v)) for k, v in enumerate(r.t)]
    rows = "".join(f"{a},{float(u) * scale!r},{float(y) * scale!r}\n"
                   for a, u, y in zip(t, r.u, r.y))
    path.write_text("t,u,y\n" + rows)
    return path


def with_thousands_separator(path: Path, line: int) -> Path:
    """Line ``line`` (1-based) rewritten as if its u had been written '1,234.5' unquoted."""
    lines = path.read_text().splitlines(keepends=True)
    t, _, y = lines[line - 1].rstrip("\n").split(",")
    lines[line - 1] = f"{t},1,234.5,{y}\n"
    path.write_text("".join(lines))
    return path


EXTRA = ("has 4 fields but the header has 3", "line 7")


@pytest.mark.parametrize("first", ["", "# exported by hand\n"], ids=["fast", "general"])
@pytest.mark.parametrize("kw", [{}, {"time_unit": "ms"}, {"sample_time": 0.02}],
                         ids=["s", "ms", "sample-time"])
def test_defect_7_csv_row_with_extra_fields_is_refused(tmp_path, first, kw):
    """Defect 7: a row with more fields than the header shifted the values (u=1, y=234.5)
    and was accepted. The fast and the general parser, with any time handling, refuse it
    naming the line (line 7 of the file, after a comment line in the general case)."""
    rows = "".join(f"{k * (20 if kw else 0.02)},{k % 3},{k % 5}\n" for k in range(20))
    text = "t,u,y\n" + rows
    p = tmp_path / "run.csv"
    p.write_text(first + text)
    read_log(p, **kw)  # the file is fine before the damage
    with_thousands_separator(p, 7)
    with pytest.raises(LogDataError) as info:
        read_log(p, **kw)
    msg = str(info.value)
    assert all(w in msg for w in EXTRA) and "data row" in msg and "\n" not in msg, msg


def test_defect_7_fast_general_stream_and_ms_paths_agree_on_extra_fields(tmp_path):
    """Defect 7: the same extra-field error from read_log's fast path, the general parser,
    the streamed CSV (analyze) and the --time-unit ms path; a CSV with one field fewer
    than the header but all the selected columns stays readable."""
    p = with_thousands_separator(sim_csv(tmp_path / "s.csv"), 7)
    ms = with_thousands_separator(sim_csv(tmp_path / "ms.csv", ms=True), 7)
    messages = set()
    for log, extra in ((p, []), (ms, ["--time-unit", "ms"])):
        res = run("analyze", log, *extra)
        messages.add(one_error_line(res).replace(log.name, "X"))
        with pytest.raises(LogDataError) as info:
            read_log(log, time_unit="ms" if extra else "s")
        messages.add("fdi-audit: error: " + str(info.value).replace(log.name, "X"))
        with pytest.raises(LogDataError) as info:
            stream_log(log, NullSink, time_unit="ms" if extra else "s")
        messages.add("fdi-audit: error: " + str(info.value).replace(log.name, "X"))
    assert len(messages) == 1, messages
    assert all(w in next(iter(messages)) for w in EXTRA), messages
    short = tmp_path / "short.csv"  # a trailing note column left out: the selected cells are there
    short.write_text("t,u,y,note\n" + "".join(f"{k * 0.02},{k % 3},{k % 5}\n" for k in range(9)))
    assert len(read_log(short)) == 9


# ------------------------------------------------------------------ defect 9

def _unblock(fifo: Path) -> None:
    """Open ``fifo`` for writing a few times: a reader blocked in its open (a regression)
    then gets EOF instead of holding the test run's exit."""
    for _ in range(8):
        try:
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        except OSError:  # no reader waiting
            return


def _hostile(tmp_path: Path, kind: str, request) -> Path:
    """A log path that is not a regular file: a FIFO with no writer, a symlink to
    /dev/zero, a directory."""
    if kind == "fifo":
        p = tmp_path / "fifo.csv"
        os.mkfifo(p)
        request.addfinalizer(lambda: _unblock(p))
    elif kind == "zero":
        if not os.path.exists("/dev/zero"):
            pytest.skip("no /dev/zero")
        p = tmp_path / "zero.csv"
        p.symlink_to("/dev/zero")
    else:
        p = tmp_path / "dir.csv"
        p.mkdir()
    return p


KIND_WORDS = {"fifo": "FIFO", "zero": "character device", "dir": "directory"}
COMMANDS = {"analyze": [], "calibrate": [], "plot": ["-o", "x.png"], "report": ["--html", "x.html"],
            "inspect": []}


def _in_thread(fn, timeout: float = 20.0):
    """fn() in a daemon thread: (finished, its result); a call that blocks does not hang the
    test run."""
    out = []
    thread = threading.Thread(target=lambda: out.append(fn()), daemon=True)
    thread.start()
    thread.join(timeout)
    return bool(out), (out[0] if out else None)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("kind", list(KIND_WORDS))
def test_defect_9_non_regular_log_files_are_refused(tmp_path, monkeypatch, request, kind, command):
    """Defect 9: a FIFO with no writer or a symlink to /dev/zero blocked every command for
    ever. Every command that opens a log refuses a non-regular file with one line naming
    what it is, and stores no run."""
    monkeypatch.chdir(tmp_path)
    p = _hostile(tmp_path, kind, request)
    finished, res = _in_thread(lambda: run(command, p, *COMMANDS[command]))
    assert finished, f"{command} of a {kind} blocked"
    line = one_error_line(res)
    assert p.name in line and KIND_WORDS[kind] in line, line
    assert no_runs()


def no_runs() -> bool:
    """True if the test's registry (conftest) holds no run, or does not exist."""
    if not Path(os.environ["FDI_AUDIT_REGISTRY"]).exists():
        return True
    res = run("runs", "--json")
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)["runs"] == []


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
@pytest.mark.parametrize("kind", list(KIND_WORDS))
def test_defect_9_library_readers_and_hash_refuse_without_blocking(tmp_path, request, kind):
    """Defect 9: read_log and stream_log (which hash what they read) neither block nor read
    a FIFO or device; they raise LogReadError naming what the path is."""
    p = _hostile(tmp_path, kind, request)
    for call in (lambda: read_log(p), lambda: stream_log(p, NullSink)):
        def attempt(call=call):
            try:
                call()
            except LogReadError as e:
                return str(e)
        finished, msg = _in_thread(attempt)
        assert finished and msg and KIND_WORDS[kind] in msg and "\n" not in msg, msg


# ------------------------------------------------------------------ defect 8

def scaled_csv(path: Path, su: float, sy: float, seed: int = 5) -> Path:
    """The servo log of ``test_cli`` (nominal, high friction, nominal; 4000 samples) with u
    times ``su`` and y times ``sy``."""
    r = simulate(parse_schedule("nominal:30,high-friction:30,nominal:20"), seed=seed, snr_db=40)
    write_log(path, r.t, r.u * su, r.y * sy)
    return path


@pytest.mark.parametrize("su, sy, column, words", [
    (1e155, 1.0, "u", "as large as"),       # was: RuntimeWarning, internal error: LinAlgError
    (1.0, 1e306, "y", "as large as"),       # was: one transition segment, exit 0, no word
    (1.0, 1e-120, "y", "only values as small as"),  # was: accepted
], ids=["u-1e155", "y-1e306", "y-1e-120"])
def test_defect_8_magnitudes_the_analysis_is_not_exact_for_are_refused(tmp_path, su, sy,
                                                                        column, words):
    """Defect 8: huge (or all tiny) finite values gave a stray RuntimeWarning and an
    internal LinAlgError, or a silent meaningless result. analyze refuses them in one line
    that names the column, its magnitude, the exact range and the fix; no run is stored."""
    p = scaled_csv(tmp_path / "big.csv", su, sy)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # nothing may overflow on the way
        line = one_error_line(run("analyze", p))
    assert f"column {column!r}" in line and words in line and "rescale" in line, line
    assert "SI units" in line and ("1e+50" in line or "1e-50" in line), line
    assert no_runs()


@pytest.mark.parametrize("suffix", [".csv", ".mcap"])
@pytest.mark.parametrize("streamed", [False, True], ids=["whole", "streamed"])
def test_defect_8_csv_and_mcap_whole_and_streamed_are_checked_alike(tmp_path, monkeypatch,
                                                                    suffix, streamed):
    """Defect 8: the magnitude check is one (``validate.check_magnitude``) for CSV and MCAP,
    read whole or streamed (MCAP through its bulk stream)."""
    from fdi_audit.logs import mcap_reader

    monkeypatch.setattr(mcap_reader, "BULK_MIN_BYTES", 0)  # stream even a small MCAP
    n = 600
    t, rng = np.arange(n) * 0.02, np.random.default_rng(0)
    for u, y, words in ((rng.normal(size=n), 1e306 * rng.normal(size=n), "as large as "),
                        (rng.normal(size=n) * 1e-77, rng.normal(size=n), "as small as")):
        p = tmp_path / f"log{suffix}"
        write_log(p, t, u, y)
        with pytest.raises(LogDataError) as info:
            stream_log(p, NullSink) if streamed else read_log(p)
        msg = str(info.value)
        assert words in msg and p.name in msg and "rescale" in msg, msg
        assert ("output" if "large" in words else "input") in msg, msg
        assert ("e+30" if "large" in words else "e-7") in msg, msg
    write_log(p, t, 4e49 * rng.normal(size=n) / 5, 1e-49 * rng.normal(size=n))  # in range
    assert len(stream_log(p, NullSink)[0] if streamed else read_log(p)) == n


def test_defect_8_the_analysis_is_exact_at_the_edges_of_the_accepted_range(tmp_path):
    """Defect 8, the range: u and y scaled by 2**k (exact) with the prior p0 by 2**-2k give
    the very segments and clusters of the unscaled log at max |values| near 1e+-50, and u
    and y scaled apart to the edges (1e+-49) raise no RuntimeWarning."""
    from fdi_audit.analysis import analyze
    from fdi_audit.config import load_config

    cfg = load_config(None, "default")

    def segments(p, k=0):
        got = analyze([str(p)], cfg.with_overrides("estimator", p0=math.ldexp(cfg.estimator.p0, -2 * k)))
        return [(s.start, s.end, s.kind, s.cluster) for s in got.logs[0].segments]

    reference = segments(scaled_csv(tmp_path / "one.csv", 1.0, 1.0))
    assert len(reference) >= 5 and {c for *_, c in reference} >= {1, 2}  # two conditions, their changes
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for k in (166, -164):  # max |u| = 0.447 * 2**k: 4.2e+49 and 1.9e-50
            c = math.ldexp(1.0, k)
            assert segments(scaled_csv(tmp_path / f"{k}.csv", c, c), k) == reference
        for su, sy in ((1e49, 1e-49), (1e-49, 1e49)):
            segments(scaled_csv(tmp_path / "apart.csv", su, sy))
