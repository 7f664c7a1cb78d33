"""Step and frequency responses of cluster means for plots: on grids shared by all the
clusters, up to the Nyquist frequency (where a sampled model stops saying anything)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_audit.meaning.continuous import Structure, to_continuous
from fdi_audit.meaning.figures import HORIZON

POINTS = 500


@dataclass
class Curves:
    """``ids`` of the clusters drawn, ``t`` (T,) [s] with ``step`` (k, T); ``w`` (F,) [rad/s]
    with ``magnitude`` (k, F) and ``phase`` (k, F) [deg, unwrapped]; ``skipped``: id -> why
    a cluster has no continuous-time model."""

    ids: list[int]
    t: np.ndarray
    step: np.ndarray
    w: np.ndarray
    magnitude: np.ndarray
    phase: np.ndarray
    skipped: dict[int, str]


def curves(ids: list[int], means: list, structure: Structure) -> Curves:
    """The curves of the cluster means (each (d,)), ids in the same order."""
    model = to_continuous(np.array(means, float).reshape(len(means), -1), structure)
    keep = np.flatnonzero(model.valid)
    skipped = {ids[i]: str(model.why[i]) for i in range(len(ids)) if not model.valid[i]}
    nyquist = np.pi / structure.sample_time
    if not len(keep):
        empty = np.zeros((0, POINTS))
        return Curves([], np.zeros(POINTS), empty, np.zeros(POINTS), empty, empty, skipped)
    p = model.poles[keep]
    slow = np.min(np.abs(p.real), axis=1)
    horizon = structure.delay + HORIZON / max(float(np.min(slow[slow > 0])) if (slow > 0).any() else 1.0, 1e-9)
    t = np.linspace(0, horizon, POINTS)
    lowest = max(float(np.min(np.abs(p))) / 30, nyquist * 1e-4)
    w = np.logspace(np.log10(lowest), np.log10(nyquist), POINTS)
    sub = type(model)(p, model.residues[keep], model.delay, model.valid[keep], model.why[keep])
    g = sub.response(w)
    return Curves([ids[i] for i in keep], t, sub.step(t), w, np.abs(g), np.degrees(np.unwrap(np.angle(g), axis=1)),
                  skipped)
