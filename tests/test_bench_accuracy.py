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
