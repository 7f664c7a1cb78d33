"""Upper quantiles of the chi-square and F distributions from ``scipy.special``: the values
``scipy.stats.chi2.isf`` / ``f.isf`` compute (the same special functions, bit for bit)
without importing scipy.stats (about 1 s and 50 MB)."""

from __future__ import annotations

from scipy import special


def chi2_isf(q: float, df: float) -> float:
    """x with P(chi2(df) > x) = q."""
    return float(special.chdtri(df, q))


def f_isf(q: float, dfn: float, dfd: float) -> float:
    """x with P(F(dfn, dfd) > x) = q."""
    return float(special.fdtri(dfn, dfd, 1.0 - q))
