"""The auxiliary model behind the IV estimators' instruments (iv, sriv, auto).

Sensor noise on y makes the ARX equation error coloured, and least squares is then biased
(the regressor y(t-1) contains the noise that is also in e(t)). The instruments are the
noise-free output of an auxiliary model driven by u alone, x(t) = a' x(t-1..t-na) +
b' u(t-nk..), so z(t) = [x(t-1)..x(t-na), u(t-nk)..] is uncorrelated with the noise and the
estimate is consistent (``iv``). ``sriv`` (Young's simplified refined IV) also filters y, u
and x through 1/A(q) of the auxiliary model: for sensor noise the equation error
A(q) v(t) then becomes the white v(t), so the window tests and covariances are calibrated.
``auto`` is SRIV when the data show sensor noise and least squares when they show equation
error (``refine.noise_structure``, decided once on the first 4 records of the log).

The model comes from batch refined-IV iterations on the raw data since the last reset, at
the first convergence of a zone where the recursive estimate has moved significantly from it;
until there is one, the estimator is plain RLS (z = phi). It is refined at most once per
zone at a convergence (and again only when the zone is stuck): the model only makes the
estimate efficient, any stable one keeps it consistent, and refining at every convergence
restarted the zone for ever on plants the ARX model does not fit exactly (each refinement on
a short record moves the model by more than the test's threshold). The C loop runs the
recursion with the model's coefficients; this decides, at the rare convergences, what they
are."""

from __future__ import annotations

import numpy as np

from fdi_audit.stage1.refine import noise_structure, refine_iv
from fdi_audit.stage1.regressor import is_stable


class AuxiliaryModel:
    """``theta`` (d,) = [a, b] of the auxiliary model, or None before the first refinement;
    ``noise`` the decided noise structure ("output-error" from the start unless ``auto``)."""

    def __init__(self, na: int, nb: int, nk: int, record: int, prefilter: bool, auto: bool):
        self.na, self.nb, self.nk, self.record, self.prefilter = na, nb, nk, record, prefilter
        self.theta: np.ndarray | None = None
        self.noise: str | None = None if auto else "output-error"
        self.refined_in_zone = False

    def new_zone(self) -> None:
        """A transition zone began: the model may be refined once more at a convergence."""
        self.refined_in_zone = False

    def refresh(self, theta: np.ndarray, cov: np.ndarray, threshold: float, u: np.ndarray,
                y: np.ndarray, stuck: bool = False) -> tuple[str, dict[str, np.ndarray] | None]:
        """Called at convergence (or when the zone is ``stuck``) with the running estimate
        ``theta`` (d,), the window estimate's covariance ``cov`` (d, d), the F threshold
        times d, and the raw samples since the last reset u, y (shape (n,), at most 4 records).

        Returns ("same", None) for equation error, once the model was refined in this zone
        (unless ``stuck``), or while the estimate stays within ``threshold`` (squared
        Mahalanobis distance) of the model (adopting it, if stable). Otherwise refines the
        model on u, y and returns "changed" (the caller restarts the windows and the zone)
        with the filter histories to continue from (newest first: "x", "xf", "yf" (na,),
        "uf" (max(na, nb),)), or None if the refinement failed."""
        if self.noise is None:
            if len(u) < 4 * self.record:
                return "changed", None
            self.noise = noise_structure(u, y, self.na, self.nb, self.nk)
        if self.noise == "equation-error":  # least squares is consistent and efficient
            return "same", None
        if self.refined_in_zone and not stuck:
            return "same", None
        if self.theta is not None and mahalanobis2(theta - self.theta, cov) <= threshold:
            if is_stable(theta[:self.na]):
                self.theta = theta.copy()
            return "same", None
        if len(u) >= self.record:
            refined, histories = refine_iv(u, y, theta, self.na, self.nb, self.nk, self.prefilter)
            if histories:
                self.theta = refined.copy()
                self.refined_in_zone = True
                return "changed", histories
        return "changed", None


def mahalanobis2(diff: np.ndarray, cov: np.ndarray) -> float:
    """diff' cov^-1 diff for diff (d,), cov (d, d); for a singular cov (an exact fit: a
    noise-free log) 0 if diff is 0, else inf."""
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # a wild estimate is just far away
            q = float(diff @ np.linalg.solve(cov, diff))
    except np.linalg.LinAlgError:
        return 0.0 if not diff.any() else np.inf
    return q if np.isfinite(q) else np.inf
