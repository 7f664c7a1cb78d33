"""Where a change happened, by maximum likelihood over a bracket of samples, with a
bootstrap confidence interval; and where a model starts (or stops) explaining the output.
No I/O.

A change between two known models A and B at sample tau has log-likelihood
l(tau) = sum_{t < tau} l_A(t) + sum_{t >= tau} l_B(t), so l(tau) - l(0) is the running sum
of the per-sample log-likelihood ratio x(t) = l_A(t) - l_B(t), and tau-hat its argmax. Its
error tau-hat - tau is distributed as the argmax of the two-sided random walk of these
increments around the change: drawn by resampling the increments on either side of tau-hat
in blocks (a circular block bootstrap, blocks of n^(1/3) samples, so that residuals coloured
by a model that fits only approximately keep some of their correlation)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_audit.stage1.quantiles import chi2_isf

#: bootstrap draws of the change point's error: the interval's ends are the 2.5 and 97.5 %
#: quantiles of 400 draws (each within about 1 % in probability)
DRAWS = 400
#: at most this many walk steps are drawn at once (8 bytes each: a few MB of temporaries)
BATCH = 1 << 17


@dataclass(frozen=True)
class ChangePoint:
    """The most likely first sample of the new regime (``at``) and the confidence interval
    [lo, hi] of it (indices into the arrays given)."""

    at: int
    lo: int
    hi: int


def loglik(e: np.ndarray, var: float) -> np.ndarray:
    """Gaussian log-likelihood of each residual of ``e`` (n,) at variance ``var``, up to a
    constant [nats]."""
    return -0.5 * (e * e / var + np.log(var))


def locate_change(x: np.ndarray, lo: int, hi: int, level: float = 0.95, seed: int = 0,
                  draws: int = DRAWS) -> ChangePoint:
    """The change point in [lo, hi] of ``x`` (n,): per-sample log-likelihood of the model
    before over the model after, 0 <= lo <= hi <= n; the interval at ``level``, within
    [lo, hi]. The bootstrap's walks reach as far either way (up to the ends of x), so that a
    bound of the search near the estimate does not narrow the interval on its other side."""
    walk = np.concatenate([[0.0], np.cumsum(x)])
    at = lo + int(np.argmax(walk[lo:hi + 1]))
    rng = np.random.default_rng(seed)
    span = max(at - lo, hi - at, 1)
    left, right = min(span, at), min(span, len(x) - at)
    before, after = Blocks(x[:at][::-1], left, rng, draws), Blocks(x[at:], right, rng, draws)
    errors = np.empty(0, np.int64)
    for a, b in batches(draws, max(left + right, 1)):
        parts = [-np.cumsum(before.draw(a, b), axis=1)[:, ::-1], np.zeros((b - a, 1)),
                 np.cumsum(after.draw(a, b), axis=1)]
        errors = np.concatenate([errors, np.argmax(np.concatenate(parts, axis=1), axis=1) - left])
    tail = (1.0 - level) / 2
    e_lo, e_hi = np.quantile(errors, tail, method="lower"), np.quantile(errors, 1 - tail, method="higher")
    return ChangePoint(at, max(lo, at - int(e_hi)), min(hi, at - int(e_lo)))


def batches(draws: int, steps: int):
    """[a, b) ranges of draws so that a batch holds at most BATCH walk steps."""
    per = max(1, BATCH // steps)
    for a in range(0, draws, per):
        yield a, min(a + per, draws)


class Blocks:
    """``draws`` series of ``length`` increments drawn from ``x`` (m,) in circular blocks of
    about m^(1/3) (the blocks' starts drawn at once, so that a draw does not depend on how
    the draws are batched); ``draw(a, b)``: series a..b-1, (b - a, length)."""

    def __init__(self, x: np.ndarray, length: int, rng: np.random.Generator, draws: int):
        m = len(x)
        self.x, self.length = x, length
        self.block = max(1, min(m, round(m ** (1 / 3)))) if m else 1
        self.starts = rng.integers(0, m, size=(draws, -(-length // self.block))) if m and length else None

    def draw(self, a: int, b: int) -> np.ndarray:
        if self.starts is None:
            return np.zeros((b - a, 0))
        index = (self.starts[a:b, :, None] + np.arange(self.block)) % len(self.x)
        return self.x[index.reshape(b - a, -1)[:, :self.length]]


def locate_onset(e: np.ndarray, var: float, alpha: float = 0.01, inflation: float = 1.0) -> int:
    """The first sample from which the residuals ``e`` (n,) of a model are those of its
    noise variance ``var``: 0 unless a larger variance before some tau is significant
    (likelihood ratio tau * (r - 1 - log r), r the variance ratio before tau, divided by
    ``inflation``, against the chi-square(1) quantile at ``alpha`` / n, the search over n
    positions bounded by Bonferroni); then the most likely tau."""
    n = len(e)
    if n == 0:
        return 0
    tau = np.arange(1, n + 1)
    ratio = np.cumsum(e * e) / tau / var
    lr = np.where(ratio > 1, tau * (ratio - 1 - np.log(np.maximum(ratio, 1e-300))), 0.0)
    best = int(np.argmax(lr))
    return best + 1 if lr[best] > inflation * chi2_isf(alpha / n, 1) else 0


def square_inflation(e: np.ndarray, lags: int = 20) -> float:
    """How much wider a mean of squared residuals spreads than for independent ones: for
    Gaussian e (n,) with autocorrelations rho_k, 1 + 2 sum_k rho_k^2 over ``lags`` lags
    (at most n / 4); coloured equation errors (a model fitted under sensor noise) give 2-3."""
    n = len(e)
    m = min(lags, n // 4)
    if m < 1:
        return 1.0
    x = e - e.mean()
    c0 = x @ x
    if c0 <= 0:
        return 1.0
    rho = np.array([x[:-k] @ x[k:] for k in range(1, m + 1)]) / c0
    return float(1.0 + 2.0 * np.sum(rho ** 2))
