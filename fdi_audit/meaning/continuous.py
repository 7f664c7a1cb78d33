"""ARX cluster means as continuous-time models: the inverse of the zero-order hold (d2c).

A cluster's theta = [a1..a_na, b1..b_nb] (paper signs) with dead time nk >= 1 samples is

    G(z) = z^-(nk-1) * (b1 z^(n-1) + ... + b_nb z^(n-nb)) / (z^n - a1 z^(n-1) - ... - a_na z^(n-na)),

n = max(na, nb). Its ZOH equivalent is found in modal form: with discrete poles lambda_i and
residues rho_i of the rational part, the matrix logarithm of the companion matrix maps
lambda_i to s_i = ln(lambda_i) / Ts (principal branch), and a continuous mode r / (s - s_i)
sampled through a ZOH is (r / s_i)(e^(s_i Ts) - 1) / (z - e^(s_i Ts)), so
r_i = rho_i s_i / (lambda_i - 1). The dead time (nk - 1) Ts is kept as a pure delay.

A discrete pole on the negative real axis or at z = 0 (e.g. na < nb) has no real ZOH
equivalent; a pole at z = 1 is an integrator, which has no residue of this form. Both are
reported (``NoZohEquivalent``), never approximated. Everything is vectorised over a leading
axis of models (the sampled draws of ``uncertainty``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: a discrete pole this close to the negative real axis (|imag| / |lambda|) counts as on it
REAL_AXIS = 1e-9
#: |lambda| below this is a pole at z = 0 (infinitely fast: no ZOH equivalent)
AT_ORIGIN = 1e-9
#: |lambda - 1| below this is an integrator
AT_ONE = 1e-9
#: a modal basis this ill-conditioned (repeated poles) is not trusted
MAX_CONDITION = 1e10


class NoZohEquivalent(ValueError):
    """The discrete model has no continuous-time ZOH equivalent; the message says why."""


@dataclass(frozen=True)
class Structure:
    """ARX structure and sample time [s] of a system's clusters."""

    na: int
    nb: int
    nk: int
    sample_time: float

    @property
    def order(self) -> int:
        return max(self.na, self.nb)

    @property
    def delay(self) -> float:
        """Pure delay [s] besides the one sample every ZOH model has."""
        return (self.nk - 1) * self.sample_time


@dataclass(frozen=True)
class Continuous:
    """Continuous-time models in modal form, K of them: poles (K, n) and residues (K, n),
    complex [1/s], G(s) = e^(-s delay) sum_i r_i / (s - p_i). ``valid`` (K,) bool: False
    where the draw has no ZOH equivalent (its poles and residues are NaN); ``why`` (K,)
    the reason, "" where valid."""

    poles: np.ndarray
    residues: np.ndarray
    delay: float
    valid: np.ndarray
    why: np.ndarray

    def dc_gain(self) -> np.ndarray:
        """(K,) G(0) = -sum r_i / p_i (inf-free: an unstable model's too)."""
        return np.real(-np.sum(self.residues / self.poles, axis=-1))

    def response(self, w: np.ndarray) -> np.ndarray:
        """Frequency response G(j w), w (K, F) or (F,) [rad/s] -> (K, F) complex."""
        w = np.broadcast_to(w, (len(self.poles), np.shape(w)[-1]))
        jw = 1j * w[..., None]
        return np.sum(self.residues[:, None, :] / (jw - self.poles[:, None, :]), axis=-1) * np.exp(-jw[..., 0] * self.delay)

    def step(self, t: np.ndarray) -> np.ndarray:
        """Unit step response at times t (K, T) or (T,) [s] -> (K, T)."""
        t = np.broadcast_to(t, (len(self.poles), np.shape(t)[-1])) - self.delay
        tt = np.maximum(t, 0.0)[..., None]
        y = np.sum((self.residues / self.poles)[:, None, :] * np.expm1(self.poles[:, None, :] * tt), axis=-1)
        return np.where(t >= 0, np.real(y), 0.0)


def discrete_polynomials(thetas: np.ndarray, s: Structure) -> tuple[np.ndarray, np.ndarray]:
    """Numerators (K, n) and monic denominators (K, n + 1) in powers of z (highest first)
    of the rational part of G(z), from thetas (K, na + nb)."""
    thetas = np.atleast_2d(np.asarray(thetas, float))
    n = s.order
    den = np.zeros((len(thetas), n + 1))
    den[:, 0] = 1.0
    den[:, 1:s.na + 1] = -thetas[:, :s.na]
    num = np.zeros((len(thetas), n))
    num[:, :s.nb] = thetas[:, s.na:]
    return num, den


def to_continuous(thetas: np.ndarray, s: Structure) -> Continuous:
    """The ZOH-equivalent continuous models of thetas (K, d) (or (d,): K = 1)."""
    if s.nk < 1:
        raise NoZohEquivalent("nk = 0 (direct feedthrough): a ZOH model always delays one sample")
    num, den = discrete_polynomials(thetas, s)
    k, n = num.shape
    companion = np.zeros((k, n, n))
    companion[:, 0, :] = -den[:, 1:]
    companion[:, 1:, :-1] = np.eye(n - 1)
    with np.errstate(all="ignore"):
        lam = np.linalg.eigvals(companion) if n else np.zeros((k, 0), complex)
        why = np.full(k, "", dtype=object)
        origin = (np.abs(lam) < AT_ORIGIN).any(axis=1)
        negative = ((np.abs(lam.imag) <= REAL_AXIS * np.abs(lam)) & (lam.real < 0)).any(axis=1)
        one = (np.abs(lam - 1) < AT_ONE).any(axis=1)
        # residues of num/den at each pole: num(lambda) / den'(lambda)
        dden = den[:, :-1] * np.arange(n, 0, -1)
        rho = poly_at(num, lam) / poly_at(dden, lam)
        sc = np.log(lam.astype(complex)) / s.sample_time
        r = rho * sc / (lam - 1)
        # repeated poles: the modal form breaks down (partial fractions need higher powers)
        gaps = np.abs(lam[:, :, None] - lam[:, None, :]) + np.eye(n) * np.inf
        repeated = (gaps.min(axis=(1, 2)) < 1e-7 * np.maximum(1, np.abs(lam).max(axis=1))) if n > 1 else np.zeros(k, bool)
    why[repeated] = "repeated discrete poles (the modal form does not hold)"
    why[one] = "a pole at z = 1 (an integrator)"
    why[negative] = "a pole on the negative real axis of z (no real ZOH equivalent)"
    why[origin] = "a pole at z = 0 (no ZOH equivalent; na < nb or an infinitely fast mode)"
    valid = why == ""
    sc = np.where(valid[:, None], sc, np.nan)
    r = np.where(valid[:, None], r, np.nan)
    order = np.lexsort((sc.imag, np.abs(sc)), axis=-1) if n else np.zeros((k, 0), int)
    sc = np.take_along_axis(sc, order, axis=-1)
    r = np.take_along_axis(r, order, axis=-1)
    return Continuous(sc, r, s.delay, valid, why)


def poly_at(coef: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Polynomials coef (K, m) (highest power first) at x (K, n) -> (K, n), by Horner."""
    out = np.zeros(x.shape, complex)
    for j in range(coef.shape[1]):
        out = out * x + coef[:, j:j + 1]
    return out


def continuous_tf(model: Continuous, i: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator (highest power first, real) of model i's rational part."""
    from scipy.signal import invres

    if not model.valid[i]:
        raise NoZohEquivalent(model.why[i])
    b, a = invres(model.residues[i], model.poles[i], [])
    return np.real(b), np.real(a)
