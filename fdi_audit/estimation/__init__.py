"""Recursive parameter estimators, chosen by name."""

from fdi_audit.errors import ConfigError
from fdi_audit.estimation.iv import SRIV, RecursiveIV
from fdi_audit.estimation.rls import RLS

ESTIMATORS = {"rls": RLS, "iv": RecursiveIV, "sriv": SRIV}


def make_estimator(name: str, dim: int, p0: float, forgetting: float, na: int = 0):
    """Build the estimator registered under ``name``; ``na`` output lags lead phi."""
    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise ConfigError(f"unknown estimator {name!r}; choose from {', '.join(ESTIMATORS)}") from None
    return cls(dim, p0=p0, forgetting=forgetting, na=na)


__all__ = ["ESTIMATORS", "RLS", "RecursiveIV", "SRIV", "make_estimator"]
