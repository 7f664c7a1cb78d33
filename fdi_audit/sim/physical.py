"""Physical plants with the dynamics an ARX(2, 2) model lacks, for the continuous-time simulator.

Each plant is open loop ``dx/dt = A x + B w`` in its states, driven by two forces ``w``
that are nonlinear in the state and the command (``forces``): the saturated drive and
Coulomb friction (Karnopp's stick-slip model: at rest while the drive is below the
Coulomb level). ``linearised()`` is the plant without the nonlinearities, for the true
linear models of the ground truth.

- ``RealServoParams``: the paper's position servo with armature inductance, amplifier
  saturation, Coulomb + viscous friction; states [psi rad, omega rad/s, i A].
- ``RealMsdParams``: the mass-spring-damper behind a first-order force actuator (lag tau)
  with a force limit and Coulomb friction; states [x m, v m/s, f N].
Both log the position through an encoder of ``counts`` per revolution (servo) or per metre
(msd) (``resolution``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fdi_audit.sim.discrete import PlantParams
from fdi_audit.sim.msd import MassSpringDamperParams
from fdi_audit.sim.servo import ServoParams


def stick_slip(velocity: float, drive: float, coulomb: float, tolerance: float) -> tuple[float, bool]:
    """Coulomb friction force/torque [N or N m] opposing motion, and whether the body sticks.

    Moving (|velocity| > tolerance): coulomb * sign(velocity). At rest: it balances
    ``drive`` up to ``coulomb`` (stuck) and opposes it beyond."""
    if abs(velocity) > tolerance:
        return math.copysign(coulomb, velocity), False
    if abs(drive) <= coulomb:
        return drive, True
    return math.copysign(coulomb, drive), False


@dataclass(frozen=True)
class RealServoParams(PlantParams):
    """Defaults: the paper's nominal servo (``ServoParams``) plus a small inductance, an
    amplifier limit, Coulomb friction and a 4096-count encoder."""

    Ra: float = 3.2  # armature resistance [ohm]
    La: float = 0.005  # armature inductance [H]
    Km: float = 0.05  # torque constant = back-EMF constant [N m / A = V s / rad]
    J: float = 5e-4  # inertia [kg m^2]
    F: float = 0.001  # viscous friction [N m s / rad]
    Tc: float = 3e-4  # Coulomb friction [N m]
    K2: float = 0.3  # speed (tacho) feedback gain [V s / rad]
    K3: float = 1.0  # position loop gain [V / rad]
    Vmax: float = 1.0  # amplifier limit [V]
    counts: float = 4096.0  # encoder counts per revolution

    @property
    def resolution(self) -> float:
        return 2 * math.pi / self.counts

    def linearised(self) -> ServoParams:
        return ServoParams(Ra=self.Ra, La=self.La, Kt=self.Km, Kb=self.Km, J=self.J, F=self.F,
                           K2=self.K2, K3=self.K3)

    def open_loop(self) -> tuple[np.ndarray, np.ndarray]:
        """A (3, 3), B (3, 2) for w = [amplifier voltage V, friction torque]."""
        A = np.array([[0.0, 1.0, 0.0],
                      [0.0, -self.F / self.J, self.Km / self.J],
                      [0.0, -self.Km / self.La, -self.Ra / self.La]])
        B = np.array([[0.0, 0.0], [0.0, -1.0 / self.J], [1.0 / self.La, 0.0]])
        return A, B

    def forces(self, x: list[float], r: float, tolerance: float) -> tuple[float, float]:
        """w for state ``x`` (a list; omega set to 0 while stuck) and command ``r`` [rad]."""
        v = self.K3 * (r - x[0]) - self.K2 * x[1]
        v = min(self.Vmax, max(-self.Vmax, v))
        friction, stuck = stick_slip(x[1], self.Km * x[2], self.Tc, tolerance)
        if stuck:
            x[1] = 0.0
        return v, friction

    def velocity_tolerance(self, step: float) -> float:
        """Twice the speed Coulomb friction alone changes in one internal step [rad/s]."""
        return 2 * self.Tc / self.J * step

    def rest(self, r: float) -> list[float]:
        """The state at rest under a constant command ``r`` [rad]."""
        return [r, 0.0, 0.0]


@dataclass(frozen=True)
class RealMsdParams(PlantParams):
    """Defaults: ``MassSpringDamperParams`` plus a 10 ms actuator lag, a 1 N force limit,
    0.05 N Coulomb friction and a 20 000 counts/m encoder (50 um)."""

    m: float = 1.0  # mass [kg]
    c: float = 2.5  # viscous damping [N s/m]
    k: float = 40.0  # stiffness [N/m]
    tau: float = 0.01  # actuator lag [s]
    Fc: float = 0.05  # Coulomb friction [N]
    Fmax: float = 1.0  # actuator force limit [N]
    counts: float = 20000.0  # encoder counts per metre

    @property
    def resolution(self) -> float:
        return 1.0 / self.counts

    def linearised(self) -> "LaggedMsd":
        return LaggedMsd(self.m, self.c, self.k, self.tau)

    def open_loop(self) -> tuple[np.ndarray, np.ndarray]:
        """A (3, 3), B (3, 2) for w = [commanded force after the limit, friction force]."""
        A = np.array([[0.0, 1.0, 0.0],
                      [-self.k / self.m, -self.c / self.m, 1.0 / self.m],
                      [0.0, 0.0, -1.0 / self.tau]])
        B = np.array([[0.0, 0.0], [0.0, -1.0 / self.m], [1.0 / self.tau, 0.0]])
        return A, B

    def forces(self, x: list[float], r: float, tolerance: float) -> tuple[float, float]:
        """w for state ``x`` (a list; v set to 0 while stuck) and commanded force ``r`` [N]."""
        f = min(self.Fmax, max(-self.Fmax, r))
        friction, stuck = stick_slip(x[1], x[2] - self.k * x[0], self.Fc, tolerance)
        if stuck:
            x[1] = 0.0
        return f, friction

    def velocity_tolerance(self, step: float) -> float:
        return 2 * self.Fc / self.m * step

    def rest(self, r: float) -> list[float]:
        """The state at rest under a constant commanded force ``r`` [N]."""
        f = min(self.Fmax, max(-self.Fmax, r))
        return [f / self.k, 0.0, f]


@dataclass(frozen=True)
class LaggedMsd(MassSpringDamperParams):
    """The linear mass-spring-damper behind a first-order actuator (third order)."""

    tau: float = 0.01

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A = np.array([[0.0, 1.0, 0.0], [-self.k / self.m, -self.c / self.m, 1.0 / self.m],
                      [0.0, 0.0, -1.0 / self.tau]])
        return A, np.array([[0.0], [0.0], [1.0 / self.tau]]), np.array([[1.0, 0.0, 0.0]])
