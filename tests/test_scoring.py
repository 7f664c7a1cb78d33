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
