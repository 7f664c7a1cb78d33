"""The logger's clock: sampling instants with jitter, and dropped samples.

The logger means to sample every ``sample_time`` but samples at k Ts + e_k, e_k Gaussian
with std ``jitter`` * Ts (clipped to +-0.45 Ts, so the instants stay in order), and loses
each sample with probability ``drop`` (never the first). The timestamps it writes are the
instants it sampled at."""

from __future__ import annotations

import numpy as np


def sample_instants(duration: float, sample_time: float, rng: np.random.Generator, *,
                    jitter: float = 0.0, drop: float = 0.0) -> tuple[np.ndarray, int]:
    """(instants (m,) [s] within [0, duration), samples dropped)."""
    n = int(round(duration / sample_time))
    t = np.arange(n) * sample_time
    if jitter > 0:
        t = t + np.clip(rng.normal(0.0, jitter * sample_time, n), -0.45 * sample_time, 0.45 * sample_time)
        t[0] = max(t[0], 0.0)
    keep = np.ones(n, dtype=bool)
    if drop > 0:
        keep[1:] = rng.random(n - 1) >= drop
    return t[keep], int(n - keep.sum())
