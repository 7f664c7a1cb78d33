"""Stage 1 (``fdi_audit.stage1``, its per-sample loop in C) against the frozen numpy oracle
(``tests/oracle``), for every estimator, test, model order and block size: the same
stretches and decisions, the same estimator to the last bit, and the same pattern thetas and
covariances to rounding (the loop updates each window's inverse by rank-one steps where the
oracle inverts it)."""

import numpy as np
import pytest

from fdi_audit.config import load_config
from fdi_audit.sim import parse_schedule, simulate
from fdi_audit.stage1 import ZoneTracker, run_stage1
from oracle import tracker as oracle

SCHEDULE = parse_schedule("nominal:30,a:30,b:30,c:30")
NOISES = {"40dB": dict(snr_db=40), "30dB": dict(snr_db=30), "equation": dict(equation_noise_std=0.002)}


def flat(stretches):
    return [(s.kind, s.start, s.end, s.detected_at, s.test, len(s.patterns)) for s in stretches]


#: the window fits' tolerance against the oracle, relative to the norm of theta (of cov /
#: trace(cov)): the loop keeps each window's inverse of Z'Phi by Sherman-Morrison steps (an
#: exact inverse every 32, stage1_loop.h) where the oracle runs Gauss-Jordan each sample;
#: their rounding differs by about cond(Z'Phi) * 1e-16 a step, and these logs' windows have
#: cond up to ~1e6 (SRIV at 30 dB: 2e-10 seen)
FIT_RTOL = 1e-8
#: the scale of cov, the residual variance (yy - 2 theta'r + theta'R theta) / (N - d): its sum
#: cancels yy to the residual, 4-5 digits at 40 dB, and for IV moves to first order with theta
#: (auto at 40 dB: 5e-7 seen)
NV_RTOL = 1e-5


def formula(cfg):
    """``cfg`` with the window covariance of the formula: the oracle has no tile spread."""
    return cfg.with_overrides("detection", spread="formula")


def close(a, b, rtol=FIT_RTOL):
    return np.linalg.norm(a - b) <= rtol * np.linalg.norm(a)


def assert_identical(u, y, cfg, noise_free=False):
    """The same stretches, tiles and decisions as the oracle; thetas to FIT_RTOL, covs in
    shape (cov / trace) to FIT_RTOL and in scale (trace) to NV_RTOL. noise_free: a log without
    noise, whose windows' residual variance is what rounding leaves of its sum in either
    computation (0 where that rounds below 0): the scale is not compared."""
    cfg = formula(cfg)
    ref = oracle.run_stage1(u, y, cfg)
    fast = run_stage1(u, y, cfg)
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


@pytest.mark.slow  # seconds of the oracle
@pytest.mark.parametrize("noise", sorted(NOISES))
@pytest.mark.parametrize("estimator", ["rls", "els", "iv", "sriv", "auto", "kalman"])
def test_equals_the_oracle(estimator, noise):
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


@pytest.mark.slow  # seconds of the oracle
def test_stuck_start_up_refresh_identical():
    """The mass-spring-damper's biased least-squares start-up never converges: the zone is
    refreshed after 4 N samples (the tracker's STUCK event), in both alike."""
    from fdi_audit.sim import PLANTS

    msd = PLANTS["msd"]
    r = simulate(parse_schedule("nominal:90,spring-loss:90", msd), seed=2, snr_db=40,
                 sample_time=msd.sample_time, base=msd.params)
    ref = assert_identical(r.u, r.y, load_config())
    assert [s.kind for s in ref] == ["transition", "converged", "transition", "converged"]


@pytest.mark.slow  # seconds of the oracle
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_preset_identical(seed):
    r = simulate(SCHEDULE, seed=seed, snr_db=40 if seed else None)
    ref = assert_identical(r.u, r.y, load_config(preset="paper"), noise_free=not seed)
    assert len(ref) > 1


@pytest.mark.slow  # seconds of the oracle
@pytest.mark.parametrize("tests", [("whiteness", "mean", "energy", "trace"), ("energy", "parameter"),
                                   ("mean", "parameter", "trace")])
def test_every_residual_test_identical(tests):
    r = simulate(parse_schedule("nominal:30,a:30"), seed=5, snr_db=40)
    cfg = load_config().with_overrides("detection", tests=tests, parameter_scales=(1, 2, 3))
    assert_identical(r.u, r.y, cfg)


@pytest.mark.slow  # seconds of the oracle
@pytest.mark.parametrize("na, nb, nk", [(1, 3, 2), (2, 1, 1)])  # the kernel for 4 parameters, the general one
def test_model_orders_and_forgetting_identical(na, nb, nk):
    r = simulate(parse_schedule("nominal:30,b:30"), seed=7, snr_db=40)
    cfg = (load_config().with_overrides("model", na=na, nb=nb, nk=nk)
           .with_overrides("estimator", name="sriv", forgetting=0.999)
           .with_overrides("detection", window=60, commit_lag=0))
    assert_identical(r.u, r.y, cfg)


@pytest.mark.slow  # seconds of the oracle
@pytest.mark.parametrize("nc", [0, 3])
def test_els_noise_orders_identical(nc):
    r = simulate(parse_schedule("nominal:30,b:30"), seed=7, snr_db=30)
    assert_identical(r.u, r.y, load_config().with_overrides("estimator", name="els", nc=nc))


@pytest.mark.slow  # seconds of the oracle
def test_blocks_equal_whole_and_tile_buffer_refills():
    """Blocks of 997 samples and a tile buffer of 2 give the whole log's result bit for bit (the
    loop's state, its windows' inverses included, carries over between calls), and the
    oracle's to rounding."""
    r = simulate(SCHEDULE, seed=4, snr_db=40)
    for cfg in (load_config(), formula(load_config())):  # the tile spread (kappa) carries over too
        whole = run_stage1(r.u, r.y, cfg)
        tracker = ZoneTracker(cfg, tile_capacity=2)
        for i in range(0, len(r.y), 997):
            tracker.feed(r.u[i:i + 997], r.y[i:i + 997])
        blocks = tracker.finish()
        assert flat(blocks) == flat(whole)
        pairs = [(p, q) for a, b in zip(whole, blocks) for p, q in zip(a.patterns, b.patterns)]
        assert pairs and all(np.array_equal(p.theta, q.theta) and np.array_equal(p.cov, q.cov) for p, q in pairs)
    ref = oracle.run_stage1(r.u, r.y, cfg)
    assert flat(whole) == flat(ref)
    assert all(close(o.theta, q.theta) for a, c in zip(whole, ref) for q, o in zip(a.patterns, c.patterns))


@pytest.mark.parametrize("process_noise", [0.0, 1e-6])
def test_kalman_estimate_equals_filterpy_to_rounding(process_noise):
    """The C loop's kalman (P + q I, then the RLS update) against filterpy's KalmanFilter (its
    Joseph-form update rounds differently): the same estimate and covariance to rounding."""
    r = simulate(parse_schedule("nominal:20,a:20"), seed=3, snr_db=40)
    cfg = formula(load_config().with_overrides("estimator", name="kalman", process_noise=process_noise))
    ref = oracle.ZoneTracker(cfg).feed(r.u, r.y)
    fast = ZoneTracker(cfg).feed(r.u, r.y)
    assert flat(fast.finish()) == flat(ref.finish())
    assert np.allclose(fast.theta, ref.estimator.theta, rtol=1e-9, atol=0)
    assert np.allclose(fast.P, ref.estimator.P, rtol=1e-7, atol=1e-12 * np.abs(ref.estimator.P).max())
    assert not np.array_equal(fast.P, ref.estimator.P)  # two computations, not one


@pytest.mark.slow  # seconds of the oracle
@pytest.mark.parametrize("estimator", ["rls", "els", "auto", "kalman"])
def test_trace_recorded_in_the_same_pass_equals_reference(estimator):
    """The loop's trace (every 7 samples, in blocks, through a trace buffer that refills)
    equals the oracle's: the estimate bit for bit (kalman: to rounding, its estimate rounds
    differently), the energy and the statistic to rounding (a running sum; the window fits'
    updated inverses, see FIT_RTOL: the statistic of an IV window, w' inv(Z'Z) w, rounds with
    cond(Z'Z) ~ 1e8 of its noise-free instruments, 7e-8 of the threshold seen for auto); it
    includes the points at the zone events, recorded after the zone logic."""
    r = simulate(parse_schedule("nominal:20,a:20,nominal:20"), seed=3, snr_db=40)
    cfg = formula(load_config().with_overrides("estimator", name=estimator))
    ref = oracle.ZoneTracker(cfg, 7).feed(r.u, r.y)
    fast = ZoneTracker(cfg, 7, trace_capacity=5)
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
    thr = fast.f_thresholds[0]  # what the statistic is compared to
    assert np.allclose(a["statistic"], b["statistic"], rtol=1e-6, atol=1e-6 * thr, equal_nan=True), "statistic"
