"""Recursive instrumental variables with auxiliary-model instruments.

Sensor noise on y makes the ARX equation error coloured, and least squares is then biased
(the regressor y(t-1) contains the noise that is also in e(t)). The instruments here are
the noise-free output of an auxiliary model driven by u alone, x(t) = a' x(t-1..t-na) +
b' u(t-nk..), so z(t) = [x(t-1)..x(t-na), u(t-nk)..] is uncorrelated with the noise and the
estimate is consistent. The auxiliary model is the last converged estimate (``refresh``);
until there is one, z = phi (plain RLS)."""

from __future__ import annotations

import numpy as np

from fdi_audit.estimation.kernels import is_stable, iv_step


class RecursiveIV:
    """Recursive IV estimator. dim = na + nb; ``na`` output lags lead phi. After ``update``:
    ``theta`` (d,), ``P`` (d, d), ``eps`` a-priori residual, ``z`` (d,) the instrument used."""

    def __init__(self, dim: int, p0: float = 1000.0, forgetting: float = 1.0, na: int = 2):
        self.dim = dim
        self.na = na
        self.p0 = p0
        self.forgetting = forgetting
        self.theta = np.zeros(dim)
        self.P = p0 * np.eye(dim)
        self.eps = 0.0
        self.z = np.zeros(dim)
        self.auxiliary: np.ndarray | None = None
        self.x_hist = np.zeros(na)  # x(t-1), ..., x(t-na)

    def instrument(self, phi: np.ndarray) -> np.ndarray:
        if self.auxiliary is None:
            return phi
        return np.concatenate([self.x_hist, phi[self.na:]])

    def update(self, phi: np.ndarray, y: float) -> "RecursiveIV":
        phi = np.asarray(phi, float)
        self.z = self.instrument(phi)
        self.theta, self.P, self.eps = iv_step(self.theta, self.P, phi, self.z, float(y),
                                               self.forgetting)
        if self.auxiliary is not None and self.na:
            x = self.auxiliary[:self.na] @ self.x_hist + self.auxiliary[self.na:] @ phi[self.na:]
            self.x_hist = np.concatenate([[x], self.x_hist[:-1]])
        return self

    def refresh(self) -> "RecursiveIV":
        """Adopt the current estimate as the auxiliary model if it is stable. The first time,
        the simulation starts from the measured outputs in phi's history."""
        if is_stable(self.theta[:self.na]):
            if self.auxiliary is None:
                self.x_hist = self.z[:self.na].copy()
            self.auxiliary = self.theta.copy()
        return self

    def reset_covariance(self) -> "RecursiveIV":
        self.P = self.p0 * np.eye(self.dim)
        return self
