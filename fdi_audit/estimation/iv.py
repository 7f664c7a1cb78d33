"""Recursive instrumental variables with auxiliary-model instruments, optionally prefiltered.

Sensor noise on y makes the ARX equation error coloured, and least squares is then biased
(the regressor y(t-1) contains the noise that is also in e(t)). The instruments here are
the noise-free output of an auxiliary model driven by u alone, x(t) = a' x(t-1..t-na) +
b' u(t-nk..), so z(t) = [x(t-1)..x(t-na), u(t-nk)..] is uncorrelated with the noise and the
estimate is consistent (``iv``). ``sriv`` (Young's simplified refined IV) also filters y, u
and x through 1/A(q) of the auxiliary model: for sensor noise the equation error
A(q) v(t) then becomes the white v(t), so the window tests and covariances are calibrated.

The auxiliary model is the converged estimate, renewed at every convergence (``refresh``)
and iterated until it no longer moves significantly; until there is one, the estimator is
plain RLS (z = phi)."""

from __future__ import annotations

import numpy as np

from fdi_audit.estimation.kernels import is_stable, iv_step
from fdi_audit.estimation.refine import refine_iv


def push(history: np.ndarray, value: float) -> np.ndarray:
    """Shift ``history`` (newest first) by one and put ``value`` in front."""
    return np.concatenate([[value], history[:-1]]) if len(history) else history


class RecursiveIV:
    """Recursive IV estimator for phi = [y(t-1)..y(t-na), u(t-nk)..u(t-nk-nb+1)].

    After ``update``: ``theta`` (d,), ``P`` (d, d), ``eps`` a-priori residual, and the
    regression actually solved: ``phi_w`` (d,), ``y_w``, instrument ``z`` (d,)."""

    prefilter = False

    def __init__(self, dim: int, p0: float = 1000.0, forgetting: float = 1.0, na: int = 2):
        self.dim = dim
        self.na = na
        self.nb = dim - na
        self.p0 = p0
        self.forgetting = forgetting
        self.theta = np.zeros(dim)
        self.P = p0 * np.eye(dim)
        self.eps = 0.0
        self.z = self.phi_w = np.zeros(dim)
        self.y_w = 0.0
        self.auxiliary: np.ndarray | None = None
        self.x_hist = np.zeros(na)  # auxiliary-model output x(t-1..t-na)
        self.xf_hist = np.zeros(na)  # the same, filtered
        self.yf_hist = np.zeros(na)  # filtered y(t-1..t-na)
        self.uf_hist = np.zeros(max(na, self.nb))  # filtered u(t-nk), u(t-nk-1), ...

    def filtered(self, value: float, history: np.ndarray) -> float:
        """value / A(q) one step on: value + a' history (newest first)."""
        return value + self.auxiliary[:self.na] @ history[:self.na] if self.prefilter else value

    def update(self, phi: np.ndarray, y: float) -> "RecursiveIV":
        phi = np.asarray(phi, float)
        na = self.na
        if self.auxiliary is None:
            self.phi_w, self.y_w, self.z = phi, float(y), phi
        else:
            self.uf_hist = push(self.uf_hist, self.filtered(phi[na], self.uf_hist))
            u_part = self.uf_hist[:self.nb]
            self.phi_w = np.concatenate([self.yf_hist, u_part]) if self.prefilter else phi
            self.z = np.concatenate([self.xf_hist, u_part if self.prefilter else phi[na:]])
            self.y_w = self.filtered(float(y), self.yf_hist)
            x = self.auxiliary[:na] @ self.x_hist + self.auxiliary[na:] @ phi[na:]
            self.xf_hist = push(self.xf_hist, self.filtered(x, self.xf_hist))
            self.x_hist = push(self.x_hist, x)
            self.yf_hist = push(self.yf_hist, self.y_w)
        self.theta, self.P, self.eps = iv_step(self.theta, self.P, self.phi_w, self.z,
                                               self.y_w, self.forgetting)
        return self

    def refresh(self, cov: np.ndarray, threshold: float) -> str:
        """Called at convergence with the converged window estimate's covariance cov (d, d).

        Returns "bootstrap" when there is no auxiliary model yet (the caller passes recent
        raw data to ``bootstrap``). Otherwise adopts the estimate as the auxiliary model (if
        stable) and returns "restart" when it moved by more than ``threshold`` (squared
        Mahalanobis distance), so the prefilter changed and the caller restarts the
        windows, else "same"."""
        if self.auxiliary is None:
            return "bootstrap"
        if not is_stable(self.theta[:self.na]):
            return "same"
        diff = self.theta - self.auxiliary
        moved = diff @ np.linalg.solve(cov, diff) > threshold
        self.auxiliary = self.theta.copy()
        return "restart" if moved and self.prefilter else "same"

    def bootstrap(self, u: np.ndarray, y: np.ndarray, nk: int) -> "RecursiveIV":
        """Refine the auxiliary model by batch IV iterations on the last raw samples
        u, y (shape (n,), ending at the current sample) and continue from it."""
        theta, hist = refine_iv(u, y, self.theta, self.na, self.nb, nk, self.prefilter)
        if not hist:  # nothing better than the current estimate
            return self
        self.theta, self.auxiliary = theta.copy(), theta.copy()
        self.x_hist, self.xf_hist, self.yf_hist = hist["x"], hist["xf"], hist["yf"]
        self.uf_hist = hist["uf"]
        return self

    def reset_covariance(self) -> "RecursiveIV":
        self.P = self.p0 * np.eye(self.dim)
        return self


class SRIV(RecursiveIV):
    """Recursive IV on data prefiltered by the auxiliary model's 1/A(q)."""

    prefilter = True
