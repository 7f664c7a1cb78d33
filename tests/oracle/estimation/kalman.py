"""Kalman-filter parameter tracker (filterpy) with random-walk parameters.

State theta(t) = theta(t-1) + w, w ~ N(0, q I); measurement y(t) = phi(t)' theta(t) + e,
e ~ N(0, 1) (P is the covariance scaled by the noise variance, as in RLS). With q = 0 it
is RLS exactly; q > 0 lets it follow slow drift instead of resetting."""

from __future__ import annotations

import numpy as np


class KalmanTracker:
    """filterpy KalmanFilter on the ARX parameters. After ``update``: ``theta`` (d,),
    ``P`` (d, d), ``eps`` a-priori residual, ``phi_w``/``y_w``/``z`` the regression (phi, y,
    phi). ``process_noise``: q, the random-walk variance per sample relative to the noise."""

    def __init__(self, dim: int, p0: float = 1000.0, forgetting: float = 1.0,
                 process_noise: float = 0.0):
        from filterpy.kalman import KalmanFilter  # filterpy imports scipy.stats: only when used

        self.dim = dim
        self.p0 = p0
        self.kf = KalmanFilter(dim_x=dim, dim_z=1)
        self.kf.x = np.zeros((dim, 1))
        self.kf.P = p0 * np.eye(dim)
        self.kf.F = np.eye(dim)
        self.kf.Q = process_noise * np.eye(dim)
        self.kf.R = np.eye(1)
        self.eps = 0.0
        self.y_w = 0.0
        self.z = self.phi_w = np.zeros(dim)

    @property
    def theta(self) -> np.ndarray:
        return self.kf.x[:, 0]

    @property
    def P(self) -> np.ndarray:
        return self.kf.P

    def update(self, phi: np.ndarray, y: float) -> "KalmanTracker":
        self.z = self.phi_w = np.asarray(phi, float)
        self.y_w = float(y)
        self.kf.predict()
        self.kf.update(np.array([[self.y_w]]), H=self.phi_w.reshape(1, -1))
        self.eps = float(self.kf.y[0, 0])
        return self

    def refresh(self, cov, threshold, u, y, stuck=False) -> str:
        return "same"

    def reset_covariance(self) -> "KalmanTracker":
        self.kf.P = self.p0 * np.eye(self.dim)
        return self
