"""The residual tests of the paper (eq. 4-7) and the parameter test, as pure functions.

Each returns True when the test passes, i.e. the estimate still models the system."""

from __future__ import annotations

import numpy as np

from oracle import sequential
from oracle.sequential import dot, matvec, solve, total


def whiteness(eps: np.ndarray, lags: int, z: float = 1.96) -> bool:
    """Eq. 4: |r(tau)| / r(0) * sqrt(N) <= z for tau = 1..lags; eps shape (N,)."""
    n = len(eps)
    r0 = dot(eps, eps)
    if r0 <= 0:
        return True
    return all(abs(dot(eps[tau:], eps[:n - tau])) / r0 * np.sqrt(n) <= z for tau in range(1, lags + 1))


def zero_mean(eps: np.ndarray, z: float = 1.96) -> bool:
    """Eq. 5: sqrt(N) |mean| / s <= z; eps shape (N,)."""
    n = len(eps)
    mean = total(eps) / n
    dev = eps - mean
    s = np.sqrt(dot(dev, dev) / (n - 1))
    if s <= 0:
        return bool(np.all(eps == 0))
    return bool(np.sqrt(n) * abs(mean) / s <= z)


def energy(eps: np.ndarray, threshold: float) -> bool:
    """Eq. 6: the window's sum of squares is below aT."""
    return bool(dot(eps, eps) < threshold)


def trace(P: np.ndarray, threshold: float) -> bool:
    """Eq. 7: trace(P) below aP."""
    return bool(sequential.trace(P) < threshold)


def parameter_statistic(theta: np.ndarray, theta_w: np.ndarray, noise_var: float,
                        Rzp: np.ndarray, Rzz: np.ndarray) -> float:
    """F statistic of a window estimate theta_w against theta (eq. 14's ellipsoid):

    (theta - theta_w)' cov_w^-1 (theta - theta_w) / d with the window estimate's covariance
    cov_w = noise_var Rzp^-1 Rzz Rzp^-T (Rzp = Z'Phi, Rzz = Z'Z, both (d, d)), computed as
    w' Rzz^-1 w / (noise_var d), w = Rzp (theta - theta_w), without inverting cov_w. For
    least squares (Rzp = Rzz = Phi'Phi) it is the drop in the window's residual sum of squares
    when theta_w replaces theta, over d noise_var. inf when the window cannot say (zero noise
    variance or singular Z'Z)."""
    if not noise_var > 0:
        return np.inf
    w = matvec(Rzp, theta - theta_w)
    try:
        return float(dot(w, solve(Rzz, w)) / (noise_var * len(theta)))
    except np.linalg.LinAlgError:
        return np.inf
