"""Stage 2 beside stage 1: stretches settle as the log streams (``settling``), stage 2 takes
them incrementally (``stage2.Classifier``), in a thread (``analysis.analyse_log``), and
the results equal stage 1 on the whole log followed by ``classify``; the registry runs
stage 2 again, not stage 1, when what it holds changed."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fdi_audit import analysis
from fdi_audit.analysis import one_pass
from fdi_audit.analysis import PieceStage1, Selectors, analyze
from fdi_audit.config import load_config
from fdi_audit.analysis import AnalysisResult, LogResult
from fdi_audit.stage2 import DecisionDirectedClusterer
from fdi_audit.errors import RegistryError
from fdi_audit.logs import csv_source, write_csv
from fdi_audit.stage1 import run_stage1, traced_stage1
from fdi_audit.stage2 import classify
from fdi_audit.registry import Registry
from fdi_audit.registry import persist
from fdi_audit.registry.persist import analyze_with_registry
from fdi_audit.report.json_report import analysis_to_json
from fdi_audit.stage1.settling import Collector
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
       cuts=st.lists(st.integers(1, 9999), max_size=25))
def test_settled_stretches_equal_stage1_on_the_whole_log(schedule, seed, cuts):
    r = servo(schedule, seed)
    u, y = r.u[:10000], r.y[:10000]
    cfg = load_config(preset="default")
    target = Watching()
    stretches, _ = settled(u, y, cfg, [c for c in cuts if c < len(y)], target)
    assert same_stretches(stretches, run_stage1(u, y, cfg))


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
def test_the_streamed_analysis_equals_stage1_on_whole_logs_then_stage2(tmp_path, monkeypatch):
    paths = csv_logs(tmp_path)  # the jittered one is streamed twice
    cfg = load_config(preset="default").with_overrides("segmentation", two_sided=False)  # stage 1 and 2 alone
    logs = analysis.read_logs(paths, Selectors())
    clusterer = DecisionDirectedClusterer(cfg.clustering, cfg.model.dim)
    stretches = [analysis.stage1(log, cfg) for log in logs]
    whole = AnalysisResult([LogResult(log, st, seg) for log, st, seg in zip(logs, stretches, classify(stretches, clusterer))],
                           clusterer.clusters, clusterer.founded, cfg)
    monkeypatch.setattr(csv_source, "BLOCK_BYTES", 30011)
    passes = []
    monkeypatch.setattr(one_pass, "PieceStage1", lambda *a: passes.append(1) or PieceStage1(*a))
    streamed = analysis_to_json(analyze(paths, cfg))
    assert streamed == analysis_to_json(whole)
    assert len(passes) > len(paths)  # a pass that did not hold was clustered, then dropped
    assert sum(s["kind"] == "unexcited" for log in streamed["logs"] for s in log["segments"]) >= 3
    assert len(streamed["clusters"]) >= 2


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


def counting_stage1(monkeypatch) -> list:
    """Count the logs stage 1 runs on from now on (one per ``analyse_log``)."""
    calls = []
    original = persist.analyse_log

    def counted(*args, **kwargs):
        calls.append(args[0])
        return original(*args, **kwargs)

    monkeypatch.setattr(persist, "analyse_log", counted)
    return calls


@pytest.mark.slow
def test_a_stored_log_among_new_ones_is_clustered_again_without_stage1(tmp_path, monkeypatch):
    """Stage 2 ran beside stage 1 over all three logs, the first of which the registry
    already has: the commit runs stage 2 again over the kept patterns of the other two
    (stage 1 runs once per log), as if they had been analysed alone."""
    paths = csv_logs(tmp_path)
    cfg = load_config(preset="default")
    for name in ("mixed", "alone"):
        with Registry(str(tmp_path / f"{name}.sqlite")) as reg:
            analyze_with_registry(paths[:1], cfg, reg)
    calls = counting_stage1(monkeypatch)
    with Registry(str(tmp_path / "mixed.sqlite")) as reg:
        mixed = analyze_with_registry(paths, cfg, reg)
    assert calls == paths and [r.stored for r in mixed.logs] == [True, False, False]
    with Registry(str(tmp_path / "alone.sqlite")) as reg:
        alone = analyze_with_registry(paths[1:], cfg, reg)
    assert [r.segments for r in mixed.logs[1:]] == [r.segments for r in alone.logs]
    assert registry_contents(tmp_path / "mixed.sqlite") == registry_contents(tmp_path / "alone.sqlite")


@pytest.mark.slow
def test_a_registry_written_meanwhile_is_clustered_again_in_the_transaction(tmp_path, monkeypatch):
    """Another process adds a log while this one runs stage 1 and 2: the commit sees the
    registry changed, runs stage 2 again (not stage 1) on what it now holds, and the
    result is that of the two analyses one after the other."""
    paths = csv_logs(tmp_path)
    cfg = load_config(preset="default")
    with Registry(str(tmp_path / "in-order.sqlite")) as reg:
        analyze_with_registry(paths[2:], cfg, reg)
        analyze_with_registry(paths[:2], cfg, reg)
    original = persist.analyse_log
    calls = []

    def meanwhile(*args, **kwargs):
        out = original(*args, **kwargs)
        calls.append(args[0])
        if len(calls) == 1:
            with Registry(str(tmp_path / "raced.sqlite")) as other:
                analyze_with_registry(paths[2:], cfg, other)
        return out

    monkeypatch.setattr(persist, "analyse_log", meanwhile)
    with Registry(str(tmp_path / "raced.sqlite")) as reg:
        result = analyze_with_registry(paths[:2], cfg, reg)
    assert calls == [paths[0], paths[2], paths[1]] and all(r.segments for r in result.logs)
    assert registry_contents(tmp_path / "raced.sqlite") == registry_contents(tmp_path / "in-order.sqlite")


def test_a_log_the_registry_refuses_leaves_it_unchanged(tmp_path):
    paths, cfg = csv_logs(tmp_path), load_config(preset="paper")
    reg_path = str(tmp_path / "reg.sqlite")
    with Registry(reg_path) as reg:
        analyze_with_registry(paths[:1], cfg, reg)
    before = registry_contents(reg_path)
    other = cfg.with_overrides("model", na=3)  # not the system's model
    with Registry(reg_path) as reg, pytest.raises(RegistryError):
        analyze_with_registry(paths[1:2], other, reg)
    assert registry_contents(reg_path) == before


def test_the_analysis_keeps_the_trace_of_each_piece_in_its_one_pass(tmp_path):
    """analyse_log(trace_every=n): stage 1's trace from the analysis' own pass, each piece of a
    log with a gap traced afresh (as stage 1 runs it), in log indices."""
    r = servo("nominal:30,a:30", 4)
    t, cut = r.t.copy(), len(r.t) // 2
    t[cut:] += 5.0  # a recording gap of 5 s
    path = str(tmp_path / "gap.csv")
    write_csv(path, t, r.u, r.y)
    cfg = load_config()
    result = analyze([path], cfg, arrays=True, trace_every=4)
    log, trace = result.logs[0].log, result.logs[0].trace.arrays()
    assert log.pieces == [(0, cut), (cut, len(t))]
    for a, b in log.pieces:
        _, piece = traced_stage1(log.u[a:b], log.y[a:b], cfg, 4)
        rows = (trace["k"] >= a) & (trace["k"] < b)
        assert np.array_equal(trace["k"][rows], piece.arrays()["k"] + a)
        assert np.array_equal(trace["theta"][rows], piece.arrays()["theta"])
    assert analysis_to_json(result) == analysis_to_json(analyze([path], cfg))  # the trace changes nothing
    assert analyze([path], cfg).logs[0].trace is None
    with pytest.raises(ValueError, match="arrays"):
        analyze([path], cfg, trace_every=None)  # at most MAX_POINTS points: the length must be known
