"""The interface every recursive estimator follows."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class RecursiveEstimator(Protocol):
    """Streaming parameter estimator.

    Attributes after each ``update``: ``theta`` (d,), ``P`` (d, d) (the scaled parameter
    covariance, eq. 19), ``eps`` (a-priori residual of the last sample), and the regression
    the update solved: ``phi_w`` (d,), ``y_w`` and instrument ``z`` (d,) (phi, y and phi
    for least squares; prefiltered for some estimators). ``refresh(cov, threshold, u, y)``
    is called whenever the estimate converges (cov: the converged window estimate's (d, d)
    covariance; u, y: the raw samples since the last reset, at most 4 N) and says
    whether the working regression "changed" (the caller restarts the windows and the zone)
    or stayed the "same"; ``reset_covariance()`` is called on entering a transition zone."""

    theta: np.ndarray
    P: np.ndarray
    eps: float
    phi_w: np.ndarray
    y_w: float
    z: np.ndarray

    def update(self, phi: np.ndarray, y: float) -> "RecursiveEstimator": ...

    def refresh(self, cov: np.ndarray, threshold: float, u: np.ndarray, y: np.ndarray, stuck: bool = False) -> str: ...

    def reset_covariance(self) -> "RecursiveEstimator": ...
