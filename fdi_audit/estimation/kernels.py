"""Pure numeric kernels of the recursive estimators (no state, no I/O)."""

from __future__ import annotations

import numpy as np


def rls_step(theta: np.ndarray, P: np.ndarray, phi: np.ndarray, y: float,
             forgetting: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """One recursive-least-squares step (paper eq. 18-19) with forgetting factor lambda.

    theta: (d,), P: (d, d) symmetric, phi: (d,). Returns new (theta, P, eps) where
    eps = y - phi' theta_old is the a-priori residual. Uses the symmetric update
    P := (P - g g' / (lambda + phi' g)) / lambda, g = P phi, which keeps P symmetric."""
    g = P @ phi
    den = forgetting + phi @ g
    eps = y - phi @ theta
    theta = theta + g * (eps / den)
    P = (P - np.outer(g, g) / den) / forgetting
    return theta, P, float(eps)
