"""The compiled stage 1 (the C extension ``fdi_audit.kernel._stage1``) against the readable
reference ZoneTracker: the same stretches and decisions, the same estimator to the last bit,
and the same pattern thetas and covariances to rounding (the loop updates each window's
inverse by rank-one steps where the reference inverts it); the extension is what
``make_tracker`` uses, checks what it is given and lets other threads run."""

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
from fdi_audit.kernel import _stage1
from fdi_audit.kernel.tracker import CompiledZoneTracker
from fdi_audit.pipeline import ZoneTracker, make_tracker, run_stage1
from fdi_audit.sim import parse_schedule, simulate

ROOT = Path(__file__).resolve().parents[1]

SCHEDULE = parse_schedule("nominal:30,a:30,b:30,c:30")
NOISES = {"40dB": dict(snr_db=40), "30dB": dict(snr_db=30), "equation": dict(equation_noise_std=0.002)}


def flat(stretches):
    return [(s.kind, s.start, s.end, s.detected_at, s.test, len(s.patterns)) for s in stretches]


#: the window fits' tolerance against the reference, relative to the norm of theta (of cov /
#: trace(cov)): the loop keeps each window's inverse of Z'Phi by Sherman-Morrison steps (an
#: exact inverse every 32, stage1_loop.h) where the reference runs Gauss-Jordan each sample;
#: their rounding differs by about cond(Z'Phi) * 1e-16 a step, and these logs' windows have
#: cond up to ~1e6 (SRIV at 30 dB: 2e-10 seen)
FIT_RTOL = 1e-8
#: the scale of cov, the residual variance (yy - 2 theta'r + theta'R theta) / (N - d): its sum
#: cancels yy to the residual, 4-5 digits at 40 dB, and for IV moves to first order with theta
#: (auto at 40 dB: 5e-7 seen)
NV_RTOL = 1e-5


def close(a, b, rtol=FIT_RTOL):
    return np.linalg.norm(a - b) <= rtol * np.linalg.norm(a)


def assert_identical(u, y, cfg, noise_free=False):
    """The same stretches, tiles and decisions as the reference; thetas to FIT_RTOL, covs in
    shape (cov / trace) to FIT_RTOL and in scale (trace) to NV_RTOL. noise_free: a log without
    noise, whose windows' residual variance is what rounding leaves of its sum in either
    computation (0 where that rounds below 0): the scale is not compared."""
    ref = run_stage1(u, y, cfg, kernel="reference")
    fast = run_stage1(u, y, cfg, kernel="compiled")
    assert flat(fast) == flat(ref)
    for a, b in zip(ref, fast):
        for p, q in zip(a.patterns, b.patterns):
            assert (p.start, p.end) == (q.start, q.end)
            assert close(p.theta, q.theta)
            tp, tq = np.trace(p.cov), np.trace(q.cov)
            if not noise_free:
                assert abs(tp - tq) <= NV_RTOL * tp
            if tp > 0 and tq > 0:
                assert close(p.cov / tp, q.cov / tq)
    return ref


@pytest.mark.slow  # seconds of the reference tracker
@pytest.mark.parametrize("noise", sorted(NOISES))
@pytest.mark.parametrize("estimator", ["rls", "els", "iv", "sriv", "auto", "kalman"])
def test_compiled_equals_reference(estimator, noise):
    """Every pattern to rounding; for kalman too: patterns are window fits of the data, and the
    decisions that place them (made on its estimate, which rounds differently) are the same."""
    r = simulate(SCHEDULE, seed=3, **NOISES[noise])
    ref = assert_identical(r.u, r.y, load_config().with_overrides("estimator", name=estimator))
    assert sum(len(s.patterns) for s in ref) > 0 or estimator == "sriv"


def test_a_short_log_identical():
    """The fast run's check: a few changes, every pattern to rounding."""
    r = simulate(parse_schedule("nominal:15,a:15,nominal:15"), seed=3, snr_db=40)
    ref = assert_identical(r.u, r.y, load_config())
    assert sum(len(s.patterns) for s in ref) > 0


@pytest.mark.slow  # seconds of the reference tracker
def test_stuck_start_up_refresh_identical():
    """The mass-spring-damper's biased least-squares start-up never converges: the zone is
    refreshed after 4 N samples (ZoneTracker.stuck), in both paths alike."""
    from fdi_audit.sim import PLANTS

    msd = PLANTS["msd"]
    r = simulate(parse_schedule("nominal:90,spring-loss:90", msd), seed=2, snr_db=40,
                 sample_time=msd.sample_time, base=msd.params)
    ref = assert_identical(r.u, r.y, load_config())
    assert [s.kind for s in ref] == ["transition", "converged", "transition", "converged"]


@pytest.mark.slow  # seconds of the reference tracker
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_preset_identical(seed):
    r = simulate(SCHEDULE, seed=seed, snr_db=40 if seed else None)
    ref = assert_identical(r.u, r.y, load_config(preset="paper"), noise_free=not seed)
    assert len(ref) > 1


@pytest.mark.slow  # seconds of the reference tracker
@pytest.mark.parametrize("tests", [("whiteness", "mean", "energy", "trace"), ("energy", "parameter"),
                                   ("mean", "parameter", "trace")])
def test_every_residual_test_identical(tests):
    r = simulate(parse_schedule("nominal:30,a:30"), seed=5, snr_db=40)
    cfg = load_config().with_overrides("detection", tests=tests, parameter_scales=(1, 2, 3))
    assert_identical(r.u, r.y, cfg)


@pytest.mark.slow  # seconds of the reference tracker
@pytest.mark.parametrize("na, nb, nk", [(1, 3, 2), (2, 1, 1)])  # the kernel for 4 parameters, the general one
def test_model_orders_and_forgetting_identical(na, nb, nk):
    r = simulate(parse_schedule("nominal:30,b:30"), seed=7, snr_db=40)
    cfg = (load_config().with_overrides("model", na=na, nb=nb, nk=nk)
           .with_overrides("estimator", name="sriv", forgetting=0.999)
           .with_overrides("detection", window=60, commit_lag=0))
    assert_identical(r.u, r.y, cfg)


@pytest.mark.slow  # seconds of the reference tracker
@pytest.mark.parametrize("nc", [0, 3])
def test_els_noise_orders_identical(nc):
    r = simulate(parse_schedule("nominal:30,b:30"), seed=7, snr_db=30)
    assert_identical(r.u, r.y, load_config().with_overrides("estimator", name="els", nc=nc))


@pytest.mark.slow  # seconds of the reference tracker
def test_blocks_equal_whole_and_tile_buffer_refills():
    """Blocks of 997 samples and a tile buffer of 2 give the whole log's result bit for bit (the
    loop's state, its windows' inverses included, carries over between calls), and the
    reference's to rounding."""
    r = simulate(SCHEDULE, seed=4, snr_db=40)
    cfg = load_config()
    ref = run_stage1(r.u, r.y, cfg, kernel="reference")
    whole = run_stage1(r.u, r.y, cfg, kernel="compiled")
    tracker = CompiledZoneTracker(cfg, tile_capacity=2)
    for i in range(0, len(r.y), 997):
        tracker.feed(r.u[i:i + 997], r.y[i:i + 997])
    blocks = tracker.finish()
    assert flat(blocks) == flat(whole) == flat(ref)
    pairs = [(p, q, o) for a, b, c in zip(whole, blocks, ref) for p, q, o in zip(a.patterns, b.patterns, c.patterns)]
    assert pairs and all(np.array_equal(p.theta, q.theta) and np.array_equal(p.cov, q.cov) for p, q, _ in pairs)
    assert all(close(o.theta, q.theta) for _, q, o in pairs)


@pytest.mark.parametrize("process_noise", [0.0, 1e-6])
def test_kalman_estimate_equals_filterpy_to_rounding(process_noise):
    """The C loop's kalman (P + q I, then the RLS update) against filterpy's KalmanFilter (its
    Joseph-form update rounds differently): the same estimate and covariance to rounding."""
    r = simulate(parse_schedule("nominal:20,a:20"), seed=3, snr_db=40)
    cfg = load_config().with_overrides("estimator", name="kalman", process_noise=process_noise)
    ref = make_tracker(cfg, kernel="reference").feed(r.u, r.y)
    fast = make_tracker(cfg, kernel="compiled").feed(r.u, r.y)
    assert type(fast) is CompiledZoneTracker
    assert flat(fast.finish()) == flat(ref.finish())
    assert np.allclose(fast.estimator.theta, ref.estimator.theta, rtol=1e-9, atol=0)
    assert np.allclose(fast.estimator.P, ref.estimator.P, rtol=1e-7, atol=1e-12 * np.abs(ref.estimator.P).max())
    assert not np.array_equal(fast.estimator.P, ref.estimator.P)  # two computations, not one


def test_every_estimator_and_every_trace_compiled():
    for name in ("rls", "els", "iv", "sriv", "auto", "kalman"):
        assert type(make_tracker(load_config().with_overrides("estimator", name=name))) is CompiledZoneTracker
    assert type(make_tracker(load_config(), trace_every=5)) is CompiledZoneTracker
    assert type(make_tracker(load_config(), kernel="reference")) is ZoneTracker
    assert type(make_tracker(load_config())) is not ZoneTracker
    with pytest.raises(ValueError):
        make_tracker(load_config(), kernel="fast")


@pytest.mark.slow  # seconds of the reference tracker
@pytest.mark.parametrize("estimator", ["rls", "els", "auto", "kalman"])
def test_trace_recorded_in_the_same_pass_equals_reference(estimator):
    """The loop's trace (every 7 samples, in blocks, through a trace buffer that refills)
    equals the reference's: the estimate bit for bit (kalman: to rounding, its estimate rounds
    differently), the energy and the statistic to rounding (a running sum; the window fits'
    updated inverses, see FIT_RTOL: the statistic of an IV window, w' inv(Z'Z) w, rounds with
    cond(Z'Z) ~ 1e8 of its noise-free instruments, 7e-8 of the threshold seen for auto); it
    includes the points at the zone events, which Python records after the zone logic."""
    r = simulate(parse_schedule("nominal:20,a:20,nominal:20"), seed=3, snr_db=40)
    cfg = load_config().with_overrides("estimator", name=estimator)
    ref = make_tracker(cfg, 7, kernel="reference").feed(r.u, r.y)
    fast = CompiledZoneTracker(cfg, 7, trace_capacity=5)
    for i in range(0, len(r.y), 1999):
        fast.feed(r.u[i:i + 1999], r.y[i:i + 1999])
    assert flat(fast.finish()) == flat(ref.finish())
    a, b = ref.trace.arrays(), fast.trace.arrays()
    assert np.array_equal(a["k"], b["k"]) and np.array_equal(a["converged"], b["converged"])
    assert a["converged"].any() and not a["converged"].all()
    for name in ("theta", "energy", "statistic"):
        assert np.array_equal(np.isfinite(a[name]), np.isfinite(b[name])), name
    if estimator == "kalman":
        assert np.allclose(a["theta"], b["theta"], rtol=1e-9, atol=0), "theta"
    else:
        assert np.array_equal(a["theta"], b["theta"]), "theta"
    assert np.allclose(a["energy"], b["energy"], rtol=1e-12, atol=0, equal_nan=True), "energy"
    thr = ref.detector.f_thresholds[0]  # what the statistic is compared to
    assert np.allclose(a["statistic"], b["statistic"], rtol=1e-6, atol=1e-6 * thr, equal_nan=True), "statistic"


def test_help_does_not_import_numba():
    code = "import sys; from fdi_audit.cli import app; sys.argv=['fdi-audit','--help']\n" \
           "try:\n    app()\nexcept SystemExit:\n    pass\nassert 'numba' not in sys.modules, 'numba imported'"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_sequential_arithmetic_matches_numpy_within_rounding():
    """The reference's fixed-order sums are ordinary linear algebra (to rounding)."""
    from fdi_audit import sequential as sq

    rng = np.random.default_rng(7)
    for d in (1, 2, 4, 7):
        M = rng.normal(size=(d, d)) + d * np.eye(d)
        b = rng.normal(size=d)
        X, Y = rng.normal(size=(50, d)), rng.normal(size=(50, d))
        np.testing.assert_allclose(sq.inverse(M), np.linalg.inv(M), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(sq.solve(M, b), np.linalg.solve(M, b), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(sq.matmul(M, X[:d]), M @ X[:d])
        np.testing.assert_allclose(sq.gram(X, Y), X.T @ Y)
        np.testing.assert_allclose(sq.gram(X, Y[:, 0]), X.T @ Y[:, 0])
        np.testing.assert_allclose(sq.matvec(M, b), M @ b)
        np.testing.assert_allclose(sq.vecmat(b, M), b @ M)
    with pytest.raises(np.linalg.LinAlgError):
        sq.inverse(np.ones((3, 3)))
    with pytest.raises(np.linalg.LinAlgError):
        sq.solve(np.zeros((2, 2)), np.ones(2))
    assert sq.dot(np.array([0.1, 0.2, 0.3]), np.ones(3)) == (0.1 + 0.2) + 0.3  # left to right


def run_python(code: str, cwd, package_parent=None) -> subprocess.CompletedProcess:
    """``python -c code`` importing the fdi_audit under ``package_parent`` (default: this
    test's), with FDI_AUDIT_KERNEL unset."""
    env = {k: v for k, v in os.environ.items() if k != "FDI_AUDIT_KERNEL"}
    env["PYTHONPATH"] = str(package_parent or Path(fdi_audit.__file__).parents[1])
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=cwd)


WHICH_TRACKER = ("import sys, warnings; from fdi_audit.config import load_config\n"
                 "from fdi_audit.pipeline import make_tracker\n"
                 "with warnings.catch_warnings(record=True) as seen:\n"
                 "    warnings.simplefilter('always')\n"
                 "    t = make_tracker(load_config())\n"
                 "try:\n"
                 "    make_tracker(load_config(), kernel='compiled'); refused = '-'\n"
                 "except ImportError as e:\n"
                 "    refused = str(e)\n"
                 "print(type(t).__name__); print('numba' in sys.modules); print([str(w.message) for w in seen])\n"
                 "print(refused); m = sys.modules.get('fdi_audit.kernel._stage1'); print(m and m.__file__)\n")


def test_make_tracker_runs_the_built_extension_by_default(tmp_path):
    """No FDI_AUDIT_KERNEL: stage 1 runs in the extension built for this interpreter, inside
    this fdi_audit, and imports no numba (nothing is compiled at run time)."""
    out = run_python(WHICH_TRACKER, tmp_path)
    assert out.returncode == 0, out.stderr
    name, numba, warned, refused, path = out.stdout.splitlines()
    assert (name, numba, warned, refused) == ("CompiledZoneTracker", "False", "[]", "-")
    assert Path(path) == Path(fdi_audit.__file__).parent / "kernel" / ("_stage1" + sysconfig.get_config_var("EXT_SUFFIX"))


@pytest.mark.slow
def test_an_extension_older_than_its_sources_is_not_used(tmp_path):
    """C sources edited since the build (a source tree, an editable install): "auto" warns
    and runs the reference tracker, "compiled" refuses; nothing runs stale code."""
    here = Path(fdi_audit.__file__).parent
    if not (here / "kernel" / "_stage1.c").is_file():
        pytest.skip("this fdi_audit is installed without its C sources: nothing can be stale")
    shutil.copytree(here, tmp_path / "fdi_audit", ignore=shutil.ignore_patterns("__pycache__"))
    with open(tmp_path / "fdi_audit" / "kernel" / "stage1_loop.h", "a") as f:
        f.write("/* edited */\n")
    out = run_python(WHICH_TRACKER, tmp_path, tmp_path)
    assert out.returncode == 0, out.stderr
    name, _, warned, refused, _ = out.stdout.splitlines()
    assert name == "ZoneTracker" and "older than its sources" in warned
    assert "built from other sources" in refused


def test_the_environment_chooses_the_kernel(monkeypatch):
    for kernel, cls in (("reference", ZoneTracker), ("compiled", CompiledZoneTracker), ("auto", CompiledZoneTracker)):
        monkeypatch.setenv("FDI_AUDIT_KERNEL", kernel)
        assert type(make_tracker(load_config())) is cls


def packed_state(preset: str = "default"):
    tracker = CompiledZoneTracker(load_config(preset=preset))
    tracker.pack()
    return tracker, list(tracker.state_arrays())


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
    assert "fdi_audit/kernel/_stage1" + suffix in built and all(n.endswith(suffix) for n in built)
    out = run_python(WHICH_TRACKER, tmp_path, tree)  # the copy, built in place
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0] == "CompiledZoneTracker"
    assert Path(out.stdout.splitlines()[-1]).parent == tree / "fdi_audit" / "kernel"
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), wheel],
                   check=True)
    code = ("import sys; from fdi_audit.config import load_config; from fdi_audit.pipeline import run_stage1\n"
            "from fdi_audit.sim import parse_schedule, simulate\n"
            "r = simulate(parse_schedule('nominal:20,a:20'), seed=1, snr_db=40)\n"
            "s = run_stage1(r.u, r.y, load_config(), kernel='compiled')\n"
            "print(sys.modules['fdi_audit.kernel._stage1'].__file__)\n"
            "print(repr([(x.kind, x.start, x.end, [p.theta.tolist() for p in x.patterns]) for x in s]))")
    out = run_python(code, tmp_path, target)
    assert out.returncode == 0, out.stderr
    where, stretches = out.stdout.splitlines()
    assert Path(where).is_relative_to(target)
    r = simulate(parse_schedule("nominal:20,a:20"), seed=1, snr_db=40)
    here = run_stage1(r.u, r.y, load_config(), kernel="compiled")
    assert stretches == repr([(x.kind, x.start, x.end, [p.theta.tolist() for p in x.patterns]) for x in here])
