"""Stage 2 fed as stage 1 settles: the decision-directed clusterer over each log's
stretches in order, and the segments they become. No I/O.

``Classifier`` takes, per log, the stretches in order, each as zero or more ``patterns``
calls (its tiles, in order) and then ``stretch`` (the stretch is complete). It makes the
same decisions and segments as running the clusterer over the whole stretches
(``classify`` is this fed at once): a converged stretch but a log's last is closed
(``DecisionDirectedClusterer.close_stretch``) when the log's next stretch begins, and from
then on its decisions are final, so its segments are made and its patterns dropped. A log's
last stretch waits for ``finish``: its guard-zone patterns may still be decided by later
logs. So stage 2 can run beside stage 1 (``settling``), holding only the open stretch."""

from __future__ import annotations

import copy
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from fdi_audit.stage2.ddc import Decision, DecisionDirectedClusterer
from fdi_audit.errors import LogDataError

#: a window estimate with zero covariance: no residual at all, which no recorded log has
EXACT_FIT = ("the ARX model fits the output exactly (zero residuals: a noise-free log), so its "
             "estimates have no covariance to cluster by; analyse a log with measurement noise "
             "(fdi-audit simulate --snr 40)")


@dataclass
class Segment:
    """One row of the analysis: kind "transition" | "converged" | "guard" | "unexcited",
    [start, end); ``reason``: why a transition lasted so long (``stage1.Stretch.reason``);
    ``change_at``: a transition's most likely change point, the first sample of the new
    condition, and ``change_ci`` (lo, hi) its confidence interval (two-sided analysis,
    ``offline``), None otherwise. All in sample indices. ``theta``: a converged segment's
    mean window estimate (d,) over its tiles, as this analysis made it (not stored)."""

    kind: str
    start: int
    end: int
    cluster: int | None = None
    new_cluster: bool = False
    distance: float | None = None
    detected_at: int | None = None
    test: str | None = None
    patterns: int = 0
    reason: str | None = None
    change_at: int | None = None
    change_ci: tuple[int, int] | None = None
    theta: np.ndarray | None = field(default=None, compare=False, repr=False)


@dataclass
class OpenStretch:
    """The stretch being fed: its tiles' [start, end) (n,) each, thetas (n, d), covariances
    (n, d, d) as chunks (``joined``), their first decisions, and its header once complete."""

    index: int
    starts: list = field(default_factory=list)
    ends: list = field(default_factory=list)
    thetas: list = field(default_factory=list)
    covs: list = field(default_factory=list)
    decisions: list[Decision] = field(default_factory=list)
    header: object = None  # the Stretch (its kind, bounds, detection), once complete

    def joined(self, name: str) -> np.ndarray:
        """All tiles' ``name`` ("starts", "ends", "thetas" or "covs") in one array (empty
        without tiles)."""
        parts = getattr(self, name)
        return np.concatenate(parts) if parts else np.zeros(0)


@dataclass
class LogOutput:
    """One log's segments, its last stretch (open until ``finish``) and, if kept, the
    thetas each cluster got from it: cluster id -> chunks (k, d), in log order."""

    segments: list[Segment] = field(default_factory=list)
    last: OpenStretch | None = None
    thetas: dict[int, list[np.ndarray]] = field(default_factory=lambda: defaultdict(list))

    def contribution(self, cluster: int) -> np.ndarray:
        """The thetas (k, d) this log's converged segments gave ``cluster``."""
        return np.concatenate(self.thetas[cluster])


class Classifier:
    """Stage 2, incremental (see the module docstring). ``decided``: a dict that collects
    every pattern's final decision keyed (log, stretch, pattern), or None; ``keep_thetas``:
    collect each log's thetas per cluster (``LogOutput.contribution``)."""

    def __init__(self, clusterer: DecisionDirectedClusterer, decided: dict | None = None,
                 keep_thetas: bool = False):
        self.clusterer = clusterer
        self.decided = decided
        self.keep_thetas = keep_thetas
        self.founded_at: dict[int, tuple[int, int, int]] = {}  # cluster id -> its founding key
        self.logs: list[LogOutput] = []
        self.open: OpenStretch | None = None

    def fork(self) -> "Classifier":
        """A copy to feed the next log to, leaving this one as it is (a stream pass that
        does not hold starts again from it): the clusterer copied deeply, the earlier logs'
        outputs shared, as feeding a log only changes that log's output until ``finish``.
        (A deep copy of everything grew with every log analysed before: quadratic in a
        call of thousands of logs.)"""
        twin = copy.copy(self)
        twin.clusterer = copy.deepcopy(self.clusterer)
        twin.decided = None if self.decided is None else dict(self.decided)
        twin.founded_at, twin.logs = dict(self.founded_at), list(self.logs)
        return twin

    def begin_log(self) -> None:
        self.logs.append(LogOutput())
        self.open = None

    def patterns(self, patterns: list) -> None:
        """More tiles of the log's current stretch (``stage1.Pattern``: start, end, theta
        (d,), cov (d, d)), in order."""
        if not patterns:
            return
        s = self.next_event()
        li, si, n = len(self.logs) - 1, s.index, len(s.decisions)
        keys = [(li, si, n + i) for i in range(len(patterns))]
        thetas = [p.theta for p in patterns]
        covs = [p.cov for p in patterns]
        stacked = np.array(covs)
        if not stacked.reshape(len(covs), -1).any(axis=1).all():
            raise LogDataError(EXACT_FIT)
        s.decisions += self.clusterer.add_all(thetas, covs, keys, (li, si))
        s.starts.append(np.array([p.start for p in patterns], np.int64))
        s.ends.append(np.array([p.end for p in patterns], np.int64))
        s.thetas.append(np.array(thetas))
        s.covs.append(stacked)

    def stretch(self, stretch) -> None:
        """The log's current stretch is complete (``stage1.Stretch``; its own ``patterns``
        are not read: they came through ``patterns``)."""
        self.next_event().header = stretch

    def next_event(self) -> OpenStretch:
        """The stretch the next call feeds: the open one, or after a complete one (which is
        then closed and made into segments) a new one."""
        s = self.open
        if s is not None and s.header is None:
            return s
        if s is not None:
            self.close(s)
        self.open = OpenStretch(0 if s is None else s.index + 1)
        return self.open

    def close(self, s: OpenStretch) -> None:
        """A complete stretch that is not its log's last: close it, make its segments."""
        li = len(self.logs) - 1
        if s.header.kind == "converged" and s.decisions:
            keys = [(li, s.index, pi) for pi in range(len(s.decisions))]
            self.clusterer.close_stretch((li, s.index), list(zip(keys, s.joined("thetas"), s.joined("covs"),
                                                                 s.decisions)))
        self.settle(li, s)

    def end_log(self) -> None:
        """The log's last stretch has been fed: it stays open until ``finish``."""
        self.logs[-1].last, self.open = self.open, None

    def finish(self) -> list[list[Segment]]:
        """Settle every log's last stretch; each log's segments, in order."""
        for li, log in enumerate(self.logs):
            if log.last is not None:
                self.settle(li, log.last)
                log.last = None
        if self.decided is not None:
            self.decided.update(self.clusterer.resolved)
        return [log.segments for log in self.logs]

    def settle(self, li: int, s: OpenStretch) -> None:
        """Make the segments of stretch ``s`` of log ``li`` from its final decisions."""
        resolved = self.clusterer.resolved
        final = [resolved.get((li, s.index, pi), d) for pi, d in enumerate(s.decisions)]
        for pi, d in enumerate(final):
            if d.action == "new":
                self.founded_at.setdefault(d.cluster, (li, s.index, pi))
        if self.decided is not None:
            self.decided.update(((li, s.index, pi), d) for pi, d in enumerate(final))
        log = self.logs[li]
        append_segments(log.segments, s.header, s.joined("starts").tolist(), s.joined("ends").tolist(), final,
                        {key[2]: c for c, key in self.founded_at.items() if key[:2] == (li, s.index)},
                        s.joined("thetas"))
        if self.keep_thetas:
            clusters, thetas = np.array([-1 if d.action == "guard" else d.cluster for d in final]), s.joined("thetas")
            for c in dict.fromkeys(clusters.tolist()):
                if c != -1:
                    log.thetas[c].append(thetas[clusters == c])


def append_segments(segments: list[Segment], s, starts: list[int], ends: list[int],
                    final: list[Decision], founder_of: dict[int, int], thetas: np.ndarray) -> None:
    """Append stretch ``s``'s segments to its log's ``segments``: a converged stretch is cut
    into runs of tiles (starts, ends, thetas (n, d)) with the same decision kind and cluster
    (``final``); founder_of: tile index -> the cluster it founded."""
    if s.kind != "converged":
        segments.append(Segment(s.kind, s.start, s.end, detected_at=s.detected_at, test=s.test, reason=s.reason))
        return
    prev = segments[-1] if segments else None
    for pi, d in enumerate(final):
        kind, cluster = ("guard", None) if d.action == "guard" else ("converged", d.cluster)
        new = cluster is not None and founder_of.get(pi) == cluster
        if prev and prev.kind == kind and prev.cluster == cluster and prev.start >= s.start:
            prev.end = ends[pi]
            prev.patterns += 1
            prev.distance = max(prev.distance, d.distance)
            prev.new_cluster = prev.new_cluster or new
            prev.theta = prev.theta + (thetas[pi] - prev.theta) / prev.patterns
        else:
            prev = Segment(kind, s.start if pi == 0 else starts[pi], ends[pi], cluster, new,
                           d.distance, patterns=1, theta=thetas[pi])
            segments.append(prev)
    segments[-1].end = s.end


def feed_stage2(logs: list[list], classifier: Classifier) -> Classifier:
    """Feed whole stretches (``stage1.Stretch``) of each log, in order, to ``classifier``;
    returns it."""
    for stretches in logs:
        classifier.begin_log()
        for stretch in stretches:
            classifier.patterns(stretch.patterns)
            classifier.stretch(stretch)
        classifier.end_log()
    return classifier


def classify(logs: list[list], clusterer: DecisionDirectedClusterer) -> list[list[Segment]]:
    """Stage 2 over whole logs: cluster the patterns of each log's stretches, in order;
    the segments of each log."""
    return feed_stage2(logs, Classifier(clusterer)).finish()


def decide_patterns(logs: list[list], clusterer: DecisionDirectedClusterer) -> dict[tuple[int, int, int], Decision]:
    """The clusterer's final decision on every pattern, keyed (log, stretch, pattern) index."""
    decided: dict[tuple[int, int, int], Decision] = {}
    feed_stage2(logs, Classifier(clusterer, decided)).finish()
    return decided
