"""The three stages wired together: samples in, segments and clusters out. No I/O.

Stage 1 (``ZoneTracker``) is per log and streaming: estimator -> window tests -> zones, and
it cuts each converged stretch into disjoint tiles of N samples whose window estimates are
the patterns (decorrelated, so cluster statistics learn the real spread). Beside it an
``ExcitationMonitor`` checks the input window by window (fed the same blocks);
``finish_stage1`` marks its unexcited spans in the stretches (``fdi_audit.unexcited``), so
they are never classified. Stage 2 (``classify``, i.e. ``stage2.Classifier`` fed whole
stretches) runs the decision-directed clusterer over the patterns of one or more logs in
order and turns stretches into segments; ``settling`` hands stage 1's stretches over as
they settle, so stage 2 can run beside a streaming stage 1."""

from __future__ import annotations

import os
import warnings
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from fdi_audit.clustering import Decision, DecisionDirectedClusterer
from fdi_audit.config import Config
from fdi_audit.detection import MovingWindow, ZoneDetector
from fdi_audit.detection.excitation import ExcitationMonitor
from fdi_audit.detection.tests import parameter_statistic
from fdi_audit.estimation import make_estimator
from fdi_audit.estimation.regressor import push
from fdi_audit.sequential import dot
from fdi_audit.errors import LogDataError
from fdi_audit.stage2 import Classifier, Segment
from fdi_audit.unexcited import mark_unexcited


@dataclass(slots=True)  # a 10 M-sample log has ~100 000
class Pattern:
    """Window estimate of tile [start, end) (sample indices): theta (d,), cov (d, d)."""

    start: int
    end: int
    theta: np.ndarray
    cov: np.ndarray


@dataclass
class Stretch:
    """A run of samples [start, end) in one zone state ("transition" | "converged", and
    "unexcited" after ``finish_stage1``). A transition carries the sample
    its test fired at (``detected_at``, None for start-up) and the test's name; a converged
    stretch carries its committed patterns."""

    kind: str
    start: int
    end: int
    detected_at: int | None = None
    test: str | None = None
    patterns: list[Pattern] = field(default_factory=list)


@dataclass
class Trace:
    """Per-sample history for plots, kept every ``every`` samples: ``k`` sample index,
    ``theta`` (m, d) running estimate, ``energy`` window sum of squared a-priori residuals
    (nan while the window is not full),
    ``statistic`` F of the parameter test on the N window (nan when not full), ``converged``
    (bool). Lists while recording; ``arrays()`` gives numpy arrays."""

    every: int
    k: list = field(default_factory=list)
    theta: list = field(default_factory=list)
    energy: list = field(default_factory=list)
    statistic: list = field(default_factory=list)
    converged: list = field(default_factory=list)

    def record(self, k: int, theta, window: MovingWindow, detector: ZoneDetector) -> None:
        eps = window.residuals()
        fit = detector.fit
        self.k.append(k)
        self.theta.append(theta.copy())
        self.energy.append(dot(eps, eps) if window.full else np.nan)
        self.statistic.append(np.nan if fit is None else
                              parameter_statistic(theta, fit.theta, fit.noise_var, window.Rzp, window.Rzz))
        self.converged.append(detector.state == "converged")

    def extend(self, k: np.ndarray, values: np.ndarray) -> None:
        """Rows the compiled loop recorded: k (m,), values (m, d + 3) = theta, energy,
        statistic, converged (0.0 or 1.0)."""
        d = values.shape[1] - 3
        self.k.extend(k.tolist())
        self.theta.extend(values[:, :d].copy())
        self.energy.extend(values[:, d].tolist())
        self.statistic.extend(values[:, d + 1].tolist())
        self.converged.extend((values[:, d + 2] == 1.0).tolist())

    def append(self, other: "Trace", offset: int) -> None:
        """Append ``other``'s rows, its sample indices shifted by ``offset`` (a later piece)."""
        self.k.extend(k + offset for k in other.k)
        for name in ("theta", "energy", "statistic", "converged"):
            getattr(self, name).extend(getattr(other, name))

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: np.asarray(getattr(self, name))
                for name in ("k", "theta", "energy", "statistic", "converged")}


class ZoneTracker:
    """Stage 1, streaming. ``feed(u, y)`` takes blocks (shape (m,) each); ``finish()``
    returns the stretches, contiguous over [0, samples). With ``trace_every`` > 0 the
    per-sample history is kept in ``trace`` (memory grows with log length / trace_every)."""

    def __init__(self, config: Config, trace_every: int = 0):
        self.config = config
        self.trace = Trace(trace_every) if trace_every > 0 else None
        m = config.model
        self.first = max(m.na, m.nk + m.nb - 1)
        e = config.estimator
        self.estimator = make_estimator(e.name, m.dim, p0=e.p0, forgetting=e.forgetting,
                                        process_noise=e.process_noise, na=m.na, nk=m.nk, nc=e.nc,
                                        record=config.detection.window)
        d = config.detection
        self.windows = [MovingWindow(s * d.window, m.dim) for s in d.parameter_scales]
        self.raw = MovingWindow(4 * d.window, 2)  # raw (y(k), u(k)) of the last 4 N samples
        self.reset_at = 0  # sample of the last covariance reset
        self.detector = ZoneDetector(config.detection, m.dim)
        self.u_hist = np.zeros(m.nk + m.nb)
        self.y_hist = np.zeros(max(m.na, 1))
        self.k = 0
        self.stretches: list[Stretch] = [Stretch("transition", 0, 0)]
        self.uncommitted: deque[tuple[int, Pattern]] = deque()  # (commit sample, pattern)
        # sum of the current stretch's committed thetas, left to right (its mean is the
        # reference of ``commit_consistent``): a ``settling.Settler`` may hand the patterns
        # themselves to stage 2 before the stretch ends
        self.theta_sum, self.committed = np.zeros(m.dim), 0

    def regressor(self) -> np.ndarray:
        m = self.config.model
        return np.concatenate([self.y_hist[:m.na], self.u_hist[m.nk:m.nk + m.nb]])

    def feed(self, u: np.ndarray, y: np.ndarray) -> "ZoneTracker":
        for uk, yk in zip(np.asarray(u, float), np.asarray(y, float)):
            self.update(uk, yk)
        return self

    def update(self, u: float, y: float) -> "ZoneTracker":
        """Process sample k = self.k with input u(k) and output y(k)."""
        self.u_hist = push(self.u_hist, u)
        self.raw.update(np.array([y, u]), 0.0, 0.0)
        if self.k >= self.first:
            phi = self.regressor()
            est = self.estimator.update(phi, y)
            for window in self.windows:
                window.update(est.phi_w, est.y_w, est.eps, est.z)
            self.detector.update(self.windows, est.theta, est.P)
            self.step_zones()
            if self.trace is not None and self.k % self.trace.every == 0:
                self.trace.record(self.k, est.theta, self.windows[0], self.detector)
        self.y_hist = push(self.y_hist, y)
        self.k += 1
        return self

    def step_zones(self) -> None:
        det, k, n = self.detector, self.k, self.config.detection.window
        current = self.stretches[-1]
        if det.entered:
            self.estimator.reset_covariance()
            self.reset_at = k
            self.commit_consistent(current)
            end = current.patterns[-1].end if current.patterns else current.start
            if current.patterns:
                current.end = end
                self.begin(Stretch("transition", end, end, k, det.failed))
            else:  # nothing committed: the stretch was a continuation of the transition
                self.stretches.pop()
        elif det.converged or self.stuck(k):
            if self.refresh(k) == "same" and det.converged:
                current.end = k + 1
                self.begin(Stretch("converged", k + 1, k + 1))
        elif det.state == "converged" and (k + 1 - current.start) % n == 0 and det.fit is not None:
            pattern = Pattern(k + 1 - n, k + 1, det.fit.theta.copy(), det.fit.cov)
            self.uncommitted.append((k + 1 + self.config.detection.lag, pattern))
        self.commit(k + 1)

    def begin(self, stretch: Stretch) -> None:
        self.stretches.append(stretch)
        self.theta_sum, self.committed = np.zeros(self.config.model.dim), 0

    def keep(self, stretch: Stretch, pattern: Pattern) -> None:
        """Commit ``pattern`` to the current ``stretch``."""
        stretch.patterns.append(pattern)
        self.theta_sum, self.committed = self.theta_sum + pattern.theta, self.committed + 1

    def stuck(self, k: int) -> bool:
        """A zone that has not converged for another 4 N samples since the last reset: the
        estimator may refine on the longer record (e.g. a biased start-up that never fits)."""
        det, n = self.detector, self.config.detection.window
        return (det.state == "transition" and det.fit is not None and k + 1 > self.reset_at + n
                and (k + 1 - self.reset_at) % (4 * n) == 0)

    def refresh(self, k: int) -> str:
        """Offer the estimator its converged (or stuck) estimate and the raw record since the
        last reset. If its working regression changed, the zone goes on until the windows
        hold a full N samples of it."""
        det = self.detector
        threshold = det.f_thresholds[0] * self.config.model.dim
        raw = self.raw.ordered(self.raw.phi)[-(k + 1 - self.reset_at):]
        change = self.estimator.refresh(det.fit.cov, threshold, raw[:, 1], raw[:, 0])
        if change == "changed":
            self.estimator.reset_covariance()
            for window in self.windows:
                window.clear()
            det.restart()
        return change

    def commit_consistent(self, stretch: Stretch) -> None:
        """On a detection: commit the waiting tiles that end before the estimated change
        point (and a window before the detection) and still agree with the stretch's committed patterns (F test at the
        parameter test's level); drop the rest, they may straddle the change."""
        threshold = self.detector.f_thresholds[0] * self.config.model.dim
        if stretch.patterns and self.detector.fit is not None:
            # np.mean of the committed thetas, bit for bit (numpy sums axis 0 row by row)
            reference = self.theta_sum / self.committed
            # the window that fired may straddle the change, which biases the estimate late
            change = min(self.change_point(reference, self.detector.fit.theta),
                         self.k + 1 - self.config.detection.window)
            for _, p in self.uncommitted:
                diff = p.theta - reference
                if p.end > change or diff @ np.linalg.solve(p.cov, diff) > threshold:
                    break
                self.keep(stretch, p)
        self.uncommitted.clear()

    def change_point(self, before: np.ndarray, after: np.ndarray) -> int:
        """Most likely sample at which the model ``before`` (d,) gave way to ``after`` (d,),
        within the longest window: argmax over tau of sum_{t >= tau} (e_before^2 - e_after^2)."""
        window = self.windows[-1]
        phi, y = window.ordered(window.phi), window.ordered(window.y)
        gain = (y - phi @ before) ** 2 - (y - phi @ after) ** 2
        tail = np.cumsum(gain[::-1])[::-1]
        return self.k + 1 - len(y) + int(np.argmax(tail))

    def commit(self, now: int) -> None:
        while self.uncommitted and self.uncommitted[0][0] <= now:
            self.keep(self.stretches[-1], self.uncommitted.popleft()[1])

    def finish(self) -> list[Stretch]:
        """Commit what is left and close the last stretch at the last sample."""
        self.commit(np.iinfo(np.int64).max)
        last = self.stretches[-1]
        if last.kind == "converged" and not last.patterns:
            self.stretches.pop()
        self.stretches[-1].end = self.k
        return self.stretches


#: at most this many trace points per log unless ``every`` is given
MAX_POINTS = 50_000


def default_every(samples: int) -> int:
    """The trace interval [samples] that keeps a log of ``samples`` under MAX_POINTS points."""
    return max(1, -(-samples // MAX_POINTS))


KERNELS = ("auto", "compiled", "reference")


def make_tracker(config: Config, trace_every: int = 0, kernel: str | None = None) -> ZoneTracker:
    """The stage-1 tracker for ``config``. ``kernel``: "reference" (the readable Python
    ``ZoneTracker``), "compiled" (the C extension ``kernel._stage1``; raises if it does not
    cover the configuration or was not built) or "auto" (compiled when the extension imports
    and covers the estimator). None reads the environment variable
    FDI_AUDIT_KERNEL (default "auto")."""
    kernel = kernel or os.environ.get("FDI_AUDIT_KERNEL", "auto")
    if kernel not in KERNELS:
        raise ValueError(f"unknown stage-1 kernel {kernel!r}; choose from {', '.join(KERNELS)}")
    if kernel == "reference":
        return ZoneTracker(config, trace_every)
    from fdi_audit import kernel as compiled

    if kernel == "compiled" or (compiled.covers(config) and compiled.available()):
        return compiled.compiled_tracker(config, trace_every)
    if compiled.covers(config):
        warnings.warn("the compiled stage 1 (fdi_audit.kernel._stage1) is not built here or is older than "
                      "its sources, so stage 1 runs in the reference tracker, hundreds of times slower: "
                      "reinstall (pip install . or pip install -e .)", RuntimeWarning, stacklevel=2)
    return ZoneTracker(config, trace_every)


def min_samples(config: Config) -> int:
    """The fewest samples the detector works on: two windows and the regressor's lags."""
    return 2 * config.detection.window + max(config.model.na, config.model.nk + config.model.nb)


def check_samples(n: int, config: Config) -> None:
    """Raise unless ``n`` samples are enough for the detector (``min_samples``)."""
    need = min_samples(config)
    if n < need:
        raise LogDataError(
            f"the log has {n} samples but the detector needs at least {need} "
            f"(two windows of N = {config.detection.window}); record longer or pass a smaller --window")


def excitation_monitor(config: Config) -> ExcitationMonitor:
    """The input's excitation check for ``config``: order na + nb, the detector's window."""
    return ExcitationMonitor(config.model.dim, config.detection.window)


def finish_stage1(tracker, monitor: ExcitationMonitor, config: Config) -> list[Stretch]:
    """Close the tracker's stretches and mark the monitor's unexcited spans in them. Stage 1
    of one gap-free piece, streaming: feed both the same blocks (``tracker.feed(u, y)``,
    ``monitor.feed(u)``), then call this."""
    return mark_unexcited(tracker.finish(), monitor.spans(), unexcited_reach(config))


def unexcited_reach(config: Config) -> int:
    """The longest detector window [samples]: how far back a test looks (``mark_unexcited``)."""
    return max(config.detection.parameter_scales) * config.detection.window


def run_stage1(u: np.ndarray, y: np.ndarray, config: Config, kernel: str | None = None) -> list[Stretch]:
    """Stage 1 over whole arrays u, y (shape (n,)), unexcited input marked. Refuses logs
    shorter than two windows. ``kernel``: see ``make_tracker`` (compiled by default when
    available)."""
    check_samples(len(y), config)
    return finish_stage1(make_tracker(config, 0, kernel).feed(u, y), excitation_monitor(config).feed(u), config)


def traced_stage1(u: np.ndarray, y: np.ndarray, config: Config,
                  trace_every: int) -> tuple[list[Stretch], Trace | None]:
    """Stage 1 that also keeps the per-sample ``Trace`` every ``trace_every`` samples
    (0 = none): (stretches, trace or None)."""
    check_samples(len(y), config)
    tracker = make_tracker(config, trace_every).feed(u, y)
    return finish_stage1(tracker, excitation_monitor(config).feed(u), config), tracker.trace


def classify(logs: list[list[Stretch]], clusterer: DecisionDirectedClusterer) -> list[list[Segment]]:
    """Stage 2: cluster the patterns of each log's stretches, in order; return segments."""
    return feed_stage2(logs, Classifier(clusterer)).finish()


def decide_patterns(logs: list[list[Stretch]],
                    clusterer: DecisionDirectedClusterer) -> dict[tuple[int, int, int], Decision]:
    """The clusterer's final decision on every pattern, keyed (log, stretch, pattern) index."""
    decided: dict[tuple[int, int, int], Decision] = {}
    feed_stage2(logs, Classifier(clusterer, decided)).finish()
    return decided


def feed_stage2(logs: list[list[Stretch]], classifier: Classifier) -> Classifier:
    """Feed whole stretches of each log, in order, to ``classifier``; returns it."""
    for stretches in logs:
        classifier.begin_log()
        for stretch in stretches:
            classifier.patterns(stretch.patterns)
            classifier.stretch(stretch)
        classifier.end_log()
    return classifier

