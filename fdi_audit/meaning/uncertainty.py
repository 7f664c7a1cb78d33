"""Figures of a cluster's model with intervals, and their ratios to a reference cluster's.

What the uncertainty is: a cluster's stored covariance R is the spread of its patterns,
the estimates of disjoint detector windows (eq. 11, floored at the members' own estimation
covariance), not the uncertainty of its mean. Its mean of n such patterns is known to
R / n (the windows are disjoint, so their estimates are close to independent); that is
the uncertainty of the cluster's model, and the one propagated here. (One window's
spread, R itself, would say how far a single window may fall from the mean: not what an
engineer comparing two conditions asks.)

Propagation is by sampling: ``DRAWS`` thetas from N(mean, R / n) with a fixed seed, each
turned into its continuous-time figures; the interval is the central 95 % of the draws
(percentiles), which holds for figures as nonlinear as overshoot and settling time. Draws
with no ZOH equivalent, or whose modes change kind (a pole pair splitting into two real
poles of a third-order model), drop out of that figure; ``valid`` says what fraction
stayed, and an interval from fewer than ``MIN_VALID`` of the draws is not given."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fdi_audit.meaning.continuous import NoZohEquivalent, Structure, to_continuous
from fdi_audit.meaning.figures import base_name, figures, mode_pattern

DRAWS = 400
SEED = 19
LEVEL = 0.95
MIN_VALID = 0.9
#: figures compared by difference (percentage points) instead of ratio
DIFFERENCES = ("overshoot",)


@dataclass(frozen=True)
class Figure:
    """One figure: the mean model's value, the interval [low, high] (NaN when not given),
    the fraction of the draws it exists for."""

    value: float
    low: float
    high: float
    valid: float

    def as_dict(self) -> dict:
        return {k: (None if not np.isfinite(v) else float(v)) for k, v in
                (("value", self.value), ("low", self.low), ("high", self.high))} | {"valid": float(self.valid)}


@dataclass
class Description:
    """A cluster's continuous-time model: ``why`` is None or why there is none; ``poles``
    (n,) complex [1/s] of the mean; ``pole_intervals`` [(re low, re high, im low, im high)];
    ``figures`` by name; ``draws``: each figure's draws (DRAWS,), for comparisons."""

    cluster: int
    why: str | None
    pattern: str = ""
    poles: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    pole_intervals: list = field(default_factory=list)
    figures: dict[str, Figure] = field(default_factory=dict)
    draws: dict[str, np.ndarray] = field(default_factory=dict)
    delay: float = 0.0

    def as_dict(self) -> dict:
        """JSON-ready: figures keyed by name with their unit in ``figure_units``."""
        if self.why is not None:
            return {"continuous": None, "no_continuous_model": self.why}
        f = (lambda v: float(v) if np.isfinite(v) else None)
        poles = [{"re": float(p.real), "im": float(p.imag), "re_interval": [f(v) for v in iv[:2]],
                  "im_interval": [f(v) for v in iv[2:]]} for p, iv in zip(self.poles, self.pole_intervals)]
        return {"continuous": {"poles": poles, "delay_s": self.delay,
                               "figures": {k: f.as_dict() for k, f in self.figures.items()}},
                "no_continuous_model": None}


def draws_of(mean: np.ndarray, covariance: np.ndarray, count: int, draws: int = DRAWS, seed: int = SEED) -> np.ndarray:
    """(draws + 1, d): the mean, then draws from N(mean, covariance / count)."""
    mean = np.asarray(mean, float)
    cov = (np.asarray(covariance, float) + np.asarray(covariance, float).T) / 2 / max(int(count), 1)
    w, v = np.linalg.eigh(cov)
    root = v * np.sqrt(np.maximum(w, 0.0))
    z = np.random.default_rng(seed).standard_normal((draws, len(mean)))
    return np.vstack([mean, mean + z @ root.T])


def interval(x: np.ndarray, level: float = LEVEL) -> tuple[float, float, float]:
    """(low, high, fraction finite) of the draws x (K,): central ``level`` percentiles."""
    ok = np.isfinite(x)
    frac = float(ok.mean()) if len(x) else 0.0
    if frac < MIN_VALID:
        return np.nan, np.nan, frac
    lo, hi = np.percentile(x[ok], [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi), frac


def describe(cluster_id: int, mean, covariance, count: int, structure: Structure,
             draws: int = DRAWS, seed: int = SEED) -> Description:
    """The cluster's continuous-time figures with intervals (see the module docstring)."""
    thetas = draws_of(mean, covariance, count, draws, seed)
    try:
        model = to_continuous(thetas, structure)
    except NoZohEquivalent as err:
        return Description(cluster_id, str(err))
    if not model.valid[0]:
        return Description(cluster_id, str(model.why[0]))
    pattern = mode_pattern(model.poles[0])
    values = figures(model, pattern)
    out = Description(cluster_id, None, pattern, model.poles[0], delay=structure.delay)
    same = np.array([model.valid[i] and len(model.poles[i]) == len(model.poles[0])
                     and mode_pattern(model.poles[i]) == pattern for i in range(len(thetas))])
    for j in range(model.poles.shape[1]):
        re = np.where(same, model.poles[:, j].real, np.nan)[1:]
        im = np.where(same, np.abs(model.poles[:, j].imag), np.nan)[1:] * np.sign(model.poles[0, j].imag or 1)
        out.pole_intervals.append((*interval(re)[:2], *sorted(interval(im)[:2])))
    for name, x in values.items():
        if not np.isfinite(x[0]):
            continue
        lo, hi, frac = interval(x[1:])
        out.figures[name] = Figure(float(x[0]), lo, hi, frac)
        out.draws[name] = x[1:]
    return out


@dataclass(frozen=True)
class Change:
    """One figure against the reference: ``kind`` "ratio" (x value) or "difference"
    (value - reference, in the figure's unit); interval; ``significant`` when the interval
    excludes 1 (ratio) or 0 (difference); None when no interval could be formed."""

    name: str
    kind: str
    value: float
    low: float
    high: float
    significant: bool | None

    def as_dict(self) -> dict:
        f = (lambda v: None if not np.isfinite(v) else float(v))
        return {"kind": self.kind, "value": f(self.value), "low": f(self.low), "high": f(self.high),
                "significant": self.significant}


def compare(cluster: Description, reference: Description, level: float = LEVEL) -> dict[str, Change]:
    """Each figure the two models share, as a ratio (or a difference, ``DIFFERENCES``) of
    the cluster's to the reference's, the interval from pairing their independent draws."""
    out: dict[str, Change] = {}
    if cluster.why is not None or reference.why is not None:
        return out
    for name, f in cluster.figures.items():
        g = reference.figures.get(name)
        if g is None:
            continue
        a, b = cluster.draws[name], reference.draws[name]
        diff = base_name(name) in DIFFERENCES
        with np.errstate(all="ignore"):
            x = a - b if diff else a / b
            value = f.value - g.value if diff else f.value / g.value
        if not diff and not (g.value > 0 and f.value > 0):
            continue
        lo, hi, _ = interval(x, level)
        null = 0.0 if diff else 1.0
        sig = None if not np.isfinite(lo) else bool(lo > null or hi < null)
        out[name] = Change(name, "difference" if diff else "ratio", value, lo, hi, sig)
    return out
