"""Score an analysis against the simulator's ground truth (used by tests and benchmarks)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment


@dataclass
class Score:
    """``delays``: seconds from each true change to its detection (inf = missed), in the
    order of the changes, unobservable ones left out. ``false_transitions``: detections
    that belong to no true change (``attribute``). ``mapping``: condition -> clusters its
    converged samples went to; ``impure``: converged segments holding more than the
    tolerance of samples of a condition other than their majority. ``unexcited_changes``:
    true changes inside unexcited input (or the transition next to it that fired no test):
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


def detector_reach(config) -> int:
    """How far before the sample a test fires at its transition zone can begin [samples]:
    the longest test window, the lag and one window (the span ``offline.ZoneKeeper`` is
    given in ``analysis.pieces``). The bound within which a detection belongs to a change."""
    d = config.detection
    return max(d.parameter_scales) * d.window + d.lag + d.window


def true_changes(condition: np.ndarray) -> np.ndarray:
    """(k,) int: the first sample of each new condition in ``condition`` (n,)."""
    return np.flatnonzero(np.diff(condition)) + 1


def unobservable(segments, changes: np.ndarray) -> np.ndarray:
    """(k,) bool: the ``changes`` inside an unexcited segment or a transition that fired no
    test because its input was unexcited."""
    spans = [(s.start, s.end) for s in segments if s.kind == "unexcited" or s.test == "unexcited"]
    return np.array([any(a <= c < b for a, b in spans) for c in changes], bool)


def attribute(detections, changes: np.ndarray, reach: int) -> tuple[np.ndarray, int]:
    """Detections (sample indices, any order) against the true ``changes`` (k,) increasing:
    a detection belongs to the latest change at or before it when it lies less than
    ``reach`` samples after it; a change is detected by the first detection that belongs
    to it. (first detection per change (k,) int, -1 = none; false detections: those that
    belong to no change, and every later one of a change already detected)."""
    first = np.full(len(changes), -1, dtype=np.int64)
    false = 0
    for d in sorted(int(d) for d in detections):
        j = int(np.searchsorted(changes, d, side="right")) - 1
        if j < 0 or d - changes[j] >= reach or first[j] >= 0:
            false += 1
        else:
            first[j] = d
    return first, false


def score(segments, condition: np.ndarray, names: list[str], sample_time: float, reach: int | None = None,
          tolerance: int = 0) -> Score:
    """segments: objects with kind, start, end, cluster, detected_at, test (sample indices).
    condition: (n,) int condition index per sample; names: condition names. Detections are
    the transitions' ``detected_at`` (the causal detection sample, in either mode), scored
    by ``attribute`` within ``reach`` samples (default ``detector_reach`` of the default
    configuration). A converged segment is impure when more than ``tolerance`` of its
    samples belong to conditions other than its majority. Unexcited segments are neither
    detections nor false alarms and are not classified; a detection belonging to an
    unobservable change is neither."""
    if reach is None:
        from fdi_audit.config import load_config

        reach = detector_reach(load_config())
    changes = true_changes(condition)
    result = Score(mapping={name: set() for name in names})
    skip = unobservable(segments, changes)
    detections = [s.detected_at for s in segments if s.kind == "transition" and s.detected_at is not None]
    first, result.false_transitions = attribute(detections, changes, reach)
    for c, d, excused in zip(changes, first, skip):
        if excused:
            result.unexcited_changes += 1
        else:
            result.delays.append((d - c) * sample_time if d >= 0 else np.inf)
    for s in segments:
        if s.kind == "converged":
            conds = Counter(condition[s.start:s.end].tolist())
            (majority, most), = conds.most_common(1)
            if s.end - s.start - most > tolerance:
                result.impure += 1
            result.mapping[names[majority]].add(s.cluster)
    return result


def nearest(points, changes: np.ndarray, bound: int) -> np.ndarray:
    """(k,) int: for each true change, the index into ``points`` (sample indices) of the
    nearest point less than ``bound`` samples away, -1 if there is none."""
    points = np.asarray(points, dtype=np.int64)
    out = np.full(len(changes), -1, dtype=np.int64)
    if len(points):
        for j, c in enumerate(changes):
            i = int(np.argmin(np.abs(points - c)))
            out[j] = i if abs(points[i] - c) < bound else -1
    return out


@dataclass
class Localisation:
    """Estimated change points against the observable true changes of one log: ``errors``
    |estimate - change| [s] per change (inf = none within the bound); ``covered`` whether the
    change lies in its estimate's confidence interval (None without intervals); ``extra``:
    estimates nearest to no change."""

    errors: np.ndarray
    covered: np.ndarray | None
    extra: int


def localise(points, changes: np.ndarray, sample_time: float, bound: int, intervals=None) -> Localisation:
    """``points`` (m,) estimated first samples of new conditions, ``intervals`` (m, 2)
    inclusive [lo, hi] sample indices or None; ``changes`` (k,) the true ones; a change is
    located by the nearest point within ``bound`` samples (``nearest``)."""
    points = np.asarray(points, dtype=np.int64)
    which = nearest(points, changes, bound)
    got = which >= 0
    errors = np.full(len(changes), np.inf)
    errors[got] = np.abs(points[which[got]] - changes[got]) * sample_time
    covered = None
    if intervals is not None:
        iv = np.asarray(intervals, dtype=np.int64).reshape(-1, 2)
        covered = np.array([bool(iv[i, 0] <= c <= iv[i, 1]) for i, c in zip(which[got], changes[got])], bool)
    return Localisation(errors, covered, len(points) - len(set(which[got].tolist())))


def localise_segments(segments, condition: np.ndarray, sample_time: float, bound: int) -> Localisation:
    """``localise`` of the transitions' ``change_at`` (two-sided analysis; none in the
    causal mode), with their ``change_ci``, against the changes ``score`` does not excuse."""
    changes = true_changes(condition)
    changes = changes[~unobservable(segments, changes)]
    located = [s for s in segments if s.kind == "transition" and s.change_at is not None]
    return localise([s.change_at for s in located], changes, sample_time, bound,
                    [s.change_ci for s in located])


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

    @property
    def coverage(self) -> np.ndarray:
        """(C,) float: each condition's share of its samples in the cluster matched to it
        (nan for a condition without samples)."""
        rows = self.counts.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.diag(self.counts[:, :len(self.conditions)]) / rows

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
