"""The interface every recursive estimator follows."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class RecursiveEstimator(Protocol):
    """Streaming parameter estimator.

    Attributes after each ``update``: ``theta`` (d,), ``P`` (d, d) (the scaled parameter
    covariance, eq. 19), ``eps`` (a-priori residual of the last sample), ``z`` (d,) the
    instrument the update used (phi for least squares). ``refresh()`` is called whenever
    the estimate is converged; ``reset_covariance()`` on entering a transition zone."""

    theta: np.ndarray
    P: np.ndarray
    eps: float
    z: np.ndarray

    def update(self, phi: np.ndarray, y: float) -> "RecursiveEstimator": ...

    def refresh(self) -> "RecursiveEstimator": ...

    def reset_covariance(self) -> "RecursiveEstimator": ...
