"""Outputs are written whole or not at all (``logs.output_file.replaced_whole``), and targets
that are not regular files are refused before anything runs. Hostile suite cases
flags/annotate-dev-full/analyze and simulate/output-dev-full/simulate: an OSError while
writing was an internal error, and the annotated MCAP failed after the run was committed."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from fdi_audit.cli import app
from fdi_audit.errors import LogWriteError
from fdi_audit.logs.output_file import replaced_whole

runner = CliRunner()


@pytest.fixture
def not_regular(tmp_path):
    """Targets that exist and are not regular files: a FIFO, a symlink to /dev/null."""
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    null = tmp_path / "null.mcap"
    null.symlink_to("/dev/null")
    return [fifo, null]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with replaced_whole(target) as f:
            f.write("new, half")
            raise RuntimeError("disk gone")
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.csv"]


def test_a_write_beyond_the_file_size_limit_is_one_clear_error(tmp_path):
    """A real write failure (EFBIG under RLIMIT_FSIZE, as a full disk gives ENOSPC) in
    ``simulate``: one line, exit 1, no file and no temporary left."""
    def limited():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    out = tmp_path / "sim.csv"
    done = subprocess.run([sys.executable, "-m", "fdi_audit", "simulate", "--schedule", "nominal:30", "-o", str(out)],
                          capture_output=True, text=True, preexec_fn=limited)
    assert done.returncode == 1, done.stderr
    assert done.stderr.startswith("fdi-audit: error: cannot write") and "sim.csv" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "internal" not in done.stderr
    assert os.listdir(tmp_path) == []


def test_simulate_onto_a_fifo_or_device_is_refused(tmp_path, not_regular):
    for target in not_regular:
        target = target.with_suffix(".csv")
        os.rename(target.with_suffix(".mcap"), target)
        res = runner.invoke(app, ["simulate", "--schedule", "nominal:5", "-o", str(target)])
        assert res.exit_code == 1 and "not a regular file" in res.stderr, res.output
    assert os.path.realpath(tmp_path / "null.csv") == "/dev/null" and os.path.exists("/dev/null")


def test_annotate_onto_a_fifo_or_device_is_refused_before_the_run(tmp_path, not_regular):
    log = tmp_path / "run.csv"
    assert runner.invoke(app, ["simulate", "--schedule", "nominal:10", "-o", str(log)]).exit_code == 0
    registry = tmp_path / "r.sqlite"
    for target in not_regular:
        res = runner.invoke(app, ["analyze", str(log), "--registry", str(registry), "--annotate", str(target)])
        assert res.exit_code == 1 and "not a regular file" in res.stderr and "--annotate" in res.stderr, res.output
    assert not registry.exists()  # refused before the registry was opened


def test_writer_errors_are_log_write_errors(tmp_path):
    with pytest.raises(LogWriteError, match="cannot write"):
        with replaced_whole(tmp_path / "missing" / "x.csv"):
            pass
