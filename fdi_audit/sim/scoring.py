"""Score an analysis against the simulator's ground truth (used by tests and benchmarks)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment


@dataclass
class Score:
    """``delays``: seconds from each true change to its detection (inf = missed).
    ``false_transitions``: transition zones that contain no true change.
    ``mapping``: condition -> clusters its converged samples went to; ``impure``: converged
    segments whose samples span more than one condition. ``unexcited_changes``: true
    changes inside unexcited input (or the transition next to it that fired no test):
    unobservable, so neither detected nor missed; they have no delay."""

    delays: list[float] = field(default_factory=list)
    false_transitions: int = 0
    mapping: dict[str, set[int]] = field(default_factory=dict)
    impure: int = 0
    unexcited_changes: int = 0

    @property
    def one_cluster_per_condition(self) -> bool:
        return all(len(c) == 1 for c in self.mapping.values())

    @property
    def distinct_clusters(self) -> bool:
        firsts = [next(iter(c)) for c in self.mapping.values() if c]
        return len(firsts) == len(set(firsts))


def score(segments, condition: np.ndarray, names: list[str], sample_time: float) -> Score:
    """segments: objects with kind, start, end, cluster, detected_at, test (sample indices).
    condition: (n,) int condition index per sample; names: condition names. Unexcited
    segments are neither detections nor false alarms and are not classified."""
    changes = np.flatnonzero(np.diff(condition)) + 1
    result = Score(mapping={name: set() for name in names})
    unobservable = [(s.start, s.end) for s in segments if s.kind == "unexcited" or s.test == "unexcited"]
    for c in changes:
        if any(a <= c < b for a, b in unobservable):
            result.unexcited_changes += 1
            continue
        hits = [s.detected_at for s in segments
                if s.kind == "transition" and s.detected_at is not None and s.start <= c < s.end]
        result.delays.append((min(hits) - c) * sample_time if hits and min(hits) >= c else np.inf)
    for s in segments:
        inside = [c for c in changes if s.start <= c < s.end]
        if s.kind == "transition" and s.detected_at is not None and not inside:
            result.false_transitions += 1
        if s.kind == "converged":
            conds = Counter(condition[s.start:s.end].tolist())
            if len(conds) > 1:
                result.impure += 1
            result.mapping[names[conds.most_common(1)[0][0]]].add(s.cluster)
    return result


OTHER = "other clusters"
NOT_CLASSIFIED = "not classified"


@dataclass
class Confusion:
    """Samples of each true condition (rows, ``conditions``) by where they went: the cluster
    matched one-to-one to each condition (first C columns, in row order), clusters matched to
    no condition (``OTHER``) and samples in no cluster (``NOT_CLASSIFIED``: transition,
    guard, unexcited). ``counts``: (C, C + 2) int. Runs add up with ``+``."""

    conditions: list[str]
    counts: np.ndarray

    @property
    def columns(self) -> list[str]:
        return [*self.conditions, OTHER, NOT_CLASSIFIED]

    @property
    def accuracy(self) -> float:
        """Correctly clustered / classified samples (nan when none was classified)."""
        classified = self.counts[:, :-1].sum()
        return float(np.trace(self.counts[:, :-2]) / classified) if classified else float("nan")

    def __add__(self, other: "Confusion") -> "Confusion":
        if other.conditions != self.conditions:
            raise ValueError(f"confusion matrices over different conditions: {self.conditions} vs {other.conditions}")
        return Confusion(self.conditions, self.counts + other.counts)


def sample_clusters(segments, n: int) -> np.ndarray:
    """(n,) int: the cluster of every sample of a converged segment, -1 elsewhere."""
    out = np.full(n, -1, dtype=np.int64)
    for s in segments:
        if s.kind == "converged" and s.cluster is not None:
            out[s.start:s.end] = s.cluster
    return out


def assignment(truth: np.ndarray, predicted: np.ndarray) -> dict[int, int]:
    """One-to-one matching of predicted labels to true labels (both (m,) int) that keeps the
    most samples in matched pairs (``linear_sum_assignment`` on the label x label counts);
    {true label: predicted label}, only pairs that share at least one sample."""
    ti, tv = np.unique(truth, return_inverse=True)
    pi, pv = np.unique(predicted, return_inverse=True)
    counts = np.zeros((len(ti), len(pi)), dtype=np.int64)
    np.add.at(counts, (tv, pv), 1)
    return {int(ti[r]): int(pi[c]) for r, c in zip(*linear_sum_assignment(counts, maximize=True))
            if counts[r, c] > 0}


def match_clusters(segments, condition: np.ndarray, names: list[str]) -> dict[str, int | None]:
    """{condition name: its cluster} by ``assignment`` over the classified samples; a
    condition with no classified sample, or left without a cluster, maps to None."""
    labels = sample_clusters(segments, len(condition))
    keep = labels >= 0
    matched = assignment(condition[keep], labels[keep])
    return {name: matched.get(i) for i, name in enumerate(names)}


def confusion(segments, condition: np.ndarray, names: list[str],
              conditions: list[str] | None = None) -> Confusion:
    """The ``Confusion`` of one analysed log: ``condition`` (n,) indexes ``names``; rows in
    the order of ``conditions`` (default ``names``; it must contain every name)."""
    conditions = list(names) if conditions is None else list(conditions)
    labels = sample_clusters(segments, len(condition))
    column = {cluster: conditions.index(name) for name, cluster in
              match_clusters(segments, condition, names).items() if cluster is not None}
    row_of = np.array([conditions.index(name) for name in names], dtype=np.int64)
    counts = np.zeros((len(conditions), len(conditions) + 2), dtype=np.int64)
    unmatched, unclassified = len(conditions), len(conditions) + 1
    cols = np.array([unclassified if c < 0 else column.get(int(c), unmatched) for c in labels], dtype=np.int64)
    np.add.at(counts, (row_of[condition], cols), 1)
    return Confusion(conditions, counts)


def within_log_recurrence(segments, condition: np.ndarray) -> tuple[int, int]:
    """(recognised, repeats): a repeat is a stretch of a condition that already had a stretch
    earlier in the log; it is recognised when the cluster holding most of its classified
    samples is the one holding most of the condition's first stretch."""
    labels = sample_clusters(segments, len(condition))
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(condition)) + 1, [len(condition)]])
    first: dict[int, int | None] = {}
    recognised = repeats = 0
    for a, b in zip(bounds[:-1], bounds[1:]):
        got = labels[a:b][labels[a:b] >= 0]
        majority = int(np.bincount(got).argmax()) if len(got) else None
        c = int(condition[a])
        if c not in first:
            first[c] = majority
            continue
        repeats += 1
        recognised += majority is not None and majority == first[c]
    return recognised, repeats


def across_log_recurrence(first: dict[str, int | None], second: dict[str, int | None]) -> tuple[int, int]:
    """(recognised, comparable) over the conditions of a second log that the first log also
    had a cluster for (``match_clusters`` of each log, cluster ids from one registry): a
    condition is recognised when it got the same cluster in both logs."""
    comparable = [name for name in second if first.get(name) is not None]
    return sum(second[name] == first[name] for name in comparable), len(comparable)
