"""Recursive parameter estimators, chosen by name."""

from fdi_audit.errors import ConfigError
from fdi_audit.estimation.rls import RLS

ESTIMATORS = {"rls": RLS}


def make_estimator(name: str, dim: int, p0: float, forgetting: float):
    """Build the estimator registered under ``name``."""
    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise ConfigError(f"unknown estimator {name!r}; choose from {', '.join(ESTIMATORS)}") from None
    return cls(dim, p0=p0, forgetting=forgetting)


__all__ = ["ESTIMATORS", "RLS", "make_estimator"]
