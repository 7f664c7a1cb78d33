"""Recursive instrumental variables with auxiliary-model instruments, optionally prefiltered.

Sensor noise on y makes the ARX equation error coloured, and least squares is then biased
(the regressor y(t-1) contains the noise that is also in e(t)). The instruments here are
the noise-free output of an auxiliary model driven by u alone, x(t) = a' x(t-1..t-na) +
b' u(t-nk..), so z(t) = [x(t-1)..x(t-na), u(t-nk)..] is uncorrelated with the noise and the
estimate is consistent (``iv``). ``sriv`` (Young's simplified refined IV) also filters y, u
and x through 1/A(q) of the auxiliary model: for sensor noise the equation error
A(q) v(t) then becomes the white v(t), so the window tests and covariances are calibrated.

The auxiliary model comes from batch refined-IV iterations on the raw data since the last
reset, repeated at each convergence until the recursive estimate no longer moves
significantly from it (``refresh``); until there is one, the estimator is plain RLS
(z = phi)."""

from __future__ import annotations

import numpy as np

from fdi_audit.stage1.regressor import is_stable
from oracle.estimation.kernels import iv_step
from fdi_audit.stage1.refine import noise_structure, refine_iv
from oracle.estimation.regressor import push
from oracle.sequential import dot


class RecursiveIV:
    """Recursive IV estimator for phi = [y(t-1)..y(t-na), u(t-nk)..u(t-nk-nb+1)].

    After ``update``: ``theta`` (d,), ``P`` (d, d), ``eps`` a-priori residual, and the
    regression actually solved: ``phi_w`` (d,), ``y_w``, instrument ``z`` (d,)."""

    prefilter = False

    def __init__(self, dim: int, p0: float = 1000.0, forgetting: float = 1.0, na: int = 2,
                 nk: int = 1, record: int = 150):
        self.dim = dim
        self.na = na
        self.nk = nk
        self.record = record  # fewest raw samples a batch refinement runs on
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
        return value + dot(self.auxiliary[:self.na], history[:self.na]) if self.prefilter else value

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
            x = dot(self.auxiliary[:na], self.x_hist) + dot(self.auxiliary[na:], phi[na:])
            self.xf_hist = push(self.xf_hist, self.filtered(x, self.xf_hist))
            self.x_hist = push(self.x_hist, x)
            self.yf_hist = push(self.yf_hist, self.y_w)
        self.theta, self.P, self.eps = iv_step(self.theta, self.P, self.phi_w, self.z,
                                               self.y_w, self.forgetting)
        return self

    refined_in_zone = False

    def new_zone(self) -> None:
        self.refined_in_zone = False

    def refresh(self, cov: np.ndarray, threshold: float, u: np.ndarray, y: np.ndarray,
                stuck: bool = False) -> str:
        """Called at convergence (or when the zone is ``stuck``). cov: (d, d) covariance of
        the window estimate; u, y: raw samples since the last reset (at most 4 records),
        shape (n,).

        Once the auxiliary model was refined in this zone, returns "same" (unless stuck).
        While the estimate stays within ``threshold`` (squared Mahalanobis distance) of the
        auxiliary model, adopts it (if stable) and returns "same". Otherwise (or with no
        auxiliary model yet) refines the auxiliary model by batch IV iterations on u, y and
        returns "changed": the working regression changed, the caller restarts the windows
        and the zone (Young's SRIV iterations, at most one per zone at a convergence)."""
        if self.refined_in_zone and not stuck:
            return "same"
        if self.auxiliary is not None:
            if mahalanobis2(self.theta - self.auxiliary, cov) <= threshold:
                if is_stable(self.theta[:self.na]):
                    self.auxiliary = self.theta.copy()
                return "same"
        if len(u) >= self.record:
            theta, hist = refine_iv(u, y, self.theta, self.na, self.nb, self.nk, self.prefilter)
            if hist:
                self.refined_in_zone = True
                self.theta, self.auxiliary = theta.copy(), theta.copy()
                self.x_hist, self.xf_hist, self.yf_hist = hist["x"], hist["xf"], hist["yf"]
                self.uf_hist = hist["uf"]
        return "changed"

    def reset_covariance(self) -> "RecursiveIV":
        self.P = self.p0 * np.eye(self.dim)
        return self


def mahalanobis2(diff: np.ndarray, cov: np.ndarray) -> float:
    """diff' cov^-1 diff for diff (d,), cov (d, d); for a singular cov (an exact fit: a
    noise-free log) 0 if diff is 0, else inf."""
    try:
        return float(diff @ np.linalg.solve(cov, diff))
    except np.linalg.LinAlgError:
        return 0.0 if not diff.any() else np.inf


class SRIV(RecursiveIV):
    """Recursive IV on data prefiltered by the auxiliary model's 1/A(q)."""

    prefilter = True


class AutoIV(SRIV):
    """SRIV when the data show output-error (sensor) noise, RLS when they show equation
    error. ``noise_structure`` decides once, on the first 4 records of the log: until then
    the start-up zone goes on, so that no pattern comes from a different estimator."""

    noise: str | None = None

    def refresh(self, cov: np.ndarray, threshold: float, u: np.ndarray, y: np.ndarray,
                stuck: bool = False) -> str:
        if self.noise is None:
            if len(u) < 4 * self.record:
                return "changed"
            self.noise = noise_structure(u, y, self.na, self.nb, self.nk)
        if self.noise == "equation-error":  # least squares is consistent and efficient
            return "same"
        return super().refresh(cov, threshold, u, y, stuck)
