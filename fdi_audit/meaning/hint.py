"""Which physical parameter change (or pair) explains a cluster against the nominal one.

Model: the nominal cluster's mean m0 ~ N(theta(p), S0) and the fault cluster's mean
m1 ~ N(theta(p with the candidate's parameters times their factors), S1), S = R / n (the
uncertainty of each mean, ``uncertainty``), theta(.) the plant's ZOH ARX model
(``plants``). The nominal physical parameters p are not all identifiable from an ARX model
(the servo's 7 make 2 continuous-time numbers), so p is fitted with a weak prior about the
plant's stated nominal values: log(p_i / p_i nominal) ~ N(0, PRIOR_SD^2). For each
candidate, p and the candidate's log factors are fitted jointly to both clusters (Gauss-
Newton, ``scipy.optimize.least_squares``); the factor's interval comes from the fit's
curvature, so it carries both clusters' uncertainty and the prior's.

Ranking: by log-likelihood minus a penalty per fitted factor, half the chi2(1) quantile at
a Bonferroni-corrected 1 % over the candidates (a pair beats a single only when its extra
factor is worth it beyond chance over all pairs tried). Parameters whose effects on the
ARX model are parallel at the fitted nominal (the servo's Ra and Kt; F, K2 and Kb) are not
separately identifiable: they are reported as one group, each with its own factor, never
one picked. A candidate explains the cluster only if its misfit is plausible (chi2 below
the 0.1 % quantile of its degrees of freedom); when none does, the hint says so."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2

from fdi_audit.meaning.continuous import Structure
from fdi_audit.meaning.plants import KnownPlant

PRIOR_SD = 0.5
LEVEL = 0.95
FAMILY_ALPHA = 0.01
MISFIT_ALPHA = 0.001
#: |cos| of two parameters' whitened sensitivities above this: not separately identifiable
PARALLEL = 0.9999
MAX_CONDITION = 1e10
#: members of a group within this log-likelihood of its best explain it alike
ALIKE = 2.0


@dataclass(frozen=True)
class Mean:
    """A cluster's mean (d,) and its uncertainty, the covariance of the mean (d, d)."""

    id: int
    mean: np.ndarray
    covariance: np.ndarray

    @classmethod
    def of(cls, cluster_id: int, mean, covariance, count: int) -> "Mean":
        return cls(cluster_id, np.asarray(mean, float), np.asarray(covariance, float) / max(int(count), 1))


@dataclass
class Candidate:
    """A fitted explanation: ``params`` (names) with factors and intervals (low, high);
    ``loglik`` = -chi2 / 2 of the joint fit; ``score`` = loglik - penalty * len(params);
    ``misfit``: the fault cluster's chi2 at the fit; ``group``: for a single parameter, the
    parameters it cannot be told apart from (itself included)."""

    params: tuple[str, ...]
    factors: tuple[float, ...]
    intervals: tuple[tuple[float, float], ...]
    loglik: float
    score: float
    misfit: float
    group: tuple[str, ...] = ()
    members: list["Candidate"] = field(default_factory=list)

    def as_dict(self, meanings: dict[str, str], best: float) -> dict:
        items = self.members or [self]
        return {"params": list(self.params), "group": list(self.group or self.params),
                "identifiable": len(self.group) <= 1,
                "factors": [{"param": c.params[j], "meaning": meanings.get(c.params[j]), "factor": finite(c.factors[j]),
                             "low": finite(c.intervals[j][0]), "high": finite(c.intervals[j][1])}
                            for c in items for j in range(len(c.params))],
                "log_likelihood": self.loglik, "score": self.score, "misfit_chi2": self.misfit,
                "relative_likelihood": float(np.exp(self.score - best))}


def finite(v: float) -> float | None:
    """JSON has no infinity: None stands for it (a factor or bound at infinity)."""
    return float(v) if np.isfinite(v) else None


@dataclass
class Hint:
    """Ranked candidates (best first; entries of one group merged), the nominal fit's chi2,
    whether the best explains the cluster (``explained``) and the misfit bound used."""

    plant: str
    cluster: int
    reference: int
    ranking: list[Candidate]
    nominal_misfit: float
    misfit_bound: float
    explained: bool
    meanings: dict[str, str]
    nominal_fits: bool

    def as_dict(self) -> dict:
        best = self.ranking[0].score if self.ranking else 0.0
        return {"plant": self.plant, "cluster": self.cluster, "reference": self.reference,
                "explained": self.explained, "nominal_fits": self.nominal_fits,
                "nominal_misfit_chi2": self.nominal_misfit, "misfit_bound_chi2": self.misfit_bound,
                "ranking": [c.as_dict(self.meanings, best) for c in self.ranking]}


def whitener(cov: np.ndarray) -> np.ndarray:
    """W (d, d) with W' W = cov^-1 (eigenvalues capped at MAX_CONDITION below the largest)."""
    w, v = np.linalg.eigh((cov + cov.T) / 2)
    w = np.maximum(w, w.max() / MAX_CONDITION)
    return (v / np.sqrt(w)).T


class Fit:
    """The joint fit of one plant to a nominal and a fault cluster."""

    def __init__(self, plant: KnownPlant, nominal: Mean, fault: Mean, structure: Structure):
        self.plant, self.ts = plant, structure.sample_time
        self.names = plant.free
        self.p0 = np.array([getattr(plant.params, k) for k in self.names], float)
        self.m0, self.m1 = nominal.mean, fault.mean
        self.w0, self.w1 = whitener(nominal.covariance), whitener(fault.covariance)

    def theta(self, z: np.ndarray, fault: dict[int, float] | None = None) -> np.ndarray:
        try:
            with np.errstate(all="ignore"):
                v = self.p0 * np.exp(z)
                for i, y in (fault or {}).items():
                    v[i] *= np.exp(y)
                out = self.plant.theta(self.plant.params.with_overrides(dict(zip(self.names, v.tolist()))), self.ts)
        except (ArithmeticError, np.linalg.LinAlgError, ValueError):
            out = np.full(len(self.m0), 1e6)
        return np.where(np.isfinite(out), out, 1e6)

    def residuals(self, x: np.ndarray, idx: tuple[int, ...]) -> np.ndarray:
        z, y = x[:len(self.names)], x[len(self.names):]
        r0 = self.w0 @ (self.theta(z) - self.m0)
        r1 = self.w1 @ (self.theta(z, dict(zip(idx, y))) - self.m1)
        return np.concatenate([r0, r1, z / PRIOR_SD])

    def solve(self, idx: tuple[int, ...], x0: np.ndarray):
        return least_squares(self.residuals, x0, args=(idx,), method="lm")

    def start(self, z: np.ndarray, i: int) -> float:
        """A starting log factor of parameter i: the best of 1-D fits to the fault cluster
        alone, the nominal held at z, from factors 1/e, 1 and e (a cheap guard against a
        local minimum of the joint fit)."""
        def r(y):
            return self.w1 @ (self.theta(z, {i: y[0]}) - self.m1)
        fits = [least_squares(r, [y0], method="lm") for y0 in (-1.0, 0.0, 1.0)]
        return float(min(fits, key=lambda f: f.cost).x[0])

    def calibrate(self) -> np.ndarray:
        """z (P,) of the nominal cluster alone (with the prior)."""
        def r(z):
            return np.concatenate([self.w0 @ (self.theta(z) - self.m0), z / PRIOR_SD])
        return least_squares(r, np.zeros(len(self.names)), method="lm").x

    def sensitivities(self, z: np.ndarray, step: float = 1e-4) -> np.ndarray:
        """(d, P) whitened d theta / d log p_i at z, in the fault cluster's metric."""
        base = self.theta(z)
        cols = [(self.theta(z, {i: step}) - base) / step for i in range(len(self.names))]
        return self.w1 @ np.array(cols).T


def groups_of(sens: np.ndarray) -> list[list[int]]:
    """Parameters with parallel sensitivities (columns of sens (d, P)) grouped together."""
    norm = np.linalg.norm(sens, axis=0)
    unit = sens / np.where(norm > 0, norm, 1)
    cos = np.abs(unit.T @ unit)
    groups: list[list[int]] = []
    for i in range(sens.shape[1]):
        for g in groups:
            if cos[g[0], i] > PARALLEL and norm[i] > 0:
                g.append(i)
                break
        else:
            groups.append([i])
    return groups


#: a log factor beyond this is at a bound (the parameter went to 0 or to infinity)
BOUND = np.log(1e3)


def candidate(fit: Fit, idx: tuple[int, ...], res, penalty: float) -> Candidate:
    x, J = res.x, res.jac
    P = len(fit.names)
    r = res.fun
    d = len(fit.m0)
    loglik = -0.5 * float(r @ r)
    misfit = float(r[d:2 * d] @ r[d:2 * d])
    cov = np.linalg.pinv(J.T @ J)
    q = chi2.isf(1 - LEVEL, 1) ** 0.5
    factors, intervals = [], []
    for j in range(len(idx)):
        y = x[P + j]
        sd = float(np.sqrt(max(cov[P + j, P + j], 0.0)))
        if abs(y) > BOUND or not sd > 1e-12:
            factors.append(0.0 if y < 0 else np.inf)
            intervals.append(at_bound(fit, idx, x, j, q * q))
            continue
        factors.append(float(np.exp(y)))
        intervals.append((float(np.exp(y - q * sd)), float(np.exp(y + q * sd))))
    return Candidate(tuple(fit.names[i] for i in idx), tuple(factors), tuple(intervals), loglik,
                     loglik - penalty * len(idx), misfit)


def at_bound(fit: Fit, idx: tuple[int, ...], x: np.ndarray, j: int, rise: float) -> tuple[float, float]:
    """The interval of a factor fitted to 0 (or infinity): from the bound to where the
    profile chi2 (every other variable, the nominal parameters included, refitted) rises by
    ``rise``. Profiled, not conditional: a factor at a bound often only is there because the
    prior holds the nominal share of its parameter (the servo's F of a1) at the stated value;
    holding the nominal fixed would give a falsely narrow interval."""
    P = len(fit.names)
    k = P + j
    base = float(np.sum(fit.residuals(x, idx) ** 2))
    sign = -1.0 if x[k] < 0 else 1.0
    others = np.delete(x, k)

    def excess(y):
        def r(w):
            return fit.residuals(np.insert(w, k, y), idx)
        # from the bound's fit: the profile is never above the conditional chi2
        res = least_squares(r, others, method="lm")
        return 2.0 * float(res.cost) - base - rise

    toward = x[k] - sign * 24.0  # 10^-10 of the way back from the bound
    if excess(toward) < 0:
        return (0.0, np.inf)
    from scipy.optimize import brentq
    edge = float(np.exp(brentq(excess, toward, x[k], xtol=1e-3)))
    return (0.0, edge) if sign < 0 else (edge, np.inf)


def one_blas_thread():
    """A context holding BLAS to one thread: the fits make ~10^4 calls on 3 x 3 matrices, which
    a multithreaded OpenBLAS makes ~100x slower on a busy machine (threadpoolctl, when
    installed; else nothing changes)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(1, user_api="blas")


def suggest(plant: KnownPlant, nominal: Mean, fault: Mean, structure: Structure) -> Hint:
    """The ranked hint for ``fault`` against ``nominal`` (see the module docstring)."""
    plant.check(structure)
    with one_blas_thread():
        return fitted_hint(plant, nominal, fault, structure)


def fitted_hint(plant: KnownPlant, nominal: Mean, fault: Mean, structure: Structure) -> Hint:
    fit = Fit(plant, nominal, fault, structure)
    P = len(fit.names)
    d = len(fit.m0)
    z = fit.calibrate()
    nominal_misfit = float(np.sum((fit.w0 @ (fit.theta(z) - fit.m0)) ** 2))
    groups = groups_of(fit.sensitivities(z))
    singles = [(i,) for i in range(P)]
    pairs = [(g[0], h[0]) for g, h in combinations(groups, 2)]
    n_candidates = len(singles) + len(pairs)
    penalty = 0.5 * float(chi2.isf(FAMILY_ALPHA / n_candidates, 1))
    results: list[Candidate] = []
    null = fit.solve((), z)
    results.append(candidate(fit, (), null, penalty))
    best_single: dict[int, float] = {}
    for idx in singles:
        best = fit.solve(idx, np.concatenate([z, [fit.start(z, idx[0])]]))
        best_single[idx[0]] = best.x[P]
        results.append(candidate(fit, idx, best, penalty))
    for idx in pairs:
        res = fit.solve(idx, np.concatenate([z, [best_single[i] for i in idx]]))
        results.append(candidate(fit, idx, res, penalty))
    # merge the singles of one group that explain it about equally into one entry
    merged: list[Candidate] = []
    by_param = {c.params[0]: c for c in results if len(c.params) == 1}
    for g in groups:
        # ties (the usual case in a group) in the plant's parameter order
        members = sorted((by_param[fit.names[i]] for i in g), key=lambda c: (-round(c.score, 6), g.index(
            fit.names.index(c.params[0]))))
        head = members[0]
        alike = [c for c in members if c.score >= head.score - ALIKE]
        names = tuple(c.params[0] for c in alike)
        merged.append(Candidate(head.params, head.factors, head.intervals, head.loglik, head.score, head.misfit,
                                names, alike if len(alike) > 1 else []))
        merged += [Candidate(c.params, c.factors, c.intervals, c.loglik, c.score, c.misfit, c.params)
                   for c in members if c not in alike]
    merged += [c for c in results if len(c.params) != 1]
    merged.sort(key=lambda c: -c.score)
    bound = float(chi2.isf(MISFIT_ALPHA, d))
    nominal_fits = nominal_misfit < bound
    top = merged[0]
    explained = nominal_fits and top.misfit < bound and len(top.params) > 0
    return Hint(plant.name, fault.id, nominal.id, merged, nominal_misfit, bound, explained, plant.meanings,
                nominal_fits)
