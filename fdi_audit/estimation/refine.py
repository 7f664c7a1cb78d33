"""Batch refined instrumental variables on a short record (starts the recursive IV)."""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from fdi_audit.estimation.kernels import is_stable
from fdi_audit.estimation.regressor import regressor_matrix


def refine_iv(u: np.ndarray, y: np.ndarray, theta: np.ndarray, na: int, nb: int, nk: int,
              prefilter: bool, iterations: int = 4) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Iterate IV (SRIV when ``prefilter``) from ``theta`` (d,) on u, y (shape (n,)).

    Each iteration simulates the auxiliary model x = B/A u, filters by 1/A when
    ``prefilter``, and solves (Z'Phi) theta = Z'Y with z = [x(t-1).., u(t-nk)..]. An
    unstable or singular iterate ends the loop. The first fifth of the record is skipped
    (filter start-up). Returns (theta, histories) where histories hold the newest-first
    last values of x, xf, yf and uf needed to continue recursively."""
    skip = len(y) // 5
    histories: dict[str, np.ndarray] = {}
    for _ in range(iterations):
        a, b = theta[:na], theta[na:]
        den = np.concatenate([[1.0], -a])
        x = lfilter(np.concatenate([np.zeros(nk), b]), den, u)
        filt = (lambda s: lfilter([1.0], den, s)) if prefilter else (lambda s: s)
        uf, yf, xf = filt(u), filt(y), filt(x)
        Phi, Y, first = regressor_matrix(uf, yf, na, nb, nk)
        Z, _, _ = regressor_matrix(uf, xf, na, nb, nk)
        Phi, Y, Z = Phi[skip:], Y[skip:], Z[skip:]
        try:
            new = np.linalg.solve(Z.T @ Phi, Z.T @ Y)
        except np.linalg.LinAlgError:
            break
        if not (np.all(np.isfinite(new)) and is_stable(new[:na])):
            break
        theta = new
        histories = {"x": x[::-1][:na], "xf": xf[::-1][:na], "yf": yf[::-1][:na],
                     "uf": uf[::-1][nk:nk + max(na, nb)]}
    return theta, histories
