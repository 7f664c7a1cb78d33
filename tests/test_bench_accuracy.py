"""Smoke version of bench/accuracy.py: two seeds, one SNR, both plants, the default
estimator, both segmentation modes, with the across-log recurrence through a real SQLite
registry and MCAP files.
Seeds 900-901: neither the tests' nor the benchmark's (200-249)."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from fdi_audit.config import load_config

pytestmark = pytest.mark.slow  # a benchmark smoke run of a minute or more; CI runs it (-m slow)

BENCH = Path(__file__).resolve().parent.parent / "bench" / "accuracy.py"
SEEDS = range(900, 902)


@pytest.fixture(scope="module")
def accuracy():
    spec = importlib.util.spec_from_file_location("bench_accuracy", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def evaluated(accuracy):
    default = load_config().estimator.name
    cells, recurrence = accuracy.evaluate(["servo", "msd"], [40], SEEDS, [default], across=(40, 30))
    return {m: (cells[m][default], recurrence[m][default]) for m in accuracy.MODES}


@pytest.mark.parametrize("mode", ["two-sided", "causal"])
@pytest.mark.parametrize("plant", ["servo", "msd"])
def test_default_detects_every_change_fast_and_isolates_every_classified_sample(evaluated, plant, mode):
    cell = evaluated[mode][0][plant][40]
    assert len(cell.runs) == len(SEEDS)
    assert all(run.passed for run in cell.runs)
    delays = cell.delays()
    assert len(delays) == sum(len(run.score.delays) for run in cell.runs)  # none missed
    assert np.mean(delays) < 2.0
    assert sum(run.score.false_transitions for run in cell.runs) == 0
    conf = cell.confusion()
    assert conf.accuracy >= 0.99
    assert conf.counts[:, :-1].sum() > 0.4 * conf.counts.sum()  # it classified a good share
    recognised, repeats = np.sum([run.within for run in cell.runs], axis=0)
    assert repeats == 2 * len(SEEDS) and recognised == repeats  # nominal and the first fault recur


@pytest.mark.parametrize("plant", ["servo", "msd"])
def test_two_sided_classifies_more_than_causal_and_locates_every_change(evaluated, plant):
    two, causal = evaluated["two-sided"][0][plant][40], evaluated["causal"][0][plant][40]
    assert np.all(two.coverage()[1] > causal.coverage()[1])  # every run's worst condition
    errors, found, covered, _ = two.localisation()
    assert len(found) == len(errors) == 5 * len(SEEDS) and np.median(found) < 0.5
    assert len(causal.localisation()[1]) == 0  # no change points without the two-sided step


@pytest.mark.parametrize("mode", ["two-sided", "causal"])
@pytest.mark.parametrize("plant", ["servo", "msd"])
def test_second_log_at_30_db_recognises_every_condition_of_the_first_at_40_db(evaluated, plant, mode):
    pairs = evaluated[mode][1][plant]
    assert len(pairs) == len(SEEDS)
    for recognised, comparable, founded in pairs:
        assert comparable == 4 and recognised == 4
        assert founded == 0


def test_bench_prints_one_table_set_per_estimator(accuracy, capsys, monkeypatch):
    accuracy.main(["--plant", "servo", "--snr", "40", "--seeds", "1", "--first-seed", "900",
                   "--estimator", "sriv", "rls", "--no-across", "--jobs", "1"])
    out = capsys.readouterr().out
    assert "## estimator sriv" in out and "## estimator rls" in out
    assert out.count("Confusion, ") == 4 and "Recurrence across logs" not in out
    assert "| servo | 40 | two-sided | 1 |" in out and "| servo | 40 | causal | 1 |" in out


@pytest.fixture(scope="module")
def peers():
    spec = importlib.util.spec_from_file_location("bench_peers", BENCH.parent / "peers.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_peers_count_each_change_once_and_offline_methods_may_lead_it(peers):
    changes, n, dt = np.array([100, 300]), 500, 0.1  # 5 s warm-up = 50 samples, 10 s window = 100
    alarms = [10, 120, 130, 250, 290]  # 10: in the warm-up, ignored; 130: the same detection again
    delays, false, steady = peers.detection(alarms, changes, n, dt, offline=False)
    assert delays.tolist() == [2.0, np.inf] and false == 2 and steady == pytest.approx((500 - 50 - 200) * dt)
    delays, false, steady = peers.detection(alarms, changes, n, dt, offline=True)  # may lie 2 s before
    assert delays.tolist() == [2.0, 1.0] and false == 1 and steady == pytest.approx((500 - 50 - 240) * dt)


def test_peers_see_the_samples_each_bench_analyses(peers, accuracy):
    log = peers.make_log("accuracy", 900, 40, "servo")
    r = accuracy.simulate_run(900, 40, "servo")
    assert np.array_equal(log.y, r.y) and np.array_equal(log.condition, r.condition)
    realistic = peers.realistic
    seed = next(s for s in range(900, 1000) if realistic.setting_of(s, None, None, None).drop > 0.002)
    log = peers.make_log("realistic", seed, 40, "servo")
    recorded = realistic.simulate_run(seed, 40, "servo", realistic.setting_of(seed, None, None, None))
    n = len(log.y)
    assert len(log.u) == len(log.condition) == n > len(recorded.y)  # the aligner filled the drops in
    assert log.segments[0].start == 0 and log.segments[-1].end == n
    assert len(np.flatnonzero(np.diff(log.condition))) == 5 and len(log.names) == 4
    assert log.command == realistic.setting_of(seed, None, None, None).command


def test_peers_localise_the_same_changes_by_the_same_rule(peers):
    plant, snr, seed, located, timings = peers.localisation_log(("accuracy", "servo", 40, 900))
    assert set(located) == set(peers.LOCATORS) == set(timings)
    for m, loc in located.items():
        assert len(loc.errors) == 5, m  # the same five changes for every method
    binseg = located["ruptures Binseg linear (ARX), true k"]
    assert np.isfinite(binseg.errors).all() and binseg.extra == 0 and binseg.covered is None
    assert located["fdi-audit (two-sided)"].covered is not None
