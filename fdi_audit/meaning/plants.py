"""Known physical structures for the diagnosis hint: the built-in plants' parameters, what
each one is, and the ARX model they make (``sim.discrete.true_arx``, the simulator's own)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_audit.errors import ConfigError
from fdi_audit.meaning.continuous import Structure
from fdi_audit.sim.discrete import discretise
from fdi_audit.sim.faults import PLANTS

MEANINGS = {
    "servo": {"Ra": "armature resistance", "La": "armature inductance", "Kt": "torque constant",
              "Kb": "back-EMF constant", "J": "inertia (load)", "F": "bearing friction",
              "K2": "speed (tacho) feedback gain", "K3": "position loop gain"},
    "msd": {"m": "mass (payload)", "c": "viscous damping", "k": "spring stiffness"},
}


@dataclass(frozen=True)
class KnownPlant:
    """A physical structure: ``params`` its nominal physical parameters (a sim PlantParams),
    ``meanings`` parameter -> what it is. The hint varies the parameters that are not 0."""

    name: str
    params: object
    meanings: dict[str, str]

    @property
    def free(self) -> list[str]:
        return [k for k in self.params.names() if getattr(self.params, k) != 0]

    def theta(self, params, sample_time: float) -> np.ndarray:
        """(2 n,) the ARX(n, n, 1) parameters of ``params`` sampled with a ZOH [s]: those of
        ``sim.discrete.true_arx`` by ss2tf's own formula (numerator poly(Ad - Bd C) -
        poly(Ad)) without its input checks, ~15x faster (the hint calls it ~10^4 times)."""
        Ad, Bd, C = discretise(params, sample_time)
        den = np.poly(Ad)
        num = np.poly(Ad - Bd @ C) - den
        return np.concatenate([-den[1:] / den[0], num[1:] / den[0]]).real

    def check(self, structure: Structure) -> None:
        """Refuse a system whose ARX structure this plant cannot make."""
        n = self.params.state_space()[0].shape[0]
        if (structure.na, structure.nb, structure.nk) != (n, n, 1):
            raise ConfigError(f"plant {self.name} makes ARX({n}, {n}, 1) models but the system's clusters are "
                              f"ARX({structure.na}, {structure.nb}, {structure.nk}); pass the plant the "
                              "system is, or no --plant (the figures need none)")


def known_plant(name: str, params=None) -> KnownPlant:
    """The built-in plant ``name`` (servo, msd), with its default parameters unless ``params``."""
    if name not in MEANINGS:
        raise ConfigError(f"unknown --plant {name!r}; choose from {', '.join(MEANINGS)}")
    return KnownPlant(name, PLANTS[name].params if params is None else params, MEANINGS[name])
