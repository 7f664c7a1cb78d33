"""The C extension behind stage 1 (``fdi_audit.stage1._stage1``): built at install time,
nothing compiled or cached at run time, a stale build refused, every array it is given
checked, and the GIL released while it runs."""

import glob
import os
import shutil
import subprocess
import sys
import sysconfig
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

import fdi_audit
from fdi_audit.config import load_config
from fdi_audit.sim import parse_schedule, simulate
from fdi_audit.stage1 import ZoneTracker, _stage1, run_stage1

ROOT = Path(__file__).resolve().parents[1]


def run_python(code: str, cwd, package_parent=None) -> subprocess.CompletedProcess:
    """``python -c code`` importing the fdi_audit under ``package_parent`` (default: this
    test's)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(package_parent or Path(fdi_audit.__file__).parents[1])
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=cwd)


WHICH_TRACKER = ("import sys; from fdi_audit.config import load_config\n"
                 "try:\n"
                 "    from fdi_audit.stage1 import ZoneTracker; ZoneTracker(load_config()); refused = '-'\n"
                 "except ImportError as e:\n"
                 "    refused = str(e)\n"
                 "print(refused)\n"
                 "m = sys.modules.get('fdi_audit.stage1._stage1'); print(m and m.__file__)\n")


def test_stage1_runs_the_built_extension(tmp_path):
    """Stage 1 runs in the extension built for this interpreter, inside this fdi_audit."""
    out = run_python(WHICH_TRACKER, tmp_path)
    assert out.returncode == 0, out.stderr
    refused, path = out.stdout.splitlines()
    assert refused == "-"
    assert Path(path) == Path(fdi_audit.__file__).parent / "stage1" / ("_stage1" + sysconfig.get_config_var("EXT_SUFFIX"))


@pytest.mark.slow
@pytest.mark.parametrize("module, source", [("fdi_audit.stage1", "stage1/stage1_loop.h"),
                                            ("fdi_audit.stage2", "stage2/_ddc.c"),
                                            ("fdi_audit.logs.mcap_walk", "logs/_mcap.c")])
def test_an_extension_older_than_its_sources_is_refused(tmp_path, module, source):
    """A C source edited since the build (a source tree, an editable install): importing
    the module that uses the extension refuses, saying to rebuild; nothing runs stale code."""
    here = Path(fdi_audit.__file__).parent
    if not (here / source).is_file():
        pytest.skip("this fdi_audit is installed without its C sources: nothing can be stale")
    shutil.copytree(here, tmp_path / "fdi_audit", ignore=shutil.ignore_patterns("__pycache__"))
    code = f"import {module}"
    fresh = run_python(code, tmp_path, tmp_path)
    assert fresh.returncode == 0, fresh.stderr
    with open(tmp_path / "fdi_audit" / source, "a") as f:
        f.write("/* edited */\n")
    out = run_python(code, tmp_path, tmp_path)
    assert out.returncode != 0 and "built from other sources" in out.stderr and "rebuild" in out.stderr, out.stderr


def packed_state(preset: str = "default"):
    tracker = ZoneTracker(load_config(preset=preset))
    return tracker, list(tracker.arrays)


def test_advance_refuses_arrays_that_do_not_fit_the_state():
    """A wrong type, layout or length is a ValueError naming it, never a write out of bounds."""
    tracker, state = packed_state()
    u = y = np.zeros(500)

    def changed(slot, value):
        bad = list(state)
        bad[slot] = value
        return tuple(bad)

    def with_icfg(index, value):
        icfg = state[0].copy()
        icfg[index] = value
        return changed(0, icfg)

    readonly = state[4].copy()
    readonly.flags.writeable = False
    istate_full = state[4].copy()
    istate_full[_stage1.NTILES] = len(tracker.tile_end)
    wcount = state[18].copy()
    wcount[0] = -1
    cases = {
        "theta": changed(6, np.zeros(3)),
        "theta int": changed(6, np.zeros(4, np.int64)),
        "weps float32": changed(22, state[22].astype(np.float32)),
        "wy strided": changed(21, np.zeros(2 * len(state[21]))[::2]),
        "istate read-only": changed(4, readonly),
        "icfg int32": changed(0, state[0].astype(np.int32)),
        "P a list": changed(7, [0.0] * 16),
        "tile buffer full": changed(4, istate_full),
        "wcount negative": changed(18, wcount),
        "lags of the whole window": with_icfg(_stage1.LAGS, len(tracker.weps) + 1),
        "more scales than windows": with_icfg(_stage1.NSCALES, len(state[17]) + 1),
        "na + nb is not d": with_icfg(_stage1.NA, 3),
        "no tile buffer": with_icfg(_stage1.TILE_CAP, 0),
        "window zero": with_icfg(_stage1.WINDOW, 0),
        "noise parameters without els": with_icfg(_stage1.NC, 2),
        "a trace without a buffer": with_icfg(_stage1.TRACE_EVERY, 3),
        "an unknown estimator": with_icfg(_stage1.KIND, 9),
    }
    for name, bad in cases.items():
        with pytest.raises(ValueError, match="stage-1"):
            _stage1.advance(u, y, 0, bad)
        assert tracker.istate[_stage1.K] == 0, name  # nothing ran
    with pytest.raises(ValueError):
        _stage1.advance(u, y[:-1], 0, tuple(state))
    with pytest.raises(ValueError):
        _stage1.advance(u, y, 501, tuple(state))
    with pytest.raises(ValueError):
        _stage1.advance(u, y, 0, tuple(state[:-1]))
    u_ro = np.zeros(500)
    u_ro.flags.writeable = False  # the block itself is only read
    assert _stage1.advance(u_ro, u_ro, 0, tuple(state)) == (500, _stage1.BLOCK_END)
    assert tracker.istate[_stage1.K] == 500


def test_advance_lets_other_threads_run():
    """The loop runs without the GIL (stage 2 runs in a thread beside stage 1): another thread
    keeps running while one call advances over a block. On zeros no zone ever converges, so
    the call runs the whole block."""
    tracker, state = packed_state()
    z = np.zeros(2_000_000)
    stamps, stop = [], threading.Event()

    def beside():
        while not stop.is_set():
            stamps.append(time.perf_counter())
            time.sleep(0.001)

    thread = threading.Thread(target=beside)
    thread.start()
    time.sleep(0.01)
    t0 = time.perf_counter()
    out = _stage1.advance(z, z, 0, tuple(state))
    t1 = time.perf_counter()
    stop.set()
    thread.join()
    assert out == (len(z), _stage1.BLOCK_END)
    inside = [t for t in stamps if t0 + 0.2 * (t1 - t0) < t < t1 - 0.2 * (t1 - t0)]
    assert inside, f"no step of the other thread during the {t1 - t0:.2f} s call"


@pytest.mark.slow
def test_a_wheel_is_platform_tagged_and_the_built_tree_runs_its_extension(tmp_path):
    """``pip wheel`` of a clean copy of the project compiles the extension into a wheel tagged
    for this platform (no C sources, no editable build's module) and into the copy itself (a
    checkout runs it after ``pip install .``); installed from the wheel, stage 1 runs in it
    and gives this tree's stretches."""
    tree = tmp_path / "tree"
    shutil.copytree(ROOT, tree, ignore=shutil.ignore_patterns(".git", "__pycache__", "*.so", "*.pyd", "build", "dist",
                                                            ".venv", "venv", ".hypothesis", ".pytest_cache"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    str(tree), "-w", str(tmp_path)], check=True)
    (wheel,) = glob.glob(str(tmp_path / "*.whl"))
    assert not wheel.endswith("-none-any.whl")
    suffix = sysconfig.get_config_var("EXT_SUFFIX")
    built = [n for n in zipfile.ZipFile(wheel).namelist() if n.endswith((".so", ".pyd", ".c", ".h"))]
    assert "fdi_audit/stage1/_stage1" + suffix in built and all(n.endswith(suffix) for n in built)
    out = run_python(WHICH_TRACKER, tmp_path, tree)  # the copy, built in place
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0] == "-"
    assert Path(out.stdout.splitlines()[-1]).parent == tree / "fdi_audit" / "stage1"
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), wheel],
                   check=True)
    code = ("import sys; from fdi_audit.config import load_config; from fdi_audit.stage1 import run_stage1\n"
            "from fdi_audit.sim import parse_schedule, simulate\n"
            "r = simulate(parse_schedule('nominal:20,a:20'), seed=1, snr_db=40)\n"
            "s = run_stage1(r.u, r.y, load_config())\n"
            "print(sys.modules['fdi_audit.stage1._stage1'].__file__)\n"
            "print(repr([(x.kind, x.start, x.end, [p.theta.tolist() for p in x.patterns]) for x in s]))")
    out = run_python(code, tmp_path, target)
    assert out.returncode == 0, out.stderr
    where, stretches = out.stdout.splitlines()
    assert Path(where).is_relative_to(target)
    r = simulate(parse_schedule("nominal:20,a:20"), seed=1, snr_db=40)
    here = run_stage1(r.u, r.y, load_config())
    assert stretches == repr([(x.kind, x.start, x.end, [p.theta.tolist() for p in x.patterns]) for x in here])
