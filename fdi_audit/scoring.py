"""Score an analysis against the simulator's ground truth (used by tests and benchmarks)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np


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
