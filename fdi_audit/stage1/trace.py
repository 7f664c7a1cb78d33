"""Stage 1's per-sample history for plots, recorded by the C loop in the same pass."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: at most this many trace points per log unless ``every`` is given
MAX_POINTS = 50_000


def default_every(samples: int) -> int:
    """The trace interval [samples] that keeps a log of ``samples`` under MAX_POINTS points."""
    return max(1, -(-samples // MAX_POINTS))


@dataclass
class Trace:
    """Kept every ``every`` samples: ``k`` sample index, ``theta`` (m, d) running estimate,
    ``energy`` window sum of squared a-priori residuals (nan while the window is not full),
    ``statistic`` F of the parameter test on the N window (nan when not full),
    ``converged`` (bool). Lists while recording; ``arrays()`` gives numpy arrays."""

    every: int
    k: list = field(default_factory=list)
    theta: list = field(default_factory=list)
    energy: list = field(default_factory=list)
    statistic: list = field(default_factory=list)
    converged: list = field(default_factory=list)

    def extend(self, k: np.ndarray, values: np.ndarray) -> None:
        """Rows the loop recorded: k (m,), values (m, d + 3) = theta, energy, statistic,
        converged (0.0 or 1.0)."""
        d = values.shape[1] - 3
        self.k.extend(k.tolist())
        self.theta.extend(values[:, :d].copy())
        self.energy.extend(values[:, d].tolist())
        self.statistic.extend(values[:, d + 1].tolist())
        self.converged.extend((values[:, d + 2] == 1.0).tolist())

    def append(self, other: "Trace", offset: int) -> None:
        """Append ``other``'s rows, its sample indices shifted by ``offset`` (a later piece)."""
        self.k.extend(k + offset for k in other.k)
        for name in ("theta", "energy", "statistic", "converged"):
            getattr(self, name).extend(getattr(other, name))

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: np.asarray(getattr(self, name))
                for name in ("k", "theta", "energy", "statistic", "converged")}
