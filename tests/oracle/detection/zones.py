"""Transition-zone state machine over the enabled window tests."""

from __future__ import annotations

import numpy as np
from fdi_audit.stage1.quantiles import chi2_isf, f_isf

from fdi_audit.config import DetectionConfig
from oracle.detection import tests
from oracle.detection.window import MovingWindow
from oracle import sequential


class ZoneDetector:
    """Tracks whether the estimate is in a transition zone or converged.

    ``update(window, theta, P, longer)`` evaluates the enabled tests on a full window;
    ``longer`` are the windows of the other parameter-test scales. After it:
    ``state`` is "transition" or "converged"; ``entered`` is True on the sample that starts a
    transition (the caller resets the covariance); ``converged`` is True on the sample the
    estimate converges; ``failed`` names the test that opened the zone; ``fit`` is the
    shortest window's ``WindowFit`` or None."""

    def __init__(self, config: DetectionConfig, dim: int):
        self.config = config
        self.dim = dim
        n = config.window
        alpha = config.parameter_alpha / len(config.parameter_scales)
        self.f_thresholds = [f_isf(alpha, dim, s * n - dim) for s in config.parameter_scales]
        self.energy_factor = chi2_isf(config.energy_alpha, n)
        self.state = "transition"
        self.entered = self.converged = False
        self.failed: str | None = None
        self.fit = None

    def parameter_ok(self, windows: list[MovingWindow], theta: np.ndarray, since_reset: int) -> bool:
        """The F test at every scale whose window is full (the shortest always is). Leaving
        a transition needs only the shortest (the longer ones still hold the old regime); a
        longer one counts once it holds only samples after the last covariance reset
        (``since_reset`` samples ago)."""
        if self.state == "transition":
            windows = windows[:1]
        for window, threshold in zip(windows, self.f_thresholds):
            if not window.full or (window is not windows[0] and window.size > since_reset):
                continue
            if window is windows[0]:
                fit = (self.fit.theta, self.fit.noise_var) if self.fit is not None else None
            else:
                fit = window.estimate()
            if fit is None or tests.parameter_statistic(theta, *fit, window.Rzp, window.Rzz) > threshold:
                return False
        return True

    def first_failure(self, windows: list[MovingWindow], theta: np.ndarray, P: np.ndarray,
                      since_reset: int) -> str | None:
        """Name of the first enabled test that fails, or None if all pass."""
        c = self.config
        fit = self.fit
        window = windows[0]
        eps = None
        for name in c.tests:
            if name in ("whiteness", "mean", "energy") and eps is None:
                eps = window.residuals()
            if name == "whiteness":
                ok = tests.whiteness(eps, c.lags, c.whiteness_z)
            elif name == "mean":
                ok = tests.zero_mean(eps, c.mean_z)
            elif name == "energy":
                if c.energy_threshold is not None:
                    ok = tests.energy(eps, c.energy_threshold)
                else:
                    ok = fit is not None and tests.energy(eps, fit.noise_var * self.energy_factor)
            elif name == "trace":
                threshold = c.trace_threshold
                if threshold is None:
                    threshold = sequential.trace(fit.inv_info) if fit is not None else -np.inf
                # it only gates the end of a zone (the paper: a residual test opens one)
                ok = self.state == "converged" or tests.trace(P, threshold)
            else:
                ok = self.parameter_ok(windows, theta, since_reset)
            if not ok:
                return name
        return None

    def restart(self) -> "ZoneDetector":
        """Back to a transition zone without a detection (the estimator re-identifies)."""
        self.state = "transition"
        self.converged = False
        return self

    def update(self, windows: list[MovingWindow], theta: np.ndarray, P: np.ndarray,
               since_reset: int) -> "ZoneDetector":
        """windows: one per parameter scale, the first of N samples (the residual window);
        since_reset: samples since the last covariance reset at a zone's start."""
        self.entered = self.converged = False
        if not windows[0].full:
            self.fit = None
            return self
        self.fit = windows[0].fit()
        failed = self.first_failure(windows, theta, P, since_reset)
        if self.state == "transition" and failed is None:
            self.state = "converged"
            self.converged = True
        elif self.state == "converged" and failed is not None:
            self.state = "transition"
            self.entered = True
            self.failed = failed
        return self
