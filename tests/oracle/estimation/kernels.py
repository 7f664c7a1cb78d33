"""Pure numeric kernels of the recursive estimators (no state, no I/O). Sums run in the\norder of ``fdi_audit.sequential``, which the compiled stage 1 reproduces."""

from __future__ import annotations

import numpy as np

from oracle.sequential import dot, matvec, vecmat


def rls_step(theta: np.ndarray, P: np.ndarray, phi: np.ndarray, y: float,
             forgetting: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """One recursive-least-squares step (paper eq. 18-19) with forgetting factor lambda.

    theta: (d,), P: (d, d) symmetric, phi: (d,). Returns new (theta, P, eps) where
    eps = y - phi' theta_old is the a-priori residual. Uses the symmetric update
    P := (P - g g' / (lambda + phi' g)) / lambda, g = P phi, which keeps P symmetric."""
    g = matvec(P, phi)
    den = forgetting + dot(phi, g)
    eps = y - dot(phi, theta)
    theta = theta + g * (eps / den)
    P = (P - np.outer(g, g) / den) / forgetting
    return theta, P, float(eps)


def iv_step(theta: np.ndarray, P: np.ndarray, phi: np.ndarray, z: np.ndarray, y: float,
            forgetting: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """One recursive instrumental-variable step (Soderstrom & Stoica 1989, eq. 8.40).

    theta: (d,), P: (d, d) (not symmetric in general), phi: (d,) regressor, z: (d,)
    instrument. Returns (theta, P, eps), eps = y - phi' theta_old. With z = phi it is RLS."""
    g = matvec(P, z)
    den = forgetting + dot(phi, g)
    eps = y - dot(phi, theta)
    theta = theta + g * (eps / den)
    P = (P - np.outer(g, vecmat(phi, P)) / den) / forgetting
    return theta, P, float(eps)
