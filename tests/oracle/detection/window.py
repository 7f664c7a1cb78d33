"""Moving window over the last N samples: residuals and the regression sums."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oracle.sequential import dot, gram, inverse, matmul, matvec, solve, vecmat


@dataclass(frozen=True)
class WindowFit:
    """Instrumental-variable fit of one window (least squares when z = phi).

    theta: (d,) estimate (Z'Phi)^-1 Z'Y. noise_var: residual variance of that fit.
    cov: (d, d) its covariance noise_var (Z'Phi)^-1 Z'Z (Phi'Z)^-1 (= noise_var (Phi'Phi)^-1
    for least squares). inv_info: (d, d) (Z'Phi)^-1, the scale of P after N samples."""

    theta: np.ndarray
    noise_var: float
    cov: np.ndarray
    inv_info: np.ndarray


class MovingWindow:
    """Ring buffer of the last ``size`` samples (regressor phi, instrument z, y, a-priori
    residual eps) with running sums. After ``update``: ``R`` = sum phi phi', ``r`` = sum
    phi y, ``yy`` = sum y^2, ``Rzp`` = sum z phi', ``rz`` = sum z y, ``Rzz`` = sum z z';
    ``full`` once ``size`` samples are in. The sums are recomputed exactly every ``size``
    samples so rounding does not accumulate over long logs. All sums in the order of
    ``fdi_audit.sequential`` (the compiled stage 1 repeats them bit for bit)."""

    def __init__(self, size: int, dim: int):
        self.size = size
        self.dim = dim
        self.phi = np.zeros((size, dim))
        self.z = np.zeros((size, dim))
        self.y = np.zeros(size)
        self.eps = np.zeros(size)
        self.count = 0
        self.R = np.zeros((dim, dim))
        self.r = np.zeros(dim)
        self.Rzp = np.zeros((dim, dim))
        self.rz = np.zeros(dim)
        self.Rzz = np.zeros((dim, dim))
        self.yy = 0.0

    @property
    def full(self) -> bool:
        return self.count >= self.size

    def add(self, phi: np.ndarray, z: np.ndarray, y: float, sign: float) -> None:
        self.R += sign * np.outer(phi, phi)
        self.r += sign * phi * y
        self.yy += sign * y * y
        self.Rzp += sign * np.outer(z, phi)
        self.rz += sign * z * y
        self.Rzz += sign * np.outer(z, z)

    def update(self, phi: np.ndarray, y: float, eps: float, z: np.ndarray | None = None) -> "MovingWindow":
        """Add one sample; z defaults to phi (least squares)."""
        z = phi if z is None else z
        i = self.count % self.size
        if self.full:
            self.add(self.phi[i], self.z[i], self.y[i], -1.0)
        self.phi[i] = phi
        self.z[i] = z
        self.y[i] = y
        self.eps[i] = eps
        self.add(phi, z, y, 1.0)
        self.count += 1
        if i == self.size - 1:
            self.recompute()
        return self

    def clear(self) -> "MovingWindow":
        """Forget every sample (the working regression changed)."""
        self.count = 0
        self.recompute()
        return self

    def recompute(self) -> None:
        if not self.full:
            self.phi[:] = self.z[:] = self.y[:] = self.eps[:] = 0.0
        self.R = gram(self.phi, self.phi)
        self.r = gram(self.phi, self.y)
        self.yy = dot(self.y, self.y)
        self.Rzp = gram(self.z, self.phi)
        self.rz = gram(self.z, self.y)
        self.Rzz = gram(self.z, self.z)

    def ordered(self, buffer: np.ndarray) -> np.ndarray:
        """A buffer's rows in time order, oldest first (fewer than ``size`` until full)."""
        i = self.count % self.size
        return np.concatenate([buffer[i:], buffer[:i]]) if self.full else buffer[:self.count]

    def residuals(self) -> np.ndarray:
        """A-priori residuals in time order, shape (size,)."""
        return self.ordered(self.eps)

    def fit(self) -> WindowFit | None:
        """The window's IV (or LS) fit, or None if the window is not full or its
        regressors are not persistently exciting (singular Z'Phi)."""
        if not self.full:
            return None
        try:
            A = inverse(self.Rzp)
        except np.linalg.LinAlgError:
            return None
        theta = matvec(A, self.rz)
        if not np.all(np.isfinite(theta)):
            return None
        noise_var = self.noise_var(theta)
        cov = noise_var * matmul(matmul(A, self.Rzz), A.T)
        return WindowFit(theta, noise_var, (cov + cov.T) / 2, A)

    def estimate(self) -> tuple[np.ndarray, float] | None:
        """(theta (d,), noise variance) of the window's IV (or LS) fit by one solve, without
        the inverse and covariance of ``fit``; None as for ``fit``."""
        if not self.full:
            return None
        try:
            theta = solve(self.Rzp, self.rz)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(theta)):
            return None
        return theta, self.noise_var(theta)

    def noise_var(self, theta: np.ndarray) -> float:
        """Residual variance of the window's samples under theta (d,)."""
        rss = max(self.yy - dot(2 * theta, self.r) + dot(vecmat(theta, self.R), theta), 0.0)
        return rss / (self.size - self.dim)
