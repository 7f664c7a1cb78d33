"""What stage 1 hands stage 2: stretches of one zone state, converged ones with patterns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: stage 1's bound [detector windows]: a transition zone longer than this is reported with the
#: reason "model-mismatch" (on a stationary stretch the zone ends sooner when the model fits)
ZONE_BOUND_WINDOWS = 10


@dataclass(slots=True)  # a 10 M-sample log has ~100 000
class Pattern:
    """Window estimate of tile [start, end) (sample indices): theta (d,), cov (d, d)."""

    start: int
    end: int
    theta: np.ndarray
    cov: np.ndarray


@dataclass
class Stretch:
    """A run of samples [start, end) in one zone state ("transition" | "converged", and
    "unexcited" after ``run.finish_stage1``). A transition carries the sample its test fired
    at (``detected_at``, None for start-up), the test's name and, when it lasted longer than
    ZONE_BOUND_WINDOWS windows, the ``reason`` "model-mismatch" (the model did not fit, or the
    plant kept changing); a converged stretch carries its committed patterns."""

    kind: str
    start: int
    end: int
    detected_at: int | None = None
    test: str | None = None
    patterns: list[Pattern] = field(default_factory=list)
    reason: str | None = None
