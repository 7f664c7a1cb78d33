"""Recursive parameter estimators, chosen by name."""

import inspect

from fdi_audit.errors import ConfigError
from oracle.estimation.els import ELS
from oracle.estimation.iv import SRIV, AutoIV, RecursiveIV
from oracle.estimation.kalman import KalmanTracker
from oracle.estimation.rls import RLS

ESTIMATORS = {"rls": RLS, "els": ELS, "iv": RecursiveIV, "sriv": SRIV, "auto": AutoIV, "kalman": KalmanTracker}


def estimator_class(name: str) -> type:
    """The estimator class registered under ``name``; ConfigError for an unknown name."""
    try:
        return ESTIMATORS[name]
    except KeyError:
        raise ConfigError(f"unknown estimator {name!r}; choose from {', '.join(ESTIMATORS)}") from None


def make_estimator(name: str, dim: int, **settings):
    """Build the estimator registered under ``name`` for ``dim`` parameters, passing it the
    ``settings`` its constructor takes (p0, forgetting, na, nk, nc, record, process_noise)."""
    cls = estimator_class(name)
    accepted = inspect.signature(cls).parameters
    return cls(dim, **{k: v for k, v in settings.items() if k in accepted})


__all__ = ["ESTIMATORS", "ELS", "RLS", "AutoIV", "KalmanTracker", "RecursiveIV", "SRIV", "estimator_class", "make_estimator"]
