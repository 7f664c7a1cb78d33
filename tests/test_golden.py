"""The paper's experiment reproduced, and the realistic case at 40 dB SNR."""

import numpy as np
import pytest

from fdi_audit.stage2 import DecisionDirectedClusterer
from fdi_audit.config import load_config
from fdi_audit.stage1 import run_stage1
from fdi_audit.stage2 import classify
from fdi_audit.sim.scoring import score
from fdi_audit.sim import parse_schedule, simulate

FAULTS = ["no-speed-feedback", "low-armature-resistance", "high-friction"]


def analyse(result, preset="default"):
    cfg = load_config(preset=preset)
    clusterer = DecisionDirectedClusterer(cfg.clustering, cfg.model.dim)
    segments = classify([run_stage1(result.u, result.y, cfg)], clusterer)[0]
    return segments, clusterer


def converged_clusters_in_order(segments):
    out = []
    for s in segments:
        if s.kind == "converged" and (not out or out[-1] != s.cluster):
            out.append(s.cluster)
    return out


@pytest.mark.parametrize("preset", ["default", "paper"])
def test_paper_experiment_finds_nominal_a_b_c_as_classes_1_to_4_and_recognises_the_return(preset):
    """Paper section 4: nominal, then faults a, b, c, each new; then back to nominal.
    White equation error (the paper's C = 1 case), no sensor noise."""
    r = simulate(parse_schedule("nominal:30,a:30,b:30,c:30,nominal:30"), seed=0,
                 equation_noise_std=0.002)
    segments, clusterer = analyse(r, preset)
    assert converged_clusters_in_order(segments) == [1, 2, 3, 4, 1]
    assert [c.id for c in clusterer.clusters] == [1, 2, 3, 4]
    s = score(segments, r.condition, r.names, 0.02)
    assert s.one_cluster_per_condition and s.distinct_clusters
    if preset == "default":  # transition zones between every pair of conditions
        assert s.impure == 0 and s.false_transitions == 0 and max(s.delays) < 5.0
        kinds = [seg.kind for seg in segments]
        assert kinds == ["transition", "converged"] * 5


def test_paper_preset_energy_threshold_is_too_high_for_this_plant_and_says_so():
    """The literal aT = 0.01 never fires on this servo at this noise: after a fault the
    window energy stays far below it. The clusters still separate (see above), but no
    transition zone is found, which is why the default uses the parameter test."""
    r = simulate(parse_schedule("nominal:30,a:30"), seed=0, equation_noise_std=0.002)
    segments, _ = analyse(r, "paper")
    assert [s.kind for s in segments if s.kind == "transition"] == ["transition"]  # start-up only


@pytest.mark.parametrize("snr", [40, 30])
@pytest.mark.parametrize("seed", range(10))
def test_realistic_sensor_noise_shuffled_faults(seed, snr):
    """At 40 and 30 dB SNR with the fault order shuffled: one cluster per condition,
    distinct clusters, no false transition, every change detected within 5 s."""
    rng = np.random.default_rng(1000 + seed)
    f = list(rng.permutation(FAULTS))
    order = ["nominal", f[0], f[1], "nominal", f[2], f[0]]
    r = simulate(parse_schedule(",".join(f"{c}:30" for c in order)), seed=seed, snr_db=snr)
    segments, _ = analyse(r)
    s = score(segments, r.condition, r.names, 0.02)
    assert s.one_cluster_per_condition, s.mapping
    assert s.distinct_clusters, s.mapping
    assert s.impure == 0
    assert s.false_transitions == 0
    assert max(s.delays) <= 5.0, s.delays


@pytest.mark.parametrize("seed", range(3))
def test_the_same_faults_at_40_and_30_db_are_one_cluster_each(seed):
    """Two logs, one clusterer (as with one registry): nominal and high friction recorded at
    40 dB, then at 30 dB in the other order. A consistent estimator makes them the same
    clusters; only two clusters exist at the end."""
    cfg = load_config()
    a = simulate(parse_schedule("nominal:30,high-friction:30"), seed=seed, snr_db=40)
    b = simulate(parse_schedule("high-friction:30,nominal:30"), seed=100 + seed, snr_db=30)
    clusterer = DecisionDirectedClusterer(cfg.clustering, cfg.model.dim)
    first, second = classify([run_stage1(a.u, a.y, cfg), run_stage1(b.u, b.y, cfg)], clusterer)
    assert len(clusterer.clusters) == 2
    sa, sb = score(first, a.condition, a.names, 0.02), score(second, b.condition, b.names, 0.02)
    for name in ("nominal", "high-friction"):
        assert sa.mapping[name] == sb.mapping[name] and len(sa.mapping[name]) == 1
