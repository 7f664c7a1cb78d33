"""Recursive least squares with covariance resetting and optional forgetting."""

from __future__ import annotations

import numpy as np

from oracle.estimation.kernels import rls_step


class RLS:
    """RLS estimator (paper eq. 18-19).

    dim: number of parameters d. p0: P := p0 I at start and at every reset.
    forgetting: lambda in (0, 1]; 1 = no forgetting (the paper's choice). ``z`` is the
    instrument of the last update, which for least squares is phi itself."""

    def __init__(self, dim: int, p0: float = 1000.0, forgetting: float = 1.0,
                 theta0: np.ndarray | None = None, na: int = 0, nk: int = 0, record: int = 0):
        self.dim = dim
        self.p0 = p0
        self.forgetting = forgetting
        self.theta = np.zeros(dim) if theta0 is None else np.array(theta0, dtype=float)
        self.P = p0 * np.eye(dim)
        self.eps = 0.0
        self.z = self.phi_w = np.zeros(dim)
        self.y_w = 0.0

    def update(self, phi: np.ndarray, y: float) -> "RLS":
        self.z = self.phi_w = np.asarray(phi, float)
        self.y_w = float(y)
        self.theta, self.P, self.eps = rls_step(self.theta, self.P, self.z, self.y_w,
                                                self.forgetting)
        return self

    def refresh(self, cov, threshold, u, y, stuck=False) -> str:
        """Called when the estimate has converged; least squares changes nothing."""
        return "same"

    def reset_covariance(self) -> "RLS":
        """Covariance resetting: P := p0 I, theta kept, so the estimator 'wakes up'."""
        self.P = self.p0 * np.eye(self.dim)
        return self
