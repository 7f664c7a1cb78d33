"""Two-sided segmentation (``fdi_audit.offline``): change points located between the models
on both sides with a confidence interval that holds its level, the start-up stretch
classified from the first sample, and the causal mode kept as it was."""

from __future__ import annotations

import numpy as np
import pytest

from fdi_audit import Config, analyze
from fdi_audit.config import SegmentationConfig, load_config
from fdi_audit.logs import write_log
from fdi_audit.offline import locate_change, locate_onset
from fdi_audit.offline.split import loglik
from fdi_audit.report.json_report import analysis_to_json
from fdi_audit.sim import parse_schedule, simulate

CAUSAL = Config(segmentation=SegmentationConfig(two_sided=False))


def arx_residuals(rng, n, change, a_before, a_after, noise=1.0):
    """Equation errors of models A and B over an AR(1)-with-input series whose coefficient
    changes from a_before to a_after at ``change``: (e_a, e_b) (n,) each."""
    u = rng.standard_normal(n)
    y = np.zeros(n)
    a = np.where(np.arange(n) < change, a_before, a_after)
    for t in range(1, n):
        y[t] = a[t] * y[t - 1] + u[t - 1] + noise * rng.standard_normal()
    e_a = y[1:] - a_before * y[:-1] - u[:-1]
    e_b = y[1:] - a_after * y[:-1] - u[:-1]
    return e_a, e_b


def test_the_change_interval_holds_its_level():
    """Over 200 simulated changes the nominal 95 % interval covers the true change point
    most of the time, and is not trivially wide. The block bootstrap under-covers a little
    (measured 90-92 % on these series, seeds 1 and 7; docs/accuracy.md), so the bound is
    85 %: below it, the interval is wrong."""
    rng = np.random.default_rng(1)
    covered, widths, errors = 0, [], []
    for i in range(200):
        change = int(rng.integers(150, 450))
        e_a, e_b = arx_residuals(rng, 601, change + 1, 0.5, 0.8)
        cp = locate_change(loglik(e_a, 1.0) - loglik(e_b, 1.0), 100, 500, 0.95, seed=i)
        covered += cp.lo <= change <= cp.hi
        widths.append(cp.hi - cp.lo)
        errors.append(abs(cp.at - change))
    assert covered >= 170
    assert np.median(widths) < 100 and np.median(errors) < 20


def test_a_larger_change_is_located_more_tightly():
    rng = np.random.default_rng(2)
    def width(after):
        e_a, e_b = arx_residuals(rng, 601, 300, 0.5, after)
        cp = locate_change(loglik(e_a, 1.0) - loglik(e_b, 1.0), 100, 500, seed=0)
        return cp.hi - cp.lo
    assert np.median([width(0.9) for _ in range(20)]) < np.median([width(0.6) for _ in range(20)])


def test_onset_finds_where_a_model_starts_to_explain_the_output():
    rng = np.random.default_rng(3)
    stationary = rng.standard_normal(600)
    assert sum(locate_onset(rng.standard_normal(600), 1.0) > 0 for _ in range(100)) <= 5
    assert locate_onset(stationary, 1.0) == 0
    late = np.concatenate([3.0 * rng.standard_normal(200), rng.standard_normal(400)])
    assert abs(locate_onset(late, 1.0) - 200) < 20


@pytest.fixture(scope="module")
def friction_log(tmp_path_factory):
    """The issue's seed-5 servo: nominal, high friction, nominal, 40 s each at 40 dB."""
    path = tmp_path_factory.mktemp("offline") / "s5.csv"
    r = simulate(parse_schedule("nominal:40,high-friction:40,nominal:40"), seed=5, snr_db=40)
    write_log(path, r.t, r.u, r.y)
    return path, r


def classified_correctly(segments, condition, n):
    """Fraction of each condition's samples in the cluster most of its samples went to."""
    cluster = np.full(n, -1)
    for s in segments:
        if s.kind == "converged":
            cluster[s.start:s.end] = s.cluster
    out = []
    for c in np.unique(condition):
        got = cluster[condition == c]
        ids, counts = np.unique(got[got >= 0], return_counts=True)
        out.append(counts.max() / len(got) if len(ids) else 0.0)
    return out


def test_two_sided_classifies_nearly_every_sample_and_brackets_each_change(friction_log):
    path, r = friction_log
    two, causal = analyze(path), analyze(path, CAUSAL)
    seg2, seg1 = two.logs[0].segments, causal.logs[0].segments
    for segments in (seg1, seg2):  # contiguous, covering the log
        assert segments[0].start == 0 and segments[-1].end == len(r.y)
        assert all(a.end == b.start and a.end > a.start for a, b in zip(segments, segments[1:]))
    condition = np.array([0] * 2000 + [1] * 2000 + [2] * 2000)
    assert min(classified_correctly(seg2, condition, len(r.y))) > 0.95
    assert min(classified_correctly(seg2, condition, len(r.y))) > min(classified_correctly(seg1, condition, len(r.y)))
    assert seg2[0].kind == "converged" and seg2[0].start == 0  # start-up classified from sample 0
    changes = [s for s in seg2 if s.change_at is not None]
    assert [s.detected_at for s in changes] == [s.detected_at for s in seg1 if s.detected_at is not None]
    for s, truth in zip(changes, (2000, 4000)):
        lo, hi = s.change_ci
        assert s.start == lo and s.end == max(hi, lo + 1) and lo <= s.change_at <= hi
        assert abs(s.change_at - truth) <= 25  # 0.5 s
    assert all(s.change_at is None for s in seg1)
    # patterns and clusters are the causal run's: only where segments begin and end moved
    assert [(c.id, c.count) for c in two.clusters] == [(c.id, c.count) for c in causal.clusters]
    assert [c.mean.tolist() for c in two.clusters] == [c.mean.tolist() for c in causal.clusters]


def test_change_points_in_the_json_and_the_registry(friction_log, tmp_path):
    path, _ = friction_log
    registry = str(tmp_path / "r.sqlite")
    result = analyze(path, registry=registry)
    rows = [s for s in analysis_to_json(result)["logs"][0]["segments"] if s["change_at"] is not None]
    assert len(rows) == 2
    for row in rows:
        assert row["t_change"] == pytest.approx(row["change_at"] * 0.02)
        assert row["t_change_ci"] == pytest.approx([k * 0.02 for k in row["change_ci"]])
    stored = analyze(path, registry=registry).logs[0]
    assert stored.stored and [(s.change_at, s.change_ci) for s in stored.segments] == \
        [(s.change_at, s.change_ci) for s in result.logs[0].segments]


def test_the_paper_preset_is_causal():
    assert load_config(None, "paper").segmentation.two_sided is False
    assert Config().segmentation.two_sided is True


def test_the_zone_samples_do_not_depend_on_the_blocks(friction_log):
    """Stage 1 fed in blocks of 997 samples keeps the same samples around its zones as fed
    whole, and they hold each zone with a margin on either side."""
    from fdi_audit.analysis import PieceStage1

    _, r = friction_log
    kept = []
    for block in (len(r.y), 997):
        sink = PieceStage1(Config(), "log")
        sink.start_piece(0)
        for a in range(0, len(r.y), block):
            sink.feed(r.u[a:a + block], r.y[a:a + block])
        sink.end_piece()
        stretches = sink.finish().stretches
        kept.append([(c.start, c.y.tolist(), c.u.tolist()) for c in sink.zones.chunks])
    assert kept[0] == kept[1]
    zones = [s for s in stretches if s.kind == "transition"]
    assert len(zones) >= 3
    for zone in zones:  # each zone with three tiles either side, nothing else
        a, b = max(zone.start - 450, 0), min(zone.end + 450, len(r.y))
        assert any(start <= a and b <= start + len(y) for start, y, _ in kept[0])
    wanted = np.zeros(len(r.y), bool)
    for zone in zones:
        wanted[max(zone.start - 450, 0):zone.end + 450] = True
    assert sum(len(y) for _, y, _ in kept[0]) == wanted.sum()
    for start, y, _ in kept[0]:
        assert y == r.y[start:start + len(y)].tolist()


def test_the_kept_samples_are_bounded():
    """A transition that never ends (the model never fits) holds at most the keeper's
    budget, and the recent samples it holds are bounded by its reach."""
    from fdi_audit.offline import ZoneKeeper
    from fdi_audit.stage1 import Stretch

    keeper = ZoneKeeper(0, pad=10, reach=50, budget=1000)
    stretches = [Stretch("transition", 0, 0)]
    for _ in range(100):
        keeper.feed(np.arange(100.0), np.arange(100.0), stretches)
        assert sum(len(y) for _, _, y in keeper.recent) <= 50 + 10 + 2 * 100
    stretches[0].end = keeper.k
    keeper.finish(stretches)
    assert all(part.base is None for _, us, ys in keeper.runs for part in us + ys)  # no view holds a block
    chunks = keeper.chunks
    assert len(chunks) == 1 and chunks[0].start == 0 and len(chunks[0].y) == 1000
    assert chunks[0].y.tolist() == (np.arange(1000) % 100).tolist()


def stationary_log(rng, n, theta, noise=0.05):
    """u, y (n,) of the ARX(2, 2, 1) model ``theta`` driven by a white input."""
    u = rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(2, n):
        y[t] = theta @ [y[t - 1], y[t - 2], u[t - 1], u[t - 2]] + noise * rng.standard_normal()
    return u, y


def test_a_detected_zone_between_two_stretches_of_one_cluster_stays():
    """Both sides in one cluster: the zone and its detection stay as the causal pass found
    them, even where that model explains the output (stage 2 may have merged two
    conditions, and the detection is then a real change)."""
    from fdi_audit.config import ModelConfig
    from fdi_audit.offline import ZoneSamples, two_sided
    from fdi_audit.offline.keep import Chunk
    from fdi_audit.stage2 import Segment

    theta = np.array([1.5, -0.7, 1.0, 0.5])
    u, y = stationary_log(np.random.default_rng(4), 3000, theta)
    segments = [Segment("converged", 0, 1400, 1, patterns=9, theta=theta),
                Segment("transition", 1400, 1700, detected_at=1550, test="parameter"),
                Segment("converged", 1700, 3000, 1, patterns=8, theta=theta)]
    out = two_sided(segments, ZoneSamples([Chunk(1100, u[1100:2000], y[1100:2000])]), ModelConfig(),
                    [(0, 3000)], 150)
    assert out == segments


def test_the_streamed_two_sided_analysis_equals_the_whole_one(friction_log, monkeypatch):
    """Read in small blocks (a CSV streams in blocks of BLOCK_BYTES) or whole, the
    two-sided segments are the same."""
    from fdi_audit.logs import csv_source

    path, _ = friction_log
    whole = analysis_to_json(analyze(path, keep_samples=True))
    monkeypatch.setattr(csv_source, "BLOCK_BYTES", 30011)
    streamed = analysis_to_json(analyze(path))
    assert streamed["logs"][0]["segments"] == whole["logs"][0]["segments"]
    assert sum(s["change_at"] is not None for s in streamed["logs"][0]["segments"]) == 2
