"""The regressor's histories, newest first."""

from __future__ import annotations

import numpy as np


def push(history: np.ndarray, value: float) -> np.ndarray:
    """Shift ``history`` (newest first) by one and put ``value`` in front."""
    return np.concatenate([[value], history[:-1]]) if len(history) else history
