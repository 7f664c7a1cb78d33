"""Recursive parameter estimators, chosen by name."""

from fdi_audit.errors import ConfigError
from fdi_audit.estimation.iv import SRIV, AutoIV, RecursiveIV
from fdi_audit.estimation.rls import RLS

ESTIMATORS = {"rls": RLS, "iv": RecursiveIV, "sriv": SRIV, "auto": AutoIV}


def make_estimator(name: str, dim: int, p0: float, forgetting: float, na: int = 0, nk: int = 1,
                   record: int = 150):
    """Build the estimator registered under ``name``; phi holds ``na`` output lags, then
    inputs from dead time ``nk`` on; ``record``: the detector's window N [samples]."""
    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise ConfigError(f"unknown estimator {name!r}; choose from {', '.join(ESTIMATORS)}") from None
    return cls(dim, p0=p0, forgetting=forgetting, na=na, nk=nk, record=record)


__all__ = ["ESTIMATORS", "RLS", "AutoIV", "RecursiveIV", "SRIV", "make_estimator"]
