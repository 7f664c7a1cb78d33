"""Plants drawn at random over parameter ranges, and faults drawn as a change of one random
physical parameter by a factor in [0.3, 0.7] or [1.5, 5].

A fault must be visible to a linear model: the linearised plants of any two conditions of
a schedule differ by at least ``MIN_DISTANCE`` in ``distance`` (the paper's smallest fault,
Ra 3.2 -> 1.6 ohm, is 0.165); draws that are not are drawn again. So faults of Coulomb
friction, the drive limit or the encoder are not drawn: no ARX model sees them."""

from __future__ import annotations

import numpy as np

from fdi_audit.sim.discrete import discretise
from fdi_audit.sim.faults import Condition
from fdi_audit.sim.physical import RealMsdParams, RealServoParams

#: parameters a drawn fault may change, per plant
FAULTABLE = {"servo": ("Ra", "La", "Km", "J", "F", "K2", "K3"), "msd": ("m", "c", "k", "tau")}
FACTORS = ((0.3, 0.7), (1.5, 5.0))
MIN_DISTANCE = 0.1
#: command amplitude (std) the ranges of the drive limit, friction and encoder refer to
AMPLITUDE = float(np.sqrt(0.2))


def log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def draw_servo(rng: np.random.Generator) -> RealServoParams:
    """Ra 2-5 ohm, La 1-20 mH, Km 0.03-0.08, J 0.3-1 g m^2, F 0.5-3 mN m s, K2 0.15-0.45,
    K3 0.6-1.6; Coulomb friction that holds against a position error of 0.003-0.03 rad;
    a drive limit of K3 times 0.6-1.5 x (2 A) [V], so larger steps saturate; 1024-16384
    counts per revolution."""
    Ra, Km, K3 = rng.uniform(2.0, 5.0), rng.uniform(0.03, 0.08), rng.uniform(0.6, 1.6)
    return RealServoParams(
        Ra=Ra, La=log_uniform(rng, 1e-3, 2e-2), Km=Km, J=log_uniform(rng, 3e-4, 1e-3),
        F=log_uniform(rng, 5e-4, 3e-3), Tc=log_uniform(rng, 0.003, 0.03) * K3 * Km / Ra,
        K2=rng.uniform(0.15, 0.45), K3=K3, Vmax=K3 * rng.uniform(0.6, 1.5) * 2 * AMPLITUDE,
        counts=float(2 ** rng.integers(10, 15)))


def draw_msd(rng: np.random.Generator) -> RealMsdParams:
    """m 0.5-2 kg, k 20-80 N/m, damping ratio 0.1-0.4, actuator lag 3-30 ms; Coulomb
    friction 0.02-0.1 A, force limit 1.5-3 A (A = the command std, N); a resolution of
    0.1-1 % of the static deflection A / k."""
    m, k = log_uniform(rng, 0.5, 2.0), log_uniform(rng, 20.0, 80.0)
    return RealMsdParams(
        m=m, c=2 * rng.uniform(0.1, 0.4) * np.sqrt(k * m), k=k, tau=log_uniform(rng, 3e-3, 3e-2),
        Fc=rng.uniform(0.02, 0.1) * AMPLITUDE, Fmax=rng.uniform(1.5, 3.0) * AMPLITUDE,
        counts=k / (AMPLITUDE * log_uniform(rng, 1e-3, 1e-2)))


DRAW = {"servo": draw_servo, "msd": draw_msd}


def acceptable(p, sample_time: float) -> bool:
    """The linearised plant is stable, its slowest time constant 0.05-5 s, every damping
    ratio >= 0.05 and its two slowest poles well inside the logging bandwidth (|s| Ts < 1)."""
    A, _, _ = p.linearised().state_space()
    s = np.linalg.eigvals(A)
    if not np.all(s.real < 0):
        return False
    zeta = -s.real / np.abs(s)
    slow = 1 / np.min(-s.real)
    dominant = s[np.argsort(np.abs(s))[:2]]
    return bool(0.05 <= slow <= 5.0 and zeta.min() >= 0.05 and np.abs(dominant).max() * sample_time < 1.0)


def draw_plant(plant: str, rng: np.random.Generator, sample_time: float):
    """A random acceptable plant of family ``plant`` ("servo" or "msd")."""
    for _ in range(1000):
        p = DRAW[plant](rng)
        if acceptable(p, sample_time):
            return p
    raise RuntimeError(f"no acceptable {plant} drawn in 1000 tries")  # the ranges are wrong


def frequency_response(p, sample_time: float, n: int = 200) -> np.ndarray:
    """(n,) complex: the linearised plant's discrete response at 0.01-1 x Nyquist (log grid)."""
    Ad, Bd, C = discretise(p.linearised(), sample_time)
    w = np.logspace(-2, 0, n) * np.pi / sample_time
    z = np.exp(1j * w * sample_time)
    eye = np.eye(Ad.shape[0])
    return np.array([(C @ np.linalg.solve(zk * eye - Ad, Bd))[0, 0] for zk in z])


def distance(a, b, sample_time: float) -> float:
    """RMS difference of the linearised responses over the RMS of ``a``'s (log grid)."""
    ha, hb = frequency_response(a, sample_time), frequency_response(b, sample_time)
    return float(np.sqrt(np.mean(np.abs(hb - ha) ** 2) / np.mean(np.abs(ha) ** 2)))


def draw_fault(plant: str, rng: np.random.Generator) -> tuple[str, float]:
    """(parameter, factor): one of ``FAULTABLE[plant]`` and a factor from ``FACTORS``."""
    low, high = FACTORS[rng.integers(2)]
    factor = float(f"{rng.uniform(low, high):.3g}")  # as its name says, so the name parses back
    return FAULTABLE[plant][rng.integers(len(FAULTABLE[plant]))], factor


def fault_name(key: str, factor: float) -> str:
    """``J*2.37``: the schedule syntax for this fault (``faults.resolve_condition``)."""
    return f"{key}*{factor:g}"


def draw_faults(plant: str, base, rng: np.random.Generator, sample_time: float, count: int = 3) -> list[Condition]:
    """``count`` faults of ``base``, each a Condition of duration 0 named like ``J*2.37`` with
    its absolute override, visible (``MIN_DISTANCE``) from nominal and from each other."""
    chosen = [base]
    faults = []
    for _ in range(count):
        for _ in range(1000):
            key, factor = draw_fault(plant, rng)
            p = base.with_overrides({key: getattr(base, key) * factor})
            if acceptable(p, sample_time) and all(distance(q, p, sample_time) >= MIN_DISTANCE for q in chosen):
                break
        else:
            raise RuntimeError(f"no visible {plant} fault drawn in 1000 tries")
        chosen.append(p)
        faults.append(Condition(fault_name(key, factor), ((key, getattr(p, key)),), 0.0))
    return faults


def random_schedule(plant: str, base, rng: np.random.Generator, sample_time: float,
                    seconds: float) -> list[Condition]:
    """nominal, f1, f2, nominal, f3, f1 (three drawn faults), each ``seconds`` long (the
    order of bench/accuracy.py)."""
    f1, f2, f3 = (Condition(c.name, c.overrides, seconds) for c in draw_faults(plant, base, rng, sample_time))
    nominal = Condition("nominal", (), seconds)
    return [nominal, f1, f2, nominal, f3, f1]
