"""Confusion matrix, one-to-one cluster matching and recurrence on hand-built segments."""

import numpy as np
import pytest

from fdi_audit.stage2 import Segment
from fdi_audit.sim.scoring import (NOT_CLASSIFIED, OTHER, across_log_recurrence, assignment, confusion,
                               match_clusters, within_log_recurrence)

NAMES = ["nominal", "a", "b"]
# nominal 0-10, a 10-20, b 20-30, nominal 30-40
CONDITION = np.repeat([0, 1, 2, 0], 10)


def segs(*rows):
    return [Segment(kind, start, end, cluster) for kind, start, end, cluster in rows]


# b is split between its own cluster 3 and a's cluster 2 (4 samples each)
SPLIT = segs(("transition", 0, 3, None), ("converged", 3, 10, 1), ("transition", 10, 12, None),
             ("converged", 12, 20, 2), ("transition", 20, 22, None), ("converged", 22, 26, 3),
             ("converged", 26, 30, 2), ("transition", 30, 31, None), ("converged", 31, 40, 1))


def test_split_condition_keeps_the_matching_with_the_most_samples():
    assert match_clusters(SPLIT, CONDITION, NAMES) == {"nominal": 1, "a": 2, "b": 3}
    c = confusion(SPLIT, CONDITION, NAMES)
    assert c.columns == [*NAMES, OTHER, NOT_CLASSIFIED]
    np.testing.assert_array_equal(c.counts, [[16, 0, 0, 0, 4],
                                             [0, 8, 0, 0, 2],
                                             [0, 4, 4, 0, 2]])
    assert c.accuracy == pytest.approx(28 / 32)


def test_extra_cluster_goes_to_other_and_rows_follow_the_given_order():
    extra = segs(("transition", 0, 2, None), ("converged", 2, 10, 1), ("transition", 10, 11, None),
                 ("converged", 11, 15, 2), ("converged", 15, 20, 9), ("guard", 20, 24, None),
                 ("converged", 24, 30, 3), ("converged", 30, 40, 1))
    c = confusion(extra, CONDITION, NAMES, conditions=["b", "a", "nominal", "c"])
    assert c.columns == ["b", "a", "nominal", "c", OTHER, NOT_CLASSIFIED]
    # a: cluster 9 (5 samples) beats cluster 2 (4); cluster 2 is left over
    np.testing.assert_array_equal(c.counts, [[6, 0, 0, 0, 0, 4],
                                             [0, 5, 0, 0, 4, 1],
                                             [0, 0, 18, 0, 0, 2],
                                             [0, 0, 0, 0, 0, 0]])
    assert c.accuracy == pytest.approx(29 / 33)
    both = c + c
    np.testing.assert_array_equal(both.counts, 2 * c.counts)
    assert both.accuracy == pytest.approx(c.accuracy)
    with pytest.raises(ValueError):
        c + confusion(extra, CONDITION, NAMES)


def test_merged_conditions_count_against_the_condition_that_lost_its_cluster():
    merged = segs(("transition", 0, 2, None), ("converged", 2, 10, 1), ("transition", 10, 12, None),
                  ("converged", 12, 30, 2), ("converged", 30, 40, 1))
    # cluster 2 holds 8 samples of a and 10 of b: it is b's, and a's samples count as b
    assert match_clusters(merged, CONDITION, NAMES) == {"nominal": 1, "a": None, "b": 2}
    np.testing.assert_array_equal(confusion(merged, CONDITION, NAMES).counts,
                                  [[18, 0, 0, 0, 2], [0, 0, 8, 0, 2], [0, 0, 10, 0, 0]])


def test_nothing_classified_has_no_accuracy():
    none = segs(("transition", 0, 40, None))
    c = confusion(none, CONDITION, NAMES)
    assert np.isnan(c.accuracy)
    np.testing.assert_array_equal(c.counts[:, -1], [20, 10, 10])
    assert match_clusters(none, CONDITION, NAMES) == {"nominal": None, "a": None, "b": None}
    assert within_log_recurrence(none, CONDITION) == (0, 1)


def test_assignment_maximises_matched_samples_not_greedy_choice():
    # greedy would give true 0 -> 5 (3 samples) and leave true 1 with nothing; optimum: 0->6, 1->5
    truth = np.array([0, 0, 0, 0, 0, 1, 1, 1])
    pred = np.array([5, 5, 5, 6, 6, 5, 5, 5])
    assert assignment(truth, pred) == {0: 6, 1: 5}


def test_within_log_recurrence_compares_each_repeat_with_the_first_stretch():
    assert within_log_recurrence(SPLIT, CONDITION) == (1, 1)
    condition = np.repeat([0, 1, 0, 1], 10)
    rows = segs(("transition", 0, 2, None), ("converged", 2, 10, 1), ("converged", 10, 20, 2),
                ("converged", 20, 30, 1), ("converged", 30, 33, 2), ("converged", 33, 40, 4))
    assert within_log_recurrence(rows, condition) == (1, 2)  # the second a is mostly cluster 4


def test_across_log_recurrence_counts_conditions_the_first_log_had_a_cluster_for():
    first = {"nominal": 1, "a": 2, "b": 3, "c": None}
    second = {"nominal": 1, "a": 3, "b": None, "c": 4, "d": 7}
    assert across_log_recurrence(first, second) == (1, 3)
    assert across_log_recurrence(first, first) == (3, 3)


# --- detection, coverage and localisation, the same rules for the causal and two-sided modes

from types import SimpleNamespace  # noqa: E402

from fdi_audit.config import load_config  # noqa: E402
from fdi_audit.sim.scoring import attribute, detector_reach, localise, localise_segments, score  # noqa: E402


def seg(kind, start, end, cluster=None, detected_at=None, test=None, change_at=None, change_ci=None):
    return SimpleNamespace(kind=kind, start=start, end=end, cluster=cluster, detected_at=detected_at, test=test,
                           change_at=change_at, change_ci=change_ci)


def test_a_detection_belongs_to_the_latest_change_before_it_within_the_reach():
    changes = np.array([100, 300, 500])
    # 90: before any change; 110: the first change's; 130: a second detection of it;
    # 340: the second change's; 560 >= 500 + 50: too late for the third, which is missed
    first, false = attribute([340, 110, 90, 130, 560], changes, reach=50)
    assert first.tolist() == [110, 340, -1] and false == 3
    assert attribute([], changes, 50)[0].tolist() == [-1, -1, -1]


def test_causal_and_two_sided_segments_of_one_analysis_score_alike():
    """The same detections, the zone before (causal, backdated) or after (two-sided, shrunk to
    the change's interval): delays, misses and false detections do not depend on the zone."""
    condition = np.repeat([0, 1, 0], [1000, 1000, 1000])
    causal = [seg("transition", 0, 200), seg("converged", 200, 900, 1), seg("transition", 900, 1200, detected_at=1040),
              seg("converged", 1200, 1500, 2), seg("transition", 1500, 1700, detected_at=1600),
              seg("converged", 1700, 3000, 2)]
    two_sided = [seg("converged", 0, 995, 1),
                 seg("transition", 995, 1010, detected_at=1040, change_at=1003, change_ci=(995, 1009)),
                 seg("converged", 1010, 1500, 2), seg("transition", 1500, 1700, detected_at=1600),
                 seg("converged", 1700, 3000, 2)]
    for segments in (causal, two_sided):
        s = score(segments, condition, ["nominal", "fault"], 0.02, reach=750, tolerance=10)
        # 1600 is a second detection of the change at 1000; the change at 2000 is missed
        assert s.delays == [pytest.approx(0.8), np.inf] and s.false_transitions == 1
        assert s.impure == 1  # 1700-3000 holds 1000 samples of nominal: the missed change
    # without a tolerance the two-sided first segment, 0-995, is pure; 1010-1500 is fault only
    assert score(two_sided, condition, ["nominal", "fault"], 0.02, reach=750).impure == 1
    assert score(two_sided[:1] + [seg("converged", 995, 3000, 2)], condition, ["nominal", "fault"], 0.02,
                 reach=750, tolerance=10).impure == 1


def test_the_default_reach_is_the_detectors():
    d = load_config().detection
    assert detector_reach(load_config()) == max(d.parameter_scales) * d.window + d.lag + d.window
    condition = np.repeat([0, 1], [3000, 3000])
    late = [seg("converged", 0, 3000, 1), seg("transition", 3000, 3100, detected_at=3000 + detector_reach(load_config())),
            seg("converged", 3100, 6000, 2)]
    s = score(late, condition, ["nominal", "fault"], 0.02)
    assert s.delays == [np.inf] and s.false_transitions == 1


def test_coverage_is_each_conditions_share_in_its_matched_cluster():
    c = confusion(SPLIT, CONDITION, NAMES)
    np.testing.assert_allclose(c.coverage, [16 / 20, 8 / 10, 4 / 10])
    empty = confusion(SPLIT, CONDITION, NAMES, conditions=[*NAMES, "c"])
    assert np.isnan(empty.coverage[-1]) and empty.coverage[0] == pytest.approx(0.8)


def test_localisation_takes_the_nearest_estimate_within_the_bound_and_checks_its_interval():
    changes = np.array([1000, 2000, 3000])
    loc = localise([1004, 1990, 2600, 5000], changes, 0.02, bound=300,
                   intervals=[(998, 1010), (1985, 1995), (2550, 2700), (4990, 5010)])
    np.testing.assert_allclose(loc.errors, [0.08, 0.2, np.inf])  # 2600 is 400 from 3000
    assert loc.covered.tolist() == [True, False] and loc.extra == 2
    none = localise([], changes, 0.02, bound=300)
    assert np.isinf(none.errors).all() and none.covered is None and none.extra == 0


def test_localisation_of_segments_leaves_out_unobservable_changes_and_causal_zones():
    condition = np.repeat([0, 1, 0], [1000, 1000, 1000])
    segments = [seg("converged", 0, 995, 1),
                seg("transition", 995, 1010, detected_at=1040, change_at=1003, change_ci=(995, 1009)),
                seg("converged", 1010, 1900, 2), seg("unexcited", 1900, 2100),
                seg("transition", 2100, 2300, detected_at=2200), seg("converged", 2300, 3000, 1)]
    loc = localise_segments(segments, condition, 0.02, bound=750)
    np.testing.assert_allclose(loc.errors, [0.06])  # the change at 2000 is inside unexcited input
    assert loc.covered.tolist() == [True]
