"""A second plant: a mass-spring-damper positioned by a force, with mechanical faults.

m x'' + c x' + k x = F. Lightly damped (zeta ~ 0.2, f_n ~ 1 Hz), open loop, so its
dynamics differ from the servo's (overdamped closed loop). States: x [m], v [m/s]."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_audit.sim.discrete import PlantParams


@dataclass(frozen=True)
class MassSpringDamperParams(PlantParams):
    m: float = 1.0  # mass [kg]
    c: float = 2.5  # viscous damping [N s/m]
    k: float = 40.0  # stiffness [N/m]

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """dx/dt = A x + B F, x = C state; A (2, 2), B (2, 1), C (1, 2)."""
        A = np.array([[0.0, 1.0], [-self.k / self.m, -self.c / self.m]])
        B = np.array([[0.0], [1.0 / self.m]])
        return A, B, np.array([[1.0, 0.0]])


MSD_FAULTS: dict[str, dict[str, float]] = {
    "nominal": {},
    "spring-loss": {"k": 30.0},
    "added-damping": {"c": 5.0},
    "payload": {"m": 1.4},
}
