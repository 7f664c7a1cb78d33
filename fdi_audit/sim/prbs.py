"""Pseudo-random binary excitation."""

from __future__ import annotations

import numpy as np
from scipy.signal import max_len_seq


def prbs(n: int, rng: np.random.Generator, variance: float = 0.2, clock: int = 5,
         nbits: int = 11) -> np.ndarray:
    """Maximum-length PRBS of ``n`` samples with values +-sqrt(variance).

    Each bit is held for ``clock`` samples; the shift register starts in a random non-zero
    state drawn from ``rng``. Returns shape (n,), zero mean over a full period."""
    state = rng.integers(0, 2, size=nbits)
    if not state.any():
        state[0] = 1
    nbit = -(-n // clock)
    bits = max_len_seq(nbits, state=state, length=nbit)[0]
    levels = (2.0 * bits.astype(float) - 1.0) * np.sqrt(variance)
    return np.repeat(levels, clock)[:n]
