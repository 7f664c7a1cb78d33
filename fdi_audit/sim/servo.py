"""Physics of the armature-controlled DC-motor position servo.

Loop (paper Fig. 2): V = K3 (psi_i - psi_o) - K2 * omega; the motor turns V into shaft
position psi_o. States (SI units): psi [rad], omega [rad/s] and, when La > 0, the armature
current i [A].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_audit.sim.discrete import PlantParams


@dataclass(frozen=True)
class ServoParams(PlantParams):
    """Physical parameters. Defaults: the paper's nominal servo (Ra, F from the paper;
    Kt, Kb, J, K2, K3 chosen for no overshoot, closed-loop poles ~ -3.2 and -9.7 1/s)."""

    Ra: float = 3.2  # armature resistance [ohm]
    La: float = 0.0  # armature inductance [H]; 0 = ignored, as in the paper
    Kt: float = 0.05  # torque constant [N m / A]
    Kb: float = 0.05  # back-EMF constant [V s / rad]
    J: float = 5e-4  # inertia [kg m^2]
    F: float = 0.001  # viscous friction [N m s / rad]
    K2: float = 0.3  # speed (tacho) feedback gain [V s / rad]
    K3: float = 1.0  # position loop gain [V / rad]

    @property
    def order(self) -> int:
        return 3 if self.La > 0 else 2

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return state_space(self)


#: Paper section 4: (a) no speed feedback, (b) Ra 3.2 -> 1.6 ohm, (c) F 0.001 -> 0.005.
SERVO_FAULTS: dict[str, dict[str, float]] = {
    "nominal": {},
    "no-speed-feedback": {"K2": 0.0},
    "low-armature-resistance": {"Ra": 1.6},
    "high-friction": {"F": 0.005},
}
SERVO_ALIASES = {"a": "no-speed-feedback", "b": "low-armature-resistance", "c": "high-friction"}


def state_space(p: ServoParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous closed loop dx/dt = A x + B psi_i, psi_o = C x.

    Returns A (n, n), B (n, 1), C (1, n); n = 2 (La = 0) or 3 (state [psi, omega, i])."""
    if p.La > 0:
        A = np.array([
            [0.0, 1.0, 0.0],
            [0.0, -p.F / p.J, p.Kt / p.J],
            [-p.K3 / p.La, -(p.K2 + p.Kb) / p.La, -p.Ra / p.La],
        ])
        B = np.array([[0.0], [0.0], [p.K3 / p.La]])
    else:
        # i = (V - Kb omega) / Ra substituted into J domega/dt = Kt i - F omega
        g = p.Kt / (p.Ra * p.J)
        A = np.array([
            [0.0, 1.0],
            [-g * p.K3, -p.F / p.J - g * (p.K2 + p.Kb)],
        ])
        B = np.array([[0.0], [g * p.K3]])
    C = np.zeros((1, A.shape[0]))
    C[0, 0] = 1.0
    return A, B, C


