"""Configuration: presets, TOML files, validation messages."""

import pytest

from fdi_audit.config import Config, DetectionConfig, load_config
from fdi_audit.errors import ConfigError


def test_presets_and_file_overrides(tmp_path):
    assert load_config() == Config()
    paper = load_config(preset="paper")
    assert paper.detection.tests == ("energy", "trace") and paper.detection.energy_threshold == 0.01
    assert paper.estimator.name == "rls"
    f = tmp_path / "fdi.toml"
    f.write_text('preset = "paper"\n[detection]\nwindow = 120\n[model]\nnk = 2\n')
    cfg = load_config(f)
    assert cfg.detection.window == 120 and cfg.model.nk == 2 and cfg.detection.energy_threshold == 0.01


@pytest.mark.parametrize("text,words", [
    ("[detection]\nwindo = 3\n", ["unknown key", "windo", "window"]),
    ("[detecton]\n", ["unknown section"]),
    ("[detection]\nwindow = 3\n", ["window must be a whole number in 10.."]),
    ("[detection]\ntests = ['energy', 'magic']\n", ["magic"]),
    ("[clustering]\naccept = 10.0\nnew = 5.0\n", ["accept (A) < new (B)"]),
    ("[estimator]\nforgetting = 1.5\n", ["forgetting"]),
    ("not toml = = =", ["not valid TOML"]),
    ('preset = "nope"\n', ["unknown preset"]),
])
def test_bad_config_files_say_what_is_wrong(tmp_path, text, words):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(f)
    for w in words:
        assert w in str(err.value)


def test_missing_config_file():
    with pytest.raises(ConfigError, match="not found"):
        load_config("/nonexistent/fdi.toml")


def test_parameter_scales_must_start_at_one():
    with pytest.raises(ConfigError, match="starting at 1"):
        DetectionConfig(parameter_scales=(2, 3))


def test_a_config_nested_too_deeply_is_one_clear_error(tmp_path):
    """tomllib raised RecursionError on `x = [[[...]]]` 50 000 deep: 'internal error'
    (bench/hostile.py config/deep-nesting)."""
    path = tmp_path / "deep.toml"
    path.write_text("x = " + "[" * 50000 + "]" * 50000 + "\n")
    with pytest.raises(ConfigError, match="too deeply"):
        load_config(path)
