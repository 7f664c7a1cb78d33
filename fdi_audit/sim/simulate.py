"""Run a fault schedule through the servo and return data plus ground truth."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter, lfiltic

from fdi_audit.errors import ConfigError, ScheduleError
from fdi_audit.sim.faults import Condition
from fdi_audit.sim.prbs import prbs
from fdi_audit.sim.discrete import discretise, true_arx
from fdi_audit.sim.servo import ServoParams


@dataclass
class SimResult:
    """Simulated log. ``t``, ``u``, ``y``: shape (n,), seconds / rad. ``condition``: shape (n,)
    int index into ``names``. ``truth`` is the JSON-ready ground truth."""

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    condition: np.ndarray
    names: list[str]
    truth: dict = field(default_factory=dict)


def replace_inputs(u: np.ndarray, schedule: list[Condition], counts: list[int], sample_time: float,
                   operating_point: float, variance: float) -> None:
    """Overwrite, in place, the PRBS ``u`` (n,) of the items whose input is "hold" (the
    value before the item, the operating point at the start) or "sine=PERIOD" (a sinusoid
    about the operating point with the PRBS's variance, phase 0 at the item's start)."""
    k = 0
    for c, count in zip(schedule, counts):
        if c.input == "hold":
            u[k:k + count] = u[k - 1] if k else operating_point
        elif c.input.startswith("sine="):
            period = float(c.input.partition("=")[2])
            phase = 2 * np.pi * np.arange(count) * sample_time / period
            u[k:k + count] = operating_point + np.sqrt(2 * variance) * np.sin(phase)
        k += count


#: the most samples one simulation makes (80 MB per array)
MAX_SAMPLES = 10_000_000
UNUSABLE = ("the plant cannot be simulated with these parameters ({}); check the --set and schedule "
            "parameters (masses, inertias, resistances > 0) and --sample-time")


def check_number(option: str, value: float | None, low: float | None = None, *, above: bool = False) -> None:
    """Refuse a number option that is NaN, infinite or below ``low`` (``above``: or equal)."""
    if value is None:
        return
    if not math.isfinite(value) or (low is not None and (value <= low if above else value < low)):
        limit = "" if low is None else f" {'>' if above else '>='} {low:g}"
        raise ConfigError(f"{option} {value:g}: pass a finite number{limit}")


def check_request(schedule: list[Condition], seed: int, sample_time: float, snr_db, noise_std,
                  equation_noise_std: float, operating_point: float, base) -> None:
    """Refuse what ``simulate`` would ignore or crash on: NaN or negative options, non-finite
    plant parameters, an empty schedule or one of more than MAX_SAMPLES samples."""
    if seed < 0:
        raise ConfigError(f"--seed {seed}: pass a whole number >= 0")
    check_number("--snr", snr_db)
    check_number("--noise-std", noise_std, 0)
    check_number("--equation-noise", equation_noise_std, 0)
    check_number("--sample-time", sample_time, 0, above=True)
    check_number("--operating-point", operating_point)
    if snr_db is not None and noise_std is not None:
        raise ScheduleError("give the measurement noise as --snr or as --noise-std, not both")
    if not schedule:
        raise ScheduleError("the schedule is empty; give e.g. nominal:30")
    for key, value in [*vars(base).items(), *(kv for c in schedule for kv in c.overrides)]:
        if isinstance(value, float) and not math.isfinite(value):
            raise ScheduleError(f"plant parameter {key}={value}: pass a finite number")
    seconds = sum(c.duration for c in schedule)
    if not seconds / sample_time <= MAX_SAMPLES:
        raise ScheduleError(f"the schedule ({seconds:g} s at a sample time of {sample_time:g} s) makes "
                            f"{seconds / sample_time:.3g} samples, more than {MAX_SAMPLES}; shorten it "
                            "or pass a longer --sample-time")


def simulate(schedule: list[Condition], *, seed: int = 0, sample_time: float = 0.02,
             snr_db: float | None = None, noise_std: float | None = None,
             equation_noise_std: float = 0.0, operating_point: float = 0.0,
             prbs_variance: float = 0.2, prbs_clock: int = 5,
             base=ServoParams()) -> SimResult:
    """Simulate ``schedule`` with exact ZOH steps; the state carries across condition switches.

    ``base``: the plant's nominal parameters (ServoParams, MassSpringDamperParams, ...).

    Measurement noise on y is white Gaussian, given as ``snr_db`` (std of the clean output
    about its mean over std of noise) or as ``noise_std`` [rad]. ``equation_noise_std`` adds a
    white equation error e(t) to the ARX equation of each condition (1/A(z) filtered).
    Options and parameters are checked first (``check_request``); a plant that cannot be
    simulated (e.g. J = 0) raises ScheduleError."""
    check_request(schedule, seed, sample_time, snr_db, noise_std, equation_noise_std, operating_point, base)
    try:
        with np.errstate(all="ignore"):  # an overflow ends in the check below, not in stray warnings
            result = _simulate(schedule, seed, sample_time, snr_db, noise_std, equation_noise_std,
                               operating_point, prbs_variance, prbs_clock, base)
    except (ArithmeticError, np.linalg.LinAlgError) as err:  # e.g. J=0 divides by zero
        raise ScheduleError(UNUSABLE.format(f"{type(err).__name__}: {err}")) from None
    if not (np.isfinite(result.y).all() and np.isfinite(result.u).all()):
        raise ScheduleError(UNUSABLE.format("the output is not finite"))
    return result


def _simulate(schedule, seed, sample_time, snr_db, noise_std, equation_noise_std, operating_point,
              prbs_variance, prbs_clock, base) -> SimResult:
    rng = np.random.default_rng(seed)
    counts = [max(1, int(round(c.duration / sample_time))) for c in schedule]
    n = sum(counts)
    u = operating_point + prbs(n, rng, prbs_variance, prbs_clock)
    replace_inputs(u, schedule, counts, sample_time, operating_point, prbs_variance)
    psi = np.empty(n)
    cond = np.empty(n, dtype=np.int64)
    names: list[str] = []
    conditions: dict[str, dict] = {}
    x = None
    k = 0
    w_state = None
    eq_noise = np.zeros(n)
    for c, count in zip(schedule, counts):
        params = base.with_overrides(dict(c.overrides))
        Ad, Bd, C = discretise(params, sample_time)
        if x is None:
            x = np.zeros(Ad.shape[0])
            x[0] = operating_point  # at rest at the operating point
        if x.shape[0] != Ad.shape[0]:
            raise ScheduleError("La must be zero in every condition or in none")
        if c.name not in conditions:
            names.append(c.name)
            conditions[c.name] = {"params": params.as_dict(),
                                  "arx": true_arx(params, sample_time)}
        idx = names.index(c.name)
        for j in range(count):
            psi[k + j] = C[0] @ x
            x = Ad @ x + Bd[:, 0] * u[k + j]
        if equation_noise_std > 0:
            a = np.array(conditions[c.name]["arx"]["theta"][: Ad.shape[0]])
            den = np.concatenate([[1.0], -a])
            e = rng.normal(0.0, equation_noise_std, count)
            zi = np.zeros(len(den) - 1) if w_state is None else lfiltic([1.0], den, w_state[::-1])
            eq_noise[k:k + count], _ = lfilter([1.0], den, e, zi=zi)
            w_state = eq_noise[max(0, k + count - (len(den) - 1)):k + count]
        cond[k:k + count] = idx
        k += count
    clean = psi + eq_noise
    if snr_db is not None:
        noise_std = float(np.std(clean)) / 10 ** (snr_db / 20)
    noise_std = float(noise_std or 0.0)
    y = clean + rng.normal(0.0, noise_std, n) if noise_std > 0 else clean
    t = np.arange(n) * sample_time
    segments = []
    start = 0
    for c, count in zip(schedule, counts):
        segments.append({"condition": c.name, "input": c.input, "start": start, "end": start + count,
                         "t_start": start * sample_time, "t_end": (start + count) * sample_time})
        start += count
    truth = {
        "schema": "fdi-audit/truth-1",
        "seed": seed, "sample_time": sample_time, "samples": n,
        "snr_db": snr_db, "noise_std": noise_std, "equation_noise_std": equation_noise_std,
        "operating_point": operating_point, "prbs_variance": prbs_variance,
        "prbs_clock": prbs_clock,
        "segments": segments,
        "conditions": conditions,
    }
    return SimResult(t, u, y, cond, names, truth)
