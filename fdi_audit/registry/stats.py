"""Pooling and removing cluster statistics with the biased convention of eq. 11.

Eq. 11 is the running form of the biased (1/n) covariance, so two clusters (n1, m1, R1) and
(n2, m2, R2) pool exactly as n = n1 + n2, m = (n1 m1 + n2 m2)/n,
R = (n1 R1 + n2 R2)/n + n1 n2/n^2 (m1 - m2)(m1 - m2)' (within + between). ``remove`` is its
inverse (used by ``analyze --force`` to take a run's patterns out of a cluster)."""

from __future__ import annotations

import numpy as np


def pool(n1: int, m1: np.ndarray, R1: np.ndarray, n2: int, m2: np.ndarray, R2: np.ndarray):
    """(n, m, R) of the union of two groups; m: (d,), R: (d, d)."""
    n = n1 + n2
    d = m1 - m2
    m = (n1 * m1 + n2 * m2) / n
    R = (n1 * R1 + n2 * R2) / n + n1 * n2 / n**2 * np.outer(d, d)
    return n, m, (R + R.T) / 2


def remove(n: int, m: np.ndarray, R: np.ndarray, k: int, mb: np.ndarray, Rb: np.ndarray):
    """(n - k, m', R') such that pool(n - k, m', R', k, mb, Rb) == (n, m, R); None if k >= n."""
    rest = n - k
    if rest <= 0:
        return None
    m_rest = (n * m - k * mb) / rest
    d = m_rest - mb
    R_rest = (n * R - k * Rb - rest * k / n * np.outer(d, d)) / rest
    return rest, m_rest, (R_rest + R_rest.T) / 2


def batch(xs: list[np.ndarray]) -> tuple[int, np.ndarray, np.ndarray]:
    """(count, mean, biased covariance) of patterns xs (each (d,))."""
    X = np.asarray(xs, float)
    m = X.mean(axis=0)
    D = X - m
    return len(X), m, D.T @ D / len(X)
