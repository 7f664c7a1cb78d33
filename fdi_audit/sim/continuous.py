"""Continuous-time integration of a ``physical`` plant on a fine internal grid.

Exponential integrator: over each internal step h the linear part is exact (``zoh``) and
the nonlinear forces (saturated drive, Coulomb friction) are held at their value at the
step's start, as a controller and friction evaluated at 1/h would be. The error is of
order h in the forces only; ``tests/test_sim_realistic.py`` checks it against
``scipy.integrate.solve_ivp`` on the linear part. A plain loop over Python floats: the
plants have three states, and numpy's per-call cost would dominate."""

from __future__ import annotations

import numpy as np

from fdi_audit.sim.discrete import zoh


def integrate(stretches, command: np.ndarray, step: float, x0) -> tuple[np.ndarray, list[float]]:
    """Positions at the internal instants j * step, j = 0 .. len(command) - 1, and the final state.

    ``stretches``: [(params, internal steps)] in order, summing to len(command); the
    state carries across them. ``command`` (M,): the command at each internal instant,
    held over the step that follows it. ``x0``: initial state (3,)."""
    out = np.empty(len(command))
    x = [float(v) for v in x0]
    j = 0
    for params, count in stretches:
        A, B = params.open_loop()
        Ad, Bd = zoh(A, B, step)
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = Ad.tolist()
        (b00, b01), (b10, b11), (b20, b21) = Bd.tolist()
        forces = params.forces
        tol = params.velocity_tolerance(step)
        r = command[j:j + count].tolist()
        pos = [0.0] * count
        for i in range(count):
            pos[i] = x[0]
            w0, w1 = forces(x, r[i], tol)
            p, v, c = x
            x = [a00 * p + a01 * v + a02 * c + b00 * w0 + b01 * w1,
                 a10 * p + a11 * v + a12 * c + b10 * w0 + b11 * w1,
                 a20 * p + a21 * v + a22 * c + b20 * w0 + b21 * w1]
        out[j:j + count] = pos
        j += count
    return out, x
