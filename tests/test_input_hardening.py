"""Issue 14, hardening of the log inputs: extra CSV fields (defect 7), magnitudes the
analysis is not exact for (defect 8), non-regular files (defect 9) and sample times of a
streamed log (defect 20). Real files, the real simulator, the CLI in process."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fdi_audit.cli import app
from fdi_audit.logs import read_log, stream_log
from fdi_audit.logs.stream_align import NullSink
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
