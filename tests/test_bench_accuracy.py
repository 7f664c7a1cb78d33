"""Smoke version of bench/accuracy.py: two seeds, one SNR, both plants, the default
estimator, with the across-log recurrence through a real SQLite registry and MCAP files.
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
    return cells[default], recurrence[default]


@pytest.mark.parametrize("plant", ["servo", "msd"])
def test_default_detects_every_change_fast_and_isolates_every_classified_sample(evaluated, plant):
    cell = evaluated[0][plant][40]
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
def test_second_log_at_30_db_recognises_every_condition_of_the_first_at_40_db(evaluated, plant):
    pairs = evaluated[1][plant]
    assert len(pairs) == len(SEEDS)
    for recognised, comparable, founded in pairs:
        assert comparable == 4 and recognised == 4
        assert founded == 0


def test_bench_prints_one_table_set_per_estimator(accuracy, capsys, monkeypatch):
    accuracy.main(["--plant", "servo", "--snr", "40", "--seeds", "1", "--first-seed", "900",
                   "--estimator", "sriv", "rls", "--no-across", "--jobs", "1"])
    out = capsys.readouterr().out
    assert "## estimator sriv" in out and "## estimator rls" in out
    assert out.count("Confusion, ") == 2 and "Recurrence across logs" not in out
    assert "| servo | 40 | 1 |" in out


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
