"""Batch refined instrumental variables on a short record (starts the recursive IV)."""

from __future__ import annotations

import numpy as np

import fdi_audit.stage1._stage1 as K

from fdi_audit.stage1.regressor import is_stable, regressor_matrix, stabilised
from fdi_audit.stage1.quantiles import chi2_isf


def lfilter(b, a, x: np.ndarray) -> np.ndarray:
    """``scipy.signal.lfilter(b, a, x)`` for a[0] = 1, the same doubles (shape (n,)), from the
    stage-1 extension: importing scipy.signal costs 0.8 s CPU and 50 MB, more than all the
    filtering an analysis does."""
    b, a, x = (np.ascontiguousarray(v, dtype=float) for v in (b, a, x))
    if len(a) == 1:  # a moving average: scipy convolves
        return np.convolve(b, x)[:len(x)]
    return np.frombuffer(K.lfilter(b, a, x), dtype=float)


def refine_iv(u: np.ndarray, y: np.ndarray, theta: np.ndarray, na: int, nb: int, nk: int,
              prefilter: bool, iterations: int = 4) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Iterate IV (SRIV when ``prefilter``) from ``theta`` (d,) on u, y (shape (n,)).

    Each iteration simulates the auxiliary model x = B/A u, filters by 1/A when
    ``prefilter``, and solves (Z'Phi) theta = Z'Y with z = [x(t-1).., u(t-nk)..]. An
    unstable start (a running estimate mid-transition) has its A's roots reflected into the
    unit circle first (``regressor.stabilised``), so no filter blows up; an unstable or
    singular iterate ends the loop. The first half of the record is skipped
    (filter start-up). Returns (theta, histories) where histories hold the newest-first
    last values of x, xf, yf and uf needed to continue recursively."""
    skip = len(y) // 2
    histories: dict[str, np.ndarray] = {}
    theta = np.concatenate([stabilised(theta[:na]), theta[na:]])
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


def whiteness_score(e: np.ndarray, lags: int = 10) -> float:
    """Ljung-Box-like N sum_{tau=1..lags} rho(tau)^2 of e (shape (n,)); small = white."""
    e = e - e.mean()
    r0 = e @ e
    n = len(e)
    return 0.0 if r0 <= 0 else float(n * sum((e[t:] @ e[:n - t] / r0) ** 2 for t in range(1, lags + 1)))


def hausman_statistic(Phi: np.ndarray, Z: np.ndarray, Y: np.ndarray) -> float:
    """Durbin-Wu-Hausman statistic of least squares against instrumental variables for
    Y = Phi theta + e (Phi, Z (n, d), Y (n,)): (theta_iv - theta_ls)' (V_iv - V_ls)^+ (...),
    chi-square when least squares is consistent (regressors uncorrelated with e), with as
    many degrees of freedom as regressors that are not their own instruments (for ARX with
    input-lag instruments: the na output lags); large when they are not (sensor noise in the
    y lags). 0 when the instruments do not identify theta."""
    theta_ls = np.linalg.lstsq(Phi, Y, rcond=None)[0]
    try:
        A = np.linalg.inv(Z.T @ Phi)
    except np.linalg.LinAlgError:
        return 0.0
    theta_iv = A @ Z.T @ Y
    e = Y - Phi @ theta_ls
    lam = e @ e / (len(Y) - Phi.shape[1])
    V_diff = lam * (A @ (Z.T @ Z) @ A.T - np.linalg.inv(Phi.T @ Phi))
    diff = theta_iv - theta_ls
    return float(diff @ np.linalg.pinv(V_diff) @ diff)


def noise_structure(u: np.ndarray, y: np.ndarray, na: int, nb: int, nk: int,
                    z: float = 3.0, alpha: float = 1e-3) -> str:
    """Which noise model the record u, y (shape (n,)) shows.

    "output-error" (sensor noise) when the least-squares equation error has the negative
    lag-1 autocorrelation that A(q) v(t) gives white sensor noise v (below -z / sqrt(n)), when
    least squares differs from instrumental variables with the input lags u(t-nk)..
    u(t-nk-d+1) as instruments by more than chance (Hausman test at level ``alpha``: sensor
    noise in the y lags biases least squares only), or when the output error y - B/A u of
    the refined-IV model is whiter than that equation error; otherwise "equation-error"
    (the ARX assumption, C = 1). The tests use the second half of the record (the first
    holds the filters' start-up)."""
    Phi, Y, first = regressor_matrix(u, y, na, nb, nk)
    theta_ls = np.linalg.lstsq(Phi, Y, rcond=None)[0]
    half = len(Y) // 2
    e = (Y - Phi @ theta_ls)[half:]
    e = e - e.mean()
    rho = e[1:] @ e[:-1] / (e @ e) if e @ e > 0 else 0.0
    if rho < -z / np.sqrt(len(e)):
        return "output-error"
    d = na + nb
    lags, _, _ = regressor_matrix(u, u, 0, d, nk)  # u(t-nk) .. u(t-nk-d+1), rows end at the last t
    if hausman_statistic(Phi[half:], lags[half - len(Y):], Y[half:]) > chi2_isf(alpha, na):
        return "output-error"
    theta, _ = refine_iv(u, y, theta_ls, na, nb, nk, prefilter=True)
    x = lfilter(np.concatenate([np.zeros(nk), theta[na:]]), np.concatenate([[1.0], -theta[:na]]), u)
    output_error = (y - x)[first:][half:]
    return "output-error" if whiteness_score(output_error) < whiteness_score(e) else "equation-error"
