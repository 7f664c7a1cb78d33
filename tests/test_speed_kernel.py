"""The compiled stage 1 (numba kernel) against the readable reference ZoneTracker: the
same stretches, and the same pattern thetas and covariances to the last bit."""

import os
import subprocess
import sys

import numpy as np
import pytest

from fdi_audit.config import load_config
from fdi_audit.pipeline import ZoneTracker, make_tracker, run_stage1
from fdi_audit.sim import parse_schedule, simulate

pytestmark = pytest.mark.slow  # minutes of compiled-against-reference runs; CI runs them (-m slow)

pytest.importorskip("numba")

SCHEDULE = parse_schedule("nominal:30,a:30,b:30,c:30")
NOISES = {"40dB": dict(snr_db=40), "30dB": dict(snr_db=30), "equation": dict(equation_noise_std=0.002)}


def flat(stretches):
    return [(s.kind, s.start, s.end, s.detected_at, s.test, len(s.patterns)) for s in stretches]


def assert_identical(u, y, cfg):
    ref = run_stage1(u, y, cfg, kernel="reference")
    fast = run_stage1(u, y, cfg, kernel="compiled")
    assert flat(fast) == flat(ref)
    for a, b in zip(ref, fast):
        for p, q in zip(a.patterns, b.patterns):
            assert (p.start, p.end) == (q.start, q.end)
            assert np.array_equal(p.theta, q.theta)  # bit for bit
            assert np.array_equal(p.cov, q.cov)
    return ref


@pytest.mark.parametrize("noise", sorted(NOISES))
@pytest.mark.parametrize("estimator", ["rls", "iv", "sriv", "auto"])
def test_compiled_equals_reference(estimator, noise):
    r = simulate(SCHEDULE, seed=3, **NOISES[noise])
    ref = assert_identical(r.u, r.y, load_config().with_overrides("estimator", name=estimator))
    assert sum(len(s.patterns) for s in ref) > 0 or estimator == "sriv"


def test_stuck_start_up_refresh_identical():
    """The mass-spring-damper's biased least-squares start-up never converges: the zone is
    refreshed after 4 N samples (ZoneTracker.stuck), in both paths alike."""
    from fdi_audit.sim import PLANTS

    msd = PLANTS["msd"]
    r = simulate(parse_schedule("nominal:90,spring-loss:90", msd), seed=2, snr_db=40,
                 sample_time=msd.sample_time, base=msd.params)
    ref = assert_identical(r.u, r.y, load_config())
    assert [s.kind for s in ref] == ["transition", "converged", "transition", "converged"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_preset_identical(seed):
    r = simulate(SCHEDULE, seed=seed, snr_db=40 if seed else None)
    ref = assert_identical(r.u, r.y, load_config(preset="paper"))
    assert len(ref) > 1


@pytest.mark.parametrize("tests", [("whiteness", "mean", "energy", "trace"), ("energy", "parameter"),
                                   ("mean", "parameter", "trace")])
def test_every_residual_test_identical(tests):
    r = simulate(parse_schedule("nominal:30,a:30"), seed=5, snr_db=40)
    cfg = load_config().with_overrides("detection", tests=tests, parameter_scales=(1, 2, 3))
    assert_identical(r.u, r.y, cfg)


@pytest.mark.parametrize("na, nb, nk", [(1, 3, 2), (2, 1, 1)])  # the kernel for 4 parameters, the general one
def test_model_orders_and_forgetting_identical(na, nb, nk):
    r = simulate(parse_schedule("nominal:30,b:30"), seed=7, snr_db=40)
    cfg = (load_config().with_overrides("model", na=na, nb=nb, nk=nk)
           .with_overrides("estimator", name="sriv", forgetting=0.999)
           .with_overrides("detection", window=60, commit_lag=0))
    assert_identical(r.u, r.y, cfg)


def test_blocks_equal_whole_and_tile_buffer_refills():
    r = simulate(SCHEDULE, seed=4, snr_db=40)
    cfg = load_config()
    whole = run_stage1(r.u, r.y, cfg, kernel="reference")
    from fdi_audit.kernel.tracker import CompiledZoneTracker

    tracker = CompiledZoneTracker(cfg, tile_capacity=2)
    for i in range(0, len(r.y), 997):
        tracker.feed(r.u[i:i + 997], r.y[i:i + 997])
    blocks = tracker.finish()
    assert flat(blocks) == flat(whole)
    assert all(np.array_equal(p.theta, q.theta) for a, b in zip(whole, blocks)
               for p, q in zip(a.patterns, b.patterns))


def test_kalman_and_trace_fall_back_to_reference():
    cfg = load_config().with_overrides("estimator", name="kalman")
    assert type(make_tracker(cfg)) is ZoneTracker
    assert type(make_tracker(load_config(), trace_every=5)) is ZoneTracker
    assert type(make_tracker(load_config(), kernel="reference")) is ZoneTracker
    assert type(make_tracker(load_config())) is not ZoneTracker
    with pytest.raises(ValueError):
        make_tracker(load_config(), kernel="fast")


def test_help_does_not_import_numba():
    code = "import sys; from fdi_audit.cli import main; sys.argv=['fdi-audit','--help']\n" \
           "try:\n    main()\nexcept SystemExit:\n    pass\nassert 'numba' not in sys.modules, 'numba imported'"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_map_stage1_over_logdata_equals_sequential(tmp_path):
    from fdi_audit.analysis import Selectors, read_logs, stage1
    from fdi_audit.pipeline import map_stage1

    paths = []
    for seed in range(3):
        r = simulate(parse_schedule("nominal:20,a:20"), seed=seed, snr_db=40)
        path = tmp_path / f"log{seed}.csv"
        np.savetxt(path, np.column_stack([np.arange(len(r.y)) * 0.02, r.u, r.y]), delimiter=",",
                   header="t,u,y", comments="")
        paths.append(str(path))
    logs = read_logs(paths, Selectors())
    cfg = load_config()
    parallel, sequential = map_stage1(stage1, logs, cfg, 2), map_stage1(stage1, logs, cfg, 1)
    assert [flat(s) for s in parallel] == [flat(s) for s in sequential]
    assert all(np.array_equal(p.theta, q.theta) for a, b in zip(parallel, sequential)
               for x, w in zip(a, b) for p, q in zip(x.patterns, w.patterns))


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


def test_first_compile_is_detected(tmp_path):
    """An empty numba cache means analyze announces the compile; a filled one does not."""
    r = simulate(SCHEDULE, seed=1, snr_db=40)
    run_stage1(r.u[:2000], r.y[:2000], load_config(), kernel="compiled")
    from fdi_audit.kernel import needs_compile

    assert not needs_compile()
    out = subprocess.run([sys.executable, "-c", "from fdi_audit.kernel import needs_compile; print(needs_compile())"],
                         capture_output=True, text=True, check=True,
                         env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)})
    assert out.stdout.strip() == "True"
