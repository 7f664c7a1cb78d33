"""`calibrate`: what the default pipeline derives from a log, and a config that loads."""

import numpy as np
import pytest

from fdi_audit.stage1.calibration import calibrate, calibrated_config_toml
from fdi_audit.config import Config, load_config
from fdi_audit.sim import parse_schedule, simulate


@pytest.mark.parametrize("noise,expected", [({"snr_db": 40}, "sriv"), ({"equation_noise_std": 0.002}, "rls")])
def test_calibrate_finds_the_noise_structure_and_the_papers_window(tmp_path, noise, expected):
    r = simulate(parse_schedule("nominal:60"), seed=2, **noise)
    report = calibrate(r.u, r.y, 0.02, Config())
    assert report["estimator"] == expected
    truth = r.truth["conditions"]["nominal"]["arx"]["theta"]
    np.testing.assert_allclose(report["theta"][:2], truth[:2], atol=0.02)
    # slowest closed-loop pole -3.2 1/s: tau = 0.31 s; six of them is about 94 samples
    assert report["slowest_time_constant_s"] == pytest.approx(1 / 3.2, rel=0.1)
    assert 85 <= report["suggested_window"] <= 105
    path = tmp_path / "fdi.toml"
    path.write_text(calibrated_config_toml(report, Config()))
    cfg = load_config(path)
    assert cfg.estimator.name == expected
    assert cfg.clustering.accept == pytest.approx(report["thresholds"]["accept_A"])


@pytest.mark.slow
def test_calibrate_command_prints_and_writes_a_config_analyze_accepts(tmp_path):
    from typer.testing import CliRunner

    from fdi_audit.cli import app

    runner = CliRunner()
    log, cfg = tmp_path / "run.csv", tmp_path / "fdi.toml"
    assert runner.invoke(app, ["simulate", "-o", str(log), "--schedule", "nominal:40", "--snr", "40"]).exit_code == 0
    res = runner.invoke(app, ["calibrate", str(log), "--write", str(cfg)])
    assert res.exit_code == 0, res.output
    assert "output-error -> estimator sriv" in res.stdout and cfg.exists()
    res = runner.invoke(app, ["analyze", str(log), "--config", str(cfg), "--json",
                              "--registry", str(tmp_path / "r.sqlite")])
    assert res.exit_code == 0, res.output
    assert '"name": "sriv"' in res.stdout


def test_calibrate_of_a_log_too_short_for_the_detector_is_one_clear_error(tmp_path):
    """A 10-row CSV gave 'internal error: ValueError: matmul ...' in calibrate, while
    analyze refused it as too short (bench/hostile.py csv/ten-rows/calibrate)."""
    from typer.testing import CliRunner

    from fdi_audit.cli import app

    log = tmp_path / "ten.csv"
    log.write_text("t,u,y\n" + "".join(f"{k * 0.02},{k % 2},{k * 0.1}\n" for k in range(10)))
    result = CliRunner().invoke(app, ["calibrate", str(log)])
    assert result.exit_code == 1 and result.stderr.startswith("fdi-audit: error: the log has 10 samples")
