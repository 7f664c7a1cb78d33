"""Stage 2 beside stage 1: stretches settle as the log streams (``settling``), stage 2 takes
them incrementally (``stage2.Classifier``), in a thread (``analysis.stages_together``), and
the results equal stage 1 on the whole log followed by ``classify``."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fdi_audit import analysis
from fdi_audit.analysis import PieceStage1, Selectors, analyze
from fdi_audit.config import load_config
from fdi_audit.errors import LogDataError, RegistryError
from fdi_audit.head_start import HeadStart
from fdi_audit.logs import csv_fast, write_csv
from fdi_audit.pipeline import run_stage1
from fdi_audit.registry import Registry
from fdi_audit.registry import persist
from fdi_audit.registry.persist import analyze_with_registry
from fdi_audit.report.json_report import analysis_to_json
from fdi_audit.settling import Collector
from fdi_audit.sim import get_plant, parse_schedule, simulate

# holds inside a converged stretch split it; a fault and a sinusoid make the rest
SCHEDULES = ["nominal:40,nominal@hold:8,nominal:30,high-friction:30,nominal@sine=3:10,nominal:20",
             "nominal@hold:5,nominal:30,a:20,a@hold:3,a:20,nominal:30"]


def servo(schedule: str, seed: int, snr: float = 40):
    p = get_plant("servo")
    return simulate(parse_schedule(schedule, p), seed=seed, snr_db=snr, sample_time=p.sample_time,
                    base=p.params)


class Watching(Collector):
    """A Collector that notes how many tiles arrived before the piece ended."""

    def __init__(self):
        super().__init__()
        self.early = 0
        self.ended = False

    def patterns(self, patterns):
        self.early += 0 if self.ended else len(patterns)
        super().patterns(patterns)


def settled(u, y, config, cuts, target):
    sink = PieceStage1(config, "log", target)
    sink.start_piece(0)
    edges = [0, *sorted(set(cuts)), len(y)]
    longest = 0
    for a, b in zip(edges, edges[1:]):
        sink.feed(u[a:b], y[a:b])
        longest = max(longest, len(sink.tracker.stretches[-1].patterns))
    target.ended = True
    sink.end_piece()
    return sink.finish().stretches, longest


def same_stretches(a, b) -> bool:
    key = [(s.kind, s.start, s.end, s.detected_at, s.test, len(s.patterns)) for s in a]
    if key != [(s.kind, s.start, s.end, s.detected_at, s.test, len(s.patterns)) for s in b]:
        return False
    return all(p.start == q.start and p.end == q.end and np.array_equal(p.theta, q.theta)
               and np.array_equal(p.cov, q.cov) for s, t in zip(a, b) for p, q in zip(s.patterns, t.patterns))


@pytest.mark.slow
@settings(max_examples=12, deadline=None)
@given(schedule=st.sampled_from(SCHEDULES), seed=st.integers(0, 50),
       cuts=st.lists(st.integers(1, 9999), max_size=25), kernel=st.sampled_from(["compiled", "reference"]))
def test_settled_stretches_equal_stage1_on_the_whole_log(schedule, seed, cuts, kernel):
    r = servo(schedule, seed)
    u, y = r.u[:10000], r.y[:10000]
    if kernel == "reference":
        u, y = u[:4000], y[:4000]
    cfg = load_config(preset="default")
    whole = run_stage1(u, y, cfg, kernel=kernel)
    target = Watching()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FDI_AUDIT_KERNEL", kernel)
        stretches, _ = settled(u, y, cfg, [c for c in cuts if c < len(y)], target)
    assert same_stretches(stretches, whole)


def test_tiles_leave_stage1_while_the_log_streams():
    """A long healthy log is one converged stretch: its tiles go to stage 2 as they come,
    and the tracker holds only those that wait for the excitation check."""
    r = servo("nominal:600", 3)
    cfg = load_config(preset="default")
    target = Watching()
    stretches, longest = settled(r.u, r.y, cfg, range(2000, len(r.y), 2000), target)
    assert same_stretches(stretches, run_stage1(r.u, r.y, cfg))
    tiles = sum(len(s.patterns) for s in stretches)
    assert tiles > 150 and target.early > 0.9 * tiles
    assert longest < 0.1 * tiles


def csv_logs(tmp_path):
    paths = []
    for i, (schedule, seed) in enumerate([(SCHEDULES[0], 1), (SCHEDULES[1], 2), (SCHEDULES[0], 3)]):
        r = servo(schedule, seed)
        t = r.t.copy()
        if i == 1:  # jittered inside, the ends on the grid: the same sample time as the others
            t[1:-1] += 0.004 * np.random.default_rng(seed).uniform(-1, 1, len(t) - 2)
        paths.append(str(tmp_path / f"log{i}.csv"))
        write_csv(paths[-1], t, r.u, r.y)
    return paths


@pytest.mark.slow
def test_stages_together_equal_stage1_then_stage2(tmp_path, monkeypatch):
    paths = csv_logs(tmp_path)  # the jittered one is streamed twice
    cfg = load_config(preset="default")
    sequential = analysis_to_json(analyze(paths, cfg, jobs=2))
    monkeypatch.setattr(csv_fast, "BLOCK_BYTES", 30011)
    passes = []
    monkeypatch.setattr(analysis, "PieceStage1", lambda *a: passes.append(1) or PieceStage1(*a))
    together = analysis_to_json(analyze(paths, cfg))
    assert together == sequential
    assert len(passes) > len(paths)  # a pass that did not hold was clustered, then dropped
    assert sum(s["kind"] == "unexcited" for log in together["logs"] for s in log["segments"]) >= 3
    assert len(together["clusters"]) >= 2


def registry_contents(path):
    with Registry(str(path)) as reg, reg.session() as session:
        from fdi_audit.registry.models import Cluster, PendingPatternRow, Run, SegmentRow
        from sqlalchemy import select

        def rows(model, *fields):
            return [tuple(getattr(r, f) for f in fields) for r in session.scalars(select(model))]

        return (rows(Cluster, "id", "count", "mean", "covariance", "r0"),
                rows(Run, "path", "sha256", "contribution"),
                rows(SegmentRow, "run_id", "position", "kind", "start", "end", "cluster_id", "distance"),
                rows(PendingPatternRow, "x", "cov"))


@pytest.mark.slow
def test_registry_analysis_together_equals_sequential(tmp_path):
    paths = csv_logs(tmp_path)
    cfg = load_config(preset="default")
    for name, jobs in (("together", 1), ("sequential", 2)):
        with Registry(str(tmp_path / f"{name}.sqlite")) as reg:
            analyze_with_registry(paths[:2], cfg, reg, jobs=jobs)
            analyze_with_registry(paths[2:], cfg, reg, jobs=jobs)  # from stored clusters
    assert registry_contents(tmp_path / "together.sqlite") == registry_contents(tmp_path / "sequential.sqlite")


@pytest.mark.slow
def test_a_registry_written_meanwhile_is_clustered_again_in_the_transaction(tmp_path, monkeypatch):
    """Another process adds a log while this one runs stage 1 and 2: the commit sees the
    registry changed, runs stage 2 again on what it now holds, and the result is that of
    the two analyses one after the other."""
    paths = csv_logs(tmp_path)
    cfg = load_config(preset="default")
    with Registry(str(tmp_path / "in-order.sqlite")) as reg:
        analyze_with_registry(paths[2:], cfg, reg)
        analyze_with_registry(paths[:2], cfg, reg)
    original = persist.stages_together
    calls = []

    def meanwhile(*args, **kwargs):
        out = original(*args, **kwargs)
        if not calls:
            calls.append(1)
            with Registry(str(tmp_path / "raced.sqlite")) as other:
                analyze_with_registry(paths[2:], cfg, other)
        return out

    monkeypatch.setattr(persist, "stages_together", meanwhile)
    with Registry(str(tmp_path / "raced.sqlite")) as reg:
        result = analyze_with_registry(paths[:2], cfg, reg)
    assert calls and all(r.segments for r in result.logs)
    assert registry_contents(tmp_path / "raced.sqlite") == registry_contents(tmp_path / "in-order.sqlite")


@pytest.mark.slow
def test_a_head_start_gives_the_results_of_starting_after_the_registry(tmp_path, monkeypatch):
    paths = csv_logs(tmp_path)
    order = [paths[1], paths[0], paths[2]]  # the jittered log first: its head start streams it twice
    cfg = load_config(preset="default")
    monkeypatch.setattr(csv_fast, "BLOCK_BYTES", 30011)
    with Registry(str(tmp_path / "plain.sqlite")) as reg:
        plain = analysis_to_json(analyze_with_registry(order, cfg, reg))
    passes = []
    monkeypatch.setattr(analysis, "PieceStage1", lambda *a: passes.append(1) or PieceStage1(*a))
    with HeadStart(order[0], None, Selectors(), cfg) as head, Registry(str(tmp_path / "head.sqlite")) as reg:
        ahead = analysis_to_json(analyze_with_registry(order, cfg, reg, head=head))
        assert head.result is not None and not head.thread.is_alive()
    assert ahead == plain
    assert len(passes) > len(order)
    assert registry_contents(tmp_path / "head.sqlite") == registry_contents(tmp_path / "plain.sqlite")


def registry_with_the_first_log(tmp_path, preset: str):
    """(the csv_logs, the preset's config, a registry path holding the analysis of the first)."""
    paths, cfg, reg_path = csv_logs(tmp_path), load_config(preset=preset), str(tmp_path / "reg.sqlite")
    with Registry(reg_path) as reg:
        analyze_with_registry(paths[:1], cfg, reg)
    return paths, cfg, reg_path


def test_a_head_start_is_dropped_when_the_registry_has_its_log(tmp_path):
    paths, cfg, reg_path = registry_with_the_first_log(tmp_path, "default")
    before = registry_contents(reg_path)
    with HeadStart(paths[0], None, Selectors(), cfg) as head, Registry(reg_path) as reg:
        result = analyze_with_registry(paths[:1], cfg, reg, head=head)
        assert head.stop.is_set() and not head.thread.is_alive() and head.result is None
    assert result.logs[0].stored
    assert registry_contents(reg_path) == before


def test_a_head_start_left_unjoined_stops(tmp_path):
    paths = csv_logs(tmp_path)
    with HeadStart(paths[0], None, Selectors(), load_config()) as head:
        pass
    assert not head.thread.is_alive() and head.result is None
    assert isinstance(head.error, analysis.Abandoned)


def test_a_head_start_raises_what_its_log_raises(tmp_path):
    short = tmp_path / "short.csv"
    short.write_text("t,u,y\n0,1,2\n0.02,1,2\n")
    cfg = load_config()
    with Registry(str(tmp_path / "plain.sqlite")) as reg, pytest.raises(LogDataError) as plain:
        analyze_with_registry([str(short)], cfg, reg)
    with (HeadStart(str(short), None, Selectors(), cfg) as head, Registry(str(tmp_path / "head.sqlite")) as reg,
          pytest.raises(LogDataError) as ahead):
        analyze_with_registry([str(short)], cfg, reg, head=head)
    assert str(ahead.value) == str(plain.value)


def test_a_head_start_is_cancelled_when_the_registry_refuses_the_run(tmp_path):
    paths, cfg, reg_path = registry_with_the_first_log(tmp_path, "paper")
    other = cfg.with_overrides("model", na=3)  # not the system's model
    with HeadStart(paths[1], None, Selectors(), other) as head, Registry(reg_path) as reg:
        with pytest.raises(RegistryError):
            analyze_with_registry(paths[1:2], other, reg, head=head)
        assert head.stop.is_set() and not head.thread.is_alive()
