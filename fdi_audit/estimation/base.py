"""The interface every recursive estimator follows."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class RecursiveEstimator(Protocol):
    """Streaming parameter estimator.

    Attributes after each ``update``: ``theta`` (d,), ``P`` (d, d) (the scaled parameter
    covariance, eq. 19), ``eps`` (a-priori residual of the last sample)."""

    theta: np.ndarray
    P: np.ndarray
    eps: float

    def update(self, phi: np.ndarray, y: float) -> "RecursiveEstimator": ...

    def reset_covariance(self) -> "RecursiveEstimator": ...
