"""The state of one learned cluster."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ClusterState:
    """Cluster k of the decision-directed classifier.

    ``mean``: shape (d,), ARX parameters [a1..a_na, b1..b_nb]. ``covariance``: shape (d, d),
    the spread of the patterns (eq. 11). ``r0``: shape (d, d), the covariance the cluster was
    founded with; ``floor * r0`` bounds ``covariance`` from below. ``count``: patterns seen.
    ``id`` is assigned by the clusterer (1, 2, ...) or by the registry."""

    id: int
    mean: np.ndarray
    covariance: np.ndarray
    r0: np.ndarray
    count: int = 1
    label: str | None = None

    def copy(self) -> "ClusterState":
        return ClusterState(self.id, self.mean.copy(), self.covariance.copy(), self.r0.copy(),
                            self.count, self.label)
