"""Extended least squares (ELS) for ARMAX models, the paper's first remedy for coloured noise.

ARMAX: y(t) = a' y(t-1..t-na) + b' u(t-nk..) + e(t) + c1 e(t-1) + ... + c_nc e(t-nc), e white
(C(q) = 1 + c1 q^-1 + ...). ELS is RLS on the extended regressor [phi(t), e^(t-1)..e^(t-nc)]
whose e^ are the a-posteriori residuals y(t) - phi_ext(t)' theta_ext(t) (Ljung & Soderstrom
1983, sec. 3.7). White sensor noise v on y is the case C = A (A y = B u + A v), nc = na.

Clusters are ARX parameter vectors, so the tracker sees only the ARX part: ``theta`` =
theta_ext[:d], ``P`` its (d, d) block, and the window regression y_w = y - c' e^(t-1..t-nc)
on phi_w = z = phi: the coloured part of the noise removed, window least squares on it is
consistent once c has converged."""

from __future__ import annotations

import numpy as np

from oracle.estimation.kernels import rls_step
from oracle.estimation.regressor import push
from oracle.sequential import dot


class ELS:
    """ELS estimator for d = na + nb ARX parameters plus ``nc`` noise parameters
    (None = na). After ``update``: ``theta`` (d,), ``P`` (d, d), ``eps`` a-priori residual
    of the ARMAX model, ``phi_w`` = ``z`` = phi (d,), ``y_w``; ``theta_ext`` (d + nc,) =
    [a, b, c] and ``P_ext`` (d + nc, d + nc) the full state. With nc = 0 it is RLS."""

    def __init__(self, dim: int, p0: float = 1000.0, forgetting: float = 1.0, na: int = 2,
                 nc: int | None = None):
        self.dim = dim
        self.nc = na if nc is None else nc
        self.p0 = p0
        self.forgetting = forgetting
        self.theta_ext = np.zeros(dim + self.nc)
        self.P_ext = p0 * np.eye(dim + self.nc)
        self.residuals = np.zeros(self.nc)  # a-posteriori e^(t-1..t-nc), newest first
        self.eps = 0.0
        self.z = self.phi_w = np.zeros(dim)
        self.y_w = 0.0

    @property
    def theta(self) -> np.ndarray:
        return self.theta_ext[:self.dim]

    @property
    def P(self) -> np.ndarray:
        return self.P_ext[:self.dim, :self.dim]

    @property
    def c(self) -> np.ndarray:
        """Noise-model coefficients c1..c_nc, shape (nc,)."""
        return self.theta_ext[self.dim:]

    def update(self, phi: np.ndarray, y: float) -> "ELS":
        self.z = self.phi_w = np.asarray(phi, float)
        y = float(y)
        self.y_w = y - dot(self.c, self.residuals)
        phi_ext = np.concatenate([self.phi_w, self.residuals])
        self.theta_ext, self.P_ext, self.eps = rls_step(self.theta_ext, self.P_ext, phi_ext, y,
                                                        self.forgetting)
        self.residuals = push(self.residuals, y - dot(phi_ext, self.theta_ext))
        return self

    def refresh(self, cov, threshold, u, y, stuck=False) -> str:
        """Called when the estimate has converged; ELS changes nothing."""
        return "same"

    def reset_covariance(self) -> "ELS":
        """P_ext := p0 I (ARX and noise parameters wake up), theta_ext and residuals kept."""
        self.P_ext = self.p0 * np.eye(self.dim + self.nc)
        return self

