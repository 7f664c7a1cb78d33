"""The frozen numpy stage 1, kept only to check the product's (``fdi_audit.stage1``, its
per-sample loop in C) on small logs: estimator -> window tests -> zones, sample by sample,
in readable Python, every sum in the order of ``sequential`` (the C loop did the same
operations in the same order until issue 15's incremental windows). Not maintained beyond
what the comparisons need: a change of stage 1's method is made in the product and here."""

from __future__ import annotations

from collections import deque

import numpy as np

from fdi_audit.config import Config
from fdi_audit.stage1 import Pattern, Stretch, Trace, check_samples, excitation_monitor
from fdi_audit.stage1.unexcited import mark_unexcited
from fdi_audit.stage1.run import unexcited_reach
from oracle.detection import MovingWindow, ZoneDetector
from oracle.detection.tests import parameter_statistic
from oracle.estimation import make_estimator
from oracle.estimation.regressor import push
from oracle.sequential import dot


def record(trace: Trace, k: int, theta, window: MovingWindow, detector: ZoneDetector) -> None:
    """Append sample k's row to ``trace``, as the C loop records it."""
    eps = window.residuals()
    fit = detector.fit
    trace.k.append(k)
    trace.theta.append(theta.copy())
    trace.energy.append(dot(eps, eps) if window.full else np.nan)
    # nan when not full: after a refresh cleared the windows at an event, too (the C loop's rule)
    trace.statistic.append(np.nan if fit is None or not window.full else
                           parameter_statistic(theta, fit.theta, fit.noise_var, window.Rzp, window.Rzz))
    trace.converged.append(detector.state == "converged")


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
            self.detector.update(self.windows, est.theta, est.P, self.k - self.reset_at)
            self.step_zones()
            if self.trace is not None and self.k % self.trace.every == 0:
                record(self.trace, self.k, est.theta, self.windows[0], self.detector)
        self.y_hist = push(self.y_hist, y)
        self.k += 1
        return self

    def step_zones(self) -> None:
        det, k, n = self.detector, self.k, self.config.detection.window
        current = self.stretches[-1]
        if det.entered:
            self.estimator.reset_covariance()
            if hasattr(self.estimator, "new_zone"):
                self.estimator.new_zone()
            self.reset_at = k
            self.commit_consistent(current)
            end = current.patterns[-1].end if current.patterns else current.start
            if current.patterns:
                current.end = end
                self.begin(Stretch("transition", end, end, k, det.failed))
            else:  # nothing committed: the stretch was a continuation of the transition
                self.stretches.pop()
        elif det.converged or self.stuck(k):
            if self.refresh(k, not det.converged) == "same" and det.converged:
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

    def refresh(self, k: int, stuck: bool) -> str:
        """Offer the estimator its converged (or stuck) estimate and the raw record since the
        last reset. If its working regression changed, the zone goes on until the windows
        hold a full N samples of it."""
        det = self.detector
        threshold = det.f_thresholds[0] * self.config.model.dim
        raw = self.raw.ordered(self.raw.phi)[-(k + 1 - self.reset_at):]
        change = self.estimator.refresh(det.fit.cov, threshold, raw[:, 1], raw[:, 0], stuck)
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



def traced_stage1(u: np.ndarray, y: np.ndarray, config: Config, trace_every: int = 0):
    """(stretches, trace or None) of the oracle, as ``fdi_audit.stage1.traced_stage1``."""
    check_samples(len(y), config)
    tracker = ZoneTracker(config, trace_every).feed(u, y)
    stretches = mark_unexcited(tracker.finish(), excitation_monitor(config).feed(u).spans(), unexcited_reach(config))
    return stretches, tracker.trace


def run_stage1(u: np.ndarray, y: np.ndarray, config: Config) -> list[Stretch]:
    return traced_stage1(u, y, config)[0]
