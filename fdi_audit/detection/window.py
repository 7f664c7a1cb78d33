"""Moving window over the last N samples: residuals and the regression sums."""

from __future__ import annotations

import numpy as np


class MovingWindow:
    """Ring buffer of the last ``size`` (phi, y, eps) triples with running regression sums.

    After ``update``: ``R`` = sum phi phi' (d, d), ``r`` = sum phi y (d,), ``yy`` = sum y^2,
    ``full`` once ``size`` samples are in. The sums are recomputed exactly every ``size``
    samples so rounding does not accumulate over long logs."""

    def __init__(self, size: int, dim: int):
        self.size = size
        self.dim = dim
        self.phi = np.zeros((size, dim))
        self.y = np.zeros(size)
        self.eps = np.zeros(size)
        self.count = 0
        self.R = np.zeros((dim, dim))
        self.r = np.zeros(dim)
        self.yy = 0.0

    @property
    def full(self) -> bool:
        return self.count >= self.size

    def update(self, phi: np.ndarray, y: float, eps: float) -> "MovingWindow":
        i = self.count % self.size
        if self.full:
            old_phi, old_y = self.phi[i], self.y[i]
            self.R -= np.outer(old_phi, old_phi)
            self.r -= old_phi * old_y
            self.yy -= old_y * old_y
        self.phi[i] = phi
        self.y[i] = y
        self.eps[i] = eps
        self.R += np.outer(phi, phi)
        self.r += phi * y
        self.yy += y * y
        self.count += 1
        if i == self.size - 1:
            self.R = self.phi.T @ self.phi
            self.r = self.phi.T @ self.y
            self.yy = float(self.y @ self.y)
        return self

    def residuals(self) -> np.ndarray:
        """A-priori residuals in time order, shape (size,)."""
        i = self.count % self.size
        return np.concatenate([self.eps[i:], self.eps[:i]]) if self.full else self.eps[:self.count]

    def fit(self) -> tuple[np.ndarray, float, np.ndarray] | None:
        """Least squares on the window: (theta_w (d,), residual variance, (Phi'Phi)^-1 (d, d)),
        or None if the window is not full or its regressors are not persistently exciting."""
        if not self.full:
            return None
        try:
            R_inv = np.linalg.inv(self.R)
        except np.linalg.LinAlgError:
            return None
        theta = R_inv @ self.r
        rss = max(self.yy - self.r @ theta, 0.0)
        if not np.all(np.isfinite(theta)) or np.linalg.cond(self.R) > 1e12:
            return None
        return theta, rss / (self.size - self.dim), R_inv
