"""Exact zero-order-hold discretisation and the true ARX parameters of any linear plant.

A plant's parameters object has ``state_space() -> (A (n, n), B (n, 1), C (1, n))``."""

from __future__ import annotations

from dataclasses import asdict, fields, replace

import numpy as np
from scipy.linalg import expm
from scipy.signal import ss2tf


class PlantParams:
    """Mixin for a frozen dataclass of physical parameters."""

    def with_overrides(self, overrides: dict[str, float]):
        return replace(self, **overrides)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]


def zoh(A: np.ndarray, B: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order hold of dx/dt = A x + B w over ``step`` [s]: Ad (n, n), Bd (n, m)."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * step)
    return E[:n, :n], E[:n, n:]


def discretise(p, sample_time: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x[k+1] = Ad x[k] + Bd u[k], y[k] = C x[k], with u held over each sample [s]."""
    A, B, C = p.state_space()
    return (*zoh(A, B, sample_time), C)


def true_arx(p, sample_time: float) -> dict:
    """True discrete ARX parameters (paper sign convention, nk = 1).

    y(t) = a1 y(t-1) + ... + a_n y(t-n) + b1 u(t-1) + ... + b_n u(t-n); n = plant order.
    Returns {"na", "nb", "nk", "theta": [a1..a_n, b1..b_n]}."""
    Ad, Bd, C = discretise(p, sample_time)
    num, den = ss2tf(Ad, Bd, C, np.zeros((1, 1)))
    num = np.atleast_2d(num)[0]
    n = Ad.shape[0]
    a = -den[1:] / den[0]
    b = num[1:] / den[0]
    return {"na": n, "nb": n, "nk": 1, "theta": [float(v) for v in np.concatenate([a, b])]}
