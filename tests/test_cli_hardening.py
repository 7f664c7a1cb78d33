"""Issue 14 (hardening) defects of the CLI and the configuration: config validation (10), a
user who cannot write the install or a home (12), --debug on every command (21), help text in
square brackets (22), the lazy-import race (23), and careless arguments to every command."""

import os
import pwd
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import threading
from pathlib import Path

import pytest
from typer.testing import CliRunner

import fdi_audit
from fdi_audit.cli import app
from fdi_audit.config import ESTIMATOR_NAMES, Config, load_config
from fdi_audit.errors import ConfigError, LogReadError

REPO = Path(__file__).resolve().parents[1]
PAPER_LOG = REPO / "sample_logs" / "paper.csv"  # 7500 samples of the paper's servo
runner = CliRunner()


def run(*args, env=None):
    return runner.invoke(app, [str(a) for a in args], env=env)


def one_clean_error(res, *words):
    """Exit 1, one 'fdi-audit: error:' line on stderr holding ``words``, no traceback."""
    err = res.stderr.strip()
    assert res.exit_code == 1, (res.exit_code, res.output)
    assert len(err.splitlines()) == 1 and err.startswith("fdi-audit: error: "), err
    assert "internal error" not in err and "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    for w in words:
        assert w in err, (w, err)
    return err


def config_file(tmp_path, text: str | bytes, name="fdi.toml") -> Path:
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


# ---- defect 10: config validation -------------------------------------------------------

BAD_SETTINGS = [
    # the cases: TypeError, MemoryError (2.9 TiB), silently accepted
    ("[detection]\nwindow = 150.5\n", ["[detection] window", "whole number in 10..1000000", "150.5"]),
    ("[detection]\nwindow = inf\n", ["[detection] window", "inf"]),
    ("[detection]\nwindow = 100000000000\n", ["[detection] window", "10..1000000", "100000000000"]),
    ("[clustering]\naccept = -1.0\n", ["[clustering] accept", "> 0", "-1.0"]),
    # bool is an int (and True == 1) in Python; TOML tells them apart
    ("[detection]\nwindow = true\n", ["[detection] window", "True"]),
    ("[estimator]\nforgetting = true\n", ["[estimator] forgetting", "(0, 1]", "True"]),
    ("[clustering]\nmax_condition = true\n", ["[clustering] max_condition", "True"]),
    ("[model]\nna = false\n", ["[model] na", "False"]),
    ('[detection]\nwindow = "150"\n', ["[detection] window", "'150'"]),
    ("[detection]\nlags = 0\n", ["[detection] lags", "1..149"]),
    ("[detection]\nlags = 150\n", ["[detection] lags", "1..149"]),
    ('[detection]\ntests = "energy"\n', ["[detection] tests", "list"]),
    ("[detection]\ntests = 3\n", ["[detection] tests", "list"]),
    ("[detection]\ntests = []\n", ["enable at least one"]),
    ('[detection]\ntests = ["energy", "energy"]\n', ["more than once"]),
    ('[detection]\ntests = ["energy", "magic"]\n', ["magic", "whiteness"]),
    ("[detection]\nparameter_scales = [1, 2.5]\n", ["parameter_scales"]),
    ("[detection]\nparameter_scales = 2\n", ["parameter_scales"]),
    ("[detection]\nparameter_scales = [1, 100000]\n", ["longest parameter-test window"]),
    ("[detection]\nenergy_threshold = -1.0\n", ["[detection] energy_threshold", "> 0"]),
    ("[detection]\nenergy_threshold = 0\n", ["[detection] energy_threshold", "> 0"]),
    ("[detection]\ntrace_threshold = nan\n", ["[detection] trace_threshold", "nan"]),
    ("[detection]\nenergy_alpha = 0.5\n", ["[detection] energy_alpha", "(0, 0.5)"]),
    ("[detection]\nparameter_alpha = nan\n", ["[detection] parameter_alpha", "nan"]),
    ("[detection]\nwhiteness_z = -1.96\n", ["[detection] whiteness_z", "> 0"]),
    ("[detection]\nmean_z = inf\n", ["[detection] mean_z", "inf"]),
    ("[detection]\ncommit_lag = -1\n", ["[detection] commit_lag", "0..100000000"]),
    ("[detection]\ncommit_lag = 1.5\n", ["[detection] commit_lag", "whole number"]),
    ("[model]\nna = -1\n", ["[model] na", "0..20"]),
    ("[model]\nnb = 0\n", ["[model] nb", "1..20"]),
    ("[model]\nnk = 2.5\n", ["[model] nk", "whole number"]),
    ("[model]\nnk = -1\n", ["[model] nk", "0..10000"]),
    ("[model]\nna = 12\nnb = 12\n", ["na + nb must be at most 20"]),
    ("[model]\nnk = 700\n", ["longest lag", "= 701", "window N = 150"]),  # was a ValueError in stage 1
    ("[estimator]\np0 = 0\n", ["[estimator] p0", "> 0"]),
    ("[estimator]\np0 = -inf\n", ["[estimator] p0", "-inf"]),
    ("[estimator]\nforgetting = 0\n", ["[estimator] forgetting", "(0, 1]"]),
    ("[estimator]\nforgetting = nan\n", ["[estimator] forgetting", "nan"]),
    ("[estimator]\nforgetting = 1.5\n", ["[estimator] forgetting", "(0, 1]"]),
    ("[estimator]\nprocess_noise = -1e-3\n", ["[estimator] process_noise", ">= 0"]),
    ("[estimator]\nprocess_noise = nan\n", ["[estimator] process_noise", "nan"]),
    ("[estimator]\nnc = 11\n", ["[estimator] nc", "0..10"]),
    ("[estimator]\nnc = true\n", ["[estimator] nc", "True"]),
    ("[estimator]\nname = 3\n", ["[estimator] name", "3", "rls"]),
    ('[estimator]\nname = "bogus"\n', ["[estimator] name", "bogus", "rls"]),
    ("[clustering]\naccept = 0\n", ["[clustering] accept", "> 0"]),
    ("[clustering]\naccept = nan\n", ["[clustering] accept", "nan"]),
    ("[clustering]\nnew = inf\n", ["[clustering] new", "inf"]),
    ("[clustering]\nnew = -5.0\n", ["[clustering] new", "> 0"]),
    ("[clustering]\naccept = 10.0\nnew = 5.0\n", ["accept (A) < new (B)"]),
    ("[clustering]\naccept_alpha = 0.5\n", ["[clustering] accept_alpha", "(0, 0.5)"]),
    ("[clustering]\nnew_alpha = 0.01\n", ["new_alpha < accept_alpha"]),
    ("[clustering]\nnew_alpha = nan\n", ["[clustering] new_alpha", "nan"]),
    ("[clustering]\nr0 = 0\n", ["[clustering] r0", "> 0"]),
    ("[clustering]\nfloor = 0\n", ["[clustering] floor", "(0, 1]"]),
    ("[clustering]\nfloor = 1.5\n", ["[clustering] floor", "(0, 1]"]),
    ("[clustering]\nmax_condition = 0.5\n", ["[clustering] max_condition", ">= 1"]),
    # the file's structure
    ("window = 150\n", ["unknown section [window]", "[detection]"]),
    ("detection = 3\n", ["must be a section [detection]"]),
    ('[detection]\nwindo = 3\n', ["unknown key(s) windo", "window"]),
    ("preset = 3\n", ["unknown preset 3"]),
    ('preset = "nope"\n', ["unknown preset 'nope'"]),
    ("not toml = = =", ["is not valid TOML"]),
    (b"[detection]\nwindow = 120 # \xff\xfe\n", ["is not UTF-8 text"]),
]


@pytest.mark.parametrize("text,words", BAD_SETTINGS, ids=[str(i) for i in range(len(BAD_SETTINGS))])
def test_defect_10_every_bad_setting_is_one_clear_config_error(tmp_path, text, words):
    """Every field's type and range (NaN, inf, <= 0, bool for int, float for int, strings)
    is checked; the message names the file, the field and the allowed range."""
    path = config_file(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    message = str(err.value)
    assert message.startswith(f"config file {path}: ") or "preset" in message or "TOML" in message \
        or "UTF-8" in message, message
    assert str(path) in message and "\n" not in message
    for w in words:
        assert w in message, (w, message)


def test_defect_10_the_cli_refuses_bad_config_files_before_touching_the_registry(tmp_path):
    """The issue's window = 150.5 / inf / 1e11 and accept = -1.0 through analyze: one line,
    exit 1, and the registry is never created."""
    reg = tmp_path / "reg.sqlite"
    for text in ("[detection]\nwindow = 150.5\n", "[detection]\nwindow = inf\n",
                 "[detection]\nwindow = 100000000000\n", "[clustering]\naccept = -1.0\n"):
        cfg = config_file(tmp_path, text)
        one_clean_error(run("analyze", PAPER_LOG, "--config", cfg, "--registry", reg), str(cfg))
    one_clean_error(run("calibrate", PAPER_LOG, "--config", cfg), str(cfg), "[clustering] accept")
    assert not reg.exists()


def test_defect_10_config_paths_that_are_not_files(tmp_path):
    """--config DIR was an IsADirectoryError; a FIFO must not block; a symlink loop, a huge
    file and a missing file get one line each."""
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    loop = tmp_path / "loop.toml"
    loop.symlink_to(loop)
    huge = config_file(tmp_path, "#" * (1 << 20) + "\n", "huge.toml")
    cases = [(tmp_path, "is a directory"), (fifo, "not a regular file"), (loop, "cannot read"),
             (huge, "larger than 1 MiB"), (tmp_path / "missing.toml", "not found")]
    for path, words in cases:
        got = []
        worker = threading.Thread(target=lambda: got.append(run("analyze", PAPER_LOG, "--config", path)), daemon=True)
        worker.start()
        worker.join(60)
        assert not worker.is_alive(), f"--config {path} blocked"
        one_clean_error(got[0], str(path), words)


CLI_OVERRIDES = [
    (["--window", "0"], ["--window 0", "[detection] window", "10..1000000"]),
    (["--window", "-5"], ["--window -5", "10..1000000"]),
    (["--window", "100000000000"], ["--window 100000000000", "10..1000000"]),
    (["--lags", "99999999999999999999999"], ["--lags", "1..149"]),
    (["--accept", "nan"], ["--accept nan", "[clustering] accept", "nan"]),
    (["--accept", "-1"], ["--accept -1", "> 0"]),
    (["--new", "0"], ["--new 0", "> 0"]),
    (["--accept", "5", "--new", "3"], ["accept (A) < new (B)"]),
    (["--forgetting", "2"], ["--forgetting 2", "(0, 1]"]),
    (["--forgetting", "nan"], ["--forgetting nan", "(0, 1]"]),
    (["--p0", "inf"], ["--p0 inf", "> 0"]),
    (["--p0", "-1"], ["--p0 -1", "> 0"]),
    (["--energy-threshold", "0"], ["--energy-threshold 0", "> 0"]),
    (["--trace-threshold", "nan"], ["--trace-threshold nan"]),
    (["--na", "-1"], ["--na -1", "0..20"]),
    (["--nb", "0"], ["--nb 0", "1..20"]),
    (["--nk", "700"], ["--nk 700", "longest lag", "window"]),
    (["--estimator", "xyz"], ["--estimator xyz", "xyz", "rls"]),
    (["--tests", ""], ["enable at least one"]),
    (["--tests", ",,,"], ["enable at least one"]),
    (["--tests", "energy,energy"], ["more than once"]),
    (["--tests", "energy,bogus"], ["bogus"]),
    (["--preset", "xyz"], ["unknown preset 'xyz'"]),
]


@pytest.mark.parametrize("options,words", CLI_OVERRIDES, ids=[" ".join(o) for o, _ in CLI_OVERRIDES])
def test_defect_10_bad_command_line_settings_name_the_option(tmp_path, options, words):
    reg = tmp_path / "reg.sqlite"
    one_clean_error(run("analyze", PAPER_LOG, *options, "--registry", reg), *words)
    assert not reg.exists()


def test_defect_10_settings_are_checked_together_not_section_by_section(tmp_path):
    """A dead time that needs a longer window is fine when both are given, in either order."""
    cfg = load_config(config_file(tmp_path, "[model]\nnk = 200\n[detection]\nwindow = 300\n"))
    assert (cfg.model.nk, cfg.detection.window) == (200, 300)
    both = Config().with_settings({"model": {"nk": 200}, "detection": {"window": 300}})
    assert both == cfg
    with pytest.raises(ConfigError, match="longest lag"):
        Config().with_settings({"model": {"nk": 200}})


def test_defect_10_numbers_are_stored_as_their_type():
    """A TOML int for a float field becomes a float, an int-valued field stays an int; the
    presets and the round trip through as_dict pass the checks."""
    cfg = Config().with_settings({"estimator": {"p0": 100}, "detection": {"window": 200}})
    assert type(cfg.estimator.p0) is float and type(cfg.detection.window) is int

    assert Config.from_dict(cfg.as_dict()) == cfg
    assert load_config(preset="paper").detection.window == 100


def test_defect_10_a_window_longer_than_the_log_says_so(tmp_path):
    """The log's length is known only once it is read: the detector's check says what is
    too short and which option to change."""
    log = tmp_path / "short.csv"
    assert run("simulate", "--schedule", "nominal:4", "-o", log).exit_code == 0  # 200 samples
    one_clean_error(run("analyze", log, "--window", "150", "--registry", "sqlite://"),
                    "the log has 200 samples", "two windows of N = 150", "--window")


def test_defect_10_estimator_names_are_the_ones_stage1_runs():
    from fdi_audit.stage1.tracker import KINDS

    assert set(ESTIMATOR_NAMES) == set(KINDS)


# ---- defect 12: a user who cannot write the install or a home -------------------------

def runs_as_nobody(python: str, code: str, cwd: Path, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(["setpriv", "--reuid=nobody", "--regid=nogroup", "--clear-groups", python, "-c", code],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=900)


def python_for_nobody(site: str, cwd: Path, env: dict) -> str | None:
    """An interpreter of this version that user nobody can run and that imports fdi_audit
    from this environment (the venv's own may live under a home nobody cannot enter)."""
    version = f"{sys.version_info.major}.{sys.version_info.minor}"
    probe = f"import site; site.addsitedir({site!r}); import sys, fdi_audit; print('%d.%d' % sys.version_info[:2])"
    for python in (sys.executable, os.path.realpath(sys.executable), f"/usr/bin/python{version}"):
        try:
            out = runs_as_nobody(python, probe, cwd, env)
        except (OSError, subprocess.SubprocessError):
            continue
        if out.returncode == 0 and out.stdout.strip() == version:
            return python
    return None


SHARED_TMP = Path("/tmp")  # nobody's temp dir


@pytest.fixture
def as_nobody():
    """run(code) -> CompletedProcess of ``python -c code`` as user nobody (HOME unwritable)
    in a world-readable folder holding paper.csv, with this environment's site-packages."""
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and setpriv to run as another user")
    try:
        pwd.getpwnam("nobody")
    except KeyError:
        pytest.skip("no user nobody")
    work = Path(tempfile.mkdtemp(prefix="fdi-nobody-"))
    work.chmod(0o755)
    shutil.copy(PAPER_LOG, work / "paper.csv")
    (work / "paper.csv").chmod(0o644)
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": "/nonexistent", "LANG": "C.UTF-8",
           "TMPDIR": str(SHARED_TMP)}
    site = sysconfig.get_paths()["purelib"]
    python = python_for_nobody(site, work, env)
    if python is None:
        shutil.rmtree(work)
        pytest.skip("user nobody cannot run this Python or read this environment")
    package = Path(fdi_audit.__file__).parent
    check = (f"import os; print(any(os.access(p, os.W_OK) for p in ({str(package / 'kernel')!r}, "
             f"{str(package / 'kernel' / '__pycache__')!r})))")
    if runs_as_nobody(python, check, work, env).stdout.strip() != "False":
        shutil.rmtree(work)
        pytest.skip("user nobody can write the source tree here")
    yield lambda code: runs_as_nobody(python, f"import site; site.addsitedir({site!r}); {code}", work, env)
    shutil.rmtree(work, ignore_errors=True)


@pytest.mark.slow
def test_defect_12_analyze_works_for_a_user_who_cannot_write_the_install_or_home(as_nobody):
    """As user nobody (no writable HOME, site-packages or source tree) the C extensions load
    and analyze runs: nothing is compiled or cached at run time (stage 1 has no other path
    than its extension)."""
    out = as_nobody("import os, sys, fdi_audit.logs._mcap, fdi_audit.stage1._stage1; "
                    "sys.argv = ['fdi-audit', "
                    "'analyze', 'paper.csv', '--registry', 'sqlite://', '--json']; from fdi_audit.cli import main; "
                    "main()")
    assert out.returncode == 0, out.stderr[-2000:]
    assert '"schema": "fdi-audit/analysis-1"' in out.stdout
    assert "no locator" not in out.stderr and "internal error" not in out.stderr


# ---- defect 21: --debug on every command -----------------------------------------------

def command_paths(group=None, path=()):
    import typer

    group = group or typer.main.get_command(app)
    yield list(path), group
    for name, sub in getattr(group, "commands", {}).items():
        yield from command_paths(sub, (*path, name))


@pytest.mark.parametrize("path", [p for p, c in command_paths() if not hasattr(c, "commands")],
                         ids=lambda p: " ".join(p))
def test_defect_21_every_command_takes_debug(path):
    """The hint says 'rerun with --debug'; `fdi-audit analyze --debug` was 'No such option'."""
    res = run(*path, "--debug", "--help")
    assert res.exit_code == 0, res.output
    assert "--debug" in res.stdout


def test_defect_21_debug_before_or_after_the_command_shows_the_traceback(tmp_path):
    missing = tmp_path / "missing.csv"
    for args in (["analyze", missing, "--debug"], ["--debug", "analyze", missing]):
        res = run(*args)
        assert isinstance(res.exception, LogReadError), (args, res.output)
    one_clean_error(run("analyze", missing), "not found")  # and off again without it


# ---- defect 22: help text in square brackets -------------------------------------------

def test_defect_22_help_shows_every_word_of_every_option():
    """'Sample time [s]' showed as 'Sample time ;' (rich markup ate '[s]', '[name=servo]',
    '[model], [estimator], ...'); check every option's and command's help text."""
    squeeze = lambda text: re.sub(r"[\s\b│╭╮╰╯─]+", "", text)  # noqa: E731  (wrapping, click's \b, boxes)
    missing = []
    for path, command in command_paths():
        shown = squeeze(run(*path, "--help", env={"COLUMNS": "120"}).stdout)
        texts = [p.help for p in command.params if getattr(p, "help", None)]
        texts += (command.help or "").split("\n\n")
        missing += [(path, t) for t in texts if squeeze(t) not in shown]
    assert not missing
    analyze = run("analyze", "--help").stdout
    assert "Sample time [s];" in " ".join(analyze.split())
    assert "--annotate run-annotated.mcap" in analyze  # an example is printed as written, not broken at "-"


# ---- defect 23: the lazy-import race ----------------------------------------------------

def test_defect_23_no_lazy_loader_anywhere():
    sources = [p for p in Path(fdi_audit.__file__).parent.rglob("*.py") if "LazyLoader" in p.read_text()]
    assert not sources


RACE = """
import threading
import numpy as np
barrier, errors = threading.Barrier(4), []
def work():
    barrier.wait()
    try:
        from fdi_audit.stage2 import apply_floor
        from fdi_audit.stage2.ddc import cap_condition
        apply_floor(2 * np.eye(2), np.eye(2), 1.0)
        cap_condition(np.eye(3), 10.0)
    except Exception as err:
        errors.append(repr(err))
threads = [threading.Thread(target=work) for _ in range(4)]
[t.start() for t in threads]
[t.join() for t in threads]
print(errors)
"""


@pytest.mark.slow
def test_defect_23_clustering_loads_from_several_threads_at_once():
    """Lazily loaded clustering.native raised AttributeError in 3 of 3 runs (Python 3.11)."""
    for _ in range(3):
        out = subprocess.run([sys.executable, "-c", RACE], capture_output=True, text=True, timeout=300)
        assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr


def test_defect_23_help_imports_neither_stage2_nor_numpy():
    code = ("import sys; from fdi_audit.cli import app; print(sorted(m for m in ('fdi_audit.stage2', "
            "'rich', 'numpy', 'scipy', 'sqlalchemy', 'pyarrow') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


# ---- careless arguments ----------------------------------------------------------------

@pytest.mark.parametrize("args,words", [
    (["--seed", "-1"], ["--seed -1", ">= 0"]),  # was ValueError
    (["--snr", "nan"], ["--snr nan"]),  # was silently no noise
    (["--noise-std", "-1"], ["--noise-std -1", ">= 0"]),  # was silently no noise
    (["--equation-noise", "-1"], ["--equation-noise -1"]),
    (["--sample-time", "0"], ["--sample-time 0", "> 0"]),  # was silently 0.02
    (["--sample-time", "nan"], ["--sample-time nan"]),  # was ValueError
    (["--sample-time", "1e-12"], ["samples, more than 10000000"]),  # was MemoryError (27 TiB)
    (["--schedule", "nominal:1e12"], ["samples, more than 10000000"]),  # was MemoryError
    (["--schedule", "nominal:inf"], ["inf samples"]),  # was OverflowError
    (["--operating-point", "inf"], ["--operating-point inf"]),
    (["--set", "La=nan"], ["La=nan", "finite"]),
    (["--schedule", "F=inf:10"], ["F=inf", "finite"]),
    (["--set", "J=0"], ["cannot be simulated", "ZeroDivisionError"]),  # was ZeroDivisionError
    (["--set", "J=1e-300"], ["cannot be simulated"]),  # was LinAlgError
    (["--schedule", "garbage"], ["CONDITION:SECONDS"]),
    (["--plant", "xyz"], ["unknown plant"]),
])
def test_careless_simulate_options_are_clean_errors(tmp_path, args, words):
    out = tmp_path / "run.csv"
    one_clean_error(run("simulate", "-o", out, *args), *words)
    assert not out.exists()


def test_careless_msd_plant_gets_its_own_default_schedule(tmp_path):
    """`simulate --plant msd` failed with "unknown msd condition 'a'" (the servo's schedule)."""
    res = run("simulate", "--plant", "msd", "-o", tmp_path / "msd.csv")
    assert res.exit_code == 0, res.output
    assert "4 conditions" in res.stdout


def test_careless_output_paths_are_refused_before_the_analysis(tmp_path):
    """--plot to .xyz was an internal error after the run was stored; a directory or a name
    without a suffix was written as NAME.png while 'wrote NAME' was printed."""
    reg = tmp_path / "reg.sqlite"
    (tmp_path / "adir").mkdir()
    cases = [("--plot", tmp_path / "out.xyz", "unknown image format .xyz"),
             ("--plot", tmp_path / "noext", "(no suffix)"),
             ("--plot", tmp_path / "adir", "is a directory"),
             ("--plot", tmp_path / "missing" / "x.png", "does not exist"),
             ("--annotate", tmp_path / "adir", "is a directory"),
             ("--annotate", tmp_path / "missing" / "x.mcap", "does not exist")]
    for option, path, words in cases:
        one_clean_error(run("analyze", PAPER_LOG, option, path, "--registry", reg), option, words)
    assert not reg.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["adir"]
    one_clean_error(run("plot", PAPER_LOG, "-o", tmp_path / "x.xyz"), "-o", "unknown image format")
    one_clean_error(run("plot", PAPER_LOG, "-o", tmp_path / "x.png", "--figure", "bogus"), "--figure", "overview")
    one_clean_error(run("report", PAPER_LOG, "--html", tmp_path / "adir"), "--html", "is a directory")


def test_careless_same_column_for_input_and_output_is_refused(tmp_path):
    """`--input y --output y` analysed y against itself, exit 0, without a word."""
    same = "--input and --output both pick 'y'"
    one_clean_error(run("analyze", PAPER_LOG, "--input", "y", "--output", "y", "--registry", "sqlite://"), same)
    one_clean_error(run("calibrate", PAPER_LOG, "--input", "y", "--output", "y"), same)
