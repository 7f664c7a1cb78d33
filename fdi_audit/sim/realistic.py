"""Logs shaped like real recordings: a ``physical`` plant integrated in continuous time
(``continuous``) under an operational command (``commands``), logged on a jittered clock
that drops samples (``clock``), through an encoder.

Deterministic from the seed. The plant may be drawn at random too (``random_setup``,
its own random stream, so the plant does not depend on the command or the clock)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from fdi_audit.errors import ConfigError, ScheduleError
from fdi_audit.sim.clock import sample_instants
from fdi_audit.sim.commands import KINDS, make_command
from fdi_audit.sim.continuous import integrate
from fdi_audit.sim.discrete import true_arx
from fdi_audit.sim.faults import Condition, Plant
from fdi_audit.sim.physical import RealMsdParams, RealServoParams
from fdi_audit.sim.random_plants import AMPLITUDE, draw_plant, random_schedule
from fdi_audit.sim.servo import SERVO_ALIASES, SERVO_FAULTS
from fdi_audit.sim.msd import MSD_FAULTS
from fdi_audit.sim.simulate import MAX_SAMPLES, UNUSABLE, SimResult, check_number

#: the plants of the continuous-time simulator: the named faults of the linear ones
REAL_PLANTS = {
    "servo": Plant("servo", RealServoParams(), SERVO_FAULTS, SERVO_ALIASES, 0.02),
    "msd": Plant("msd", RealMsdParams(), MSD_FAULTS, {}, 0.05),
}
#: the least internal steps per logging interval
MIN_RATE = 20
#: parameters that may be 0 (no friction, no speed feedback); the others must be > 0
MAY_BE_ZERO = ("Tc", "Fc", "F", "c", "K2")


def random_setup(plant: str, seed: int, seconds: float, sample_time: float | None = None):
    """(base parameters, schedule) of a random plant of family ``plant`` and three random
    faults in the order nominal, f1, f2, nominal, f3, f1, ``seconds`` each; from the random
    stream (seed, 1), apart from the simulation's."""
    ts = REAL_PLANTS[plant].sample_time if sample_time is None else sample_time
    rng = np.random.default_rng([seed, 1])
    base = draw_plant(plant, rng, ts)
    return base, random_schedule(plant, base, rng, ts, seconds)


def check_realistic(schedule, seed, sample_time, snr_db, noise_std, command, jitter, drop, internal_rate, base):
    """Refuse what ``simulate_realistic`` would ignore or crash on (one-line errors)."""
    if seed < 0:
        raise ConfigError(f"--seed {seed}: pass a whole number >= 0")
    check_number("--snr", snr_db)
    check_number("--noise-std", noise_std, 0)
    check_number("--sample-time", sample_time, 0, above=True)
    if snr_db is not None and noise_std is not None:
        raise ScheduleError("give the measurement noise as --snr or as --noise-std, not both")
    if command not in KINDS:
        raise ConfigError(f"--command {command!r}: use one of {', '.join(KINDS)}")
    if not (math.isfinite(jitter) and 0 <= jitter <= 0.2):
        raise ConfigError(f"--jitter {jitter:g}: pass a fraction of the sample time in [0, 0.2] (e.g. 0.01)")
    if not (math.isfinite(drop) and 0 <= drop < 0.5):
        raise ConfigError(f"--drop {drop:g}: pass a fraction of samples in [0, 0.5) (e.g. 0.003)")
    if not internal_rate >= MIN_RATE:
        raise ConfigError(f"--internal-rate {internal_rate}: pass a whole number >= {MIN_RATE}")
    if not schedule:
        raise ScheduleError("the schedule is empty; give e.g. nominal:30")
    for key, value in [*vars(base).items(), *(kv for c in schedule for kv in c.overrides)]:
        if not (math.isfinite(value) and (value > 0 or key in MAY_BE_ZERO and value == 0)):
            raise ScheduleError(f"plant parameter {key}={value:g}: pass a finite number > 0")
    seconds = sum(c.duration for c in schedule)
    if not seconds / sample_time * internal_rate <= 20 * MAX_SAMPLES:
        raise ScheduleError(f"the schedule ({seconds:g} s at a sample time of {sample_time:g} s and "
                            f"{internal_rate} internal steps per sample) is too long; shorten it")


def simulate_realistic(schedule: list[Condition], *, seed: int = 0, sample_time: float = 0.02,
                       snr_db: float | None = None, noise_std: float | None = None,
                       operating_point: float = 0.0, command: str = "mixed",
                       amplitude: float = AMPLITUDE, jitter: float = 0.0, drop: float = 0.0,
                       internal_rate: int = 50, base=RealServoParams()) -> SimResult:
    """Simulate ``schedule`` (faults switch at the schedule's instants [s]) on ``base``.

    ``command``: one of ``commands.KINDS``, about ``operating_point`` with std ``amplitude``.
    ``internal_rate``: internal steps per logging interval (>= MIN_RATE). ``jitter``: clock
    jitter std / ``sample_time``; ``drop``: probability a sample is lost. Noise (``snr_db``
    on the clean output's std, or ``noise_std``) is added before the encoder quantises.
    Returns t (m,) [s] (the jittered instants), u the command and y the encoder reading
    at those instants, and the condition of every logged sample."""
    check_realistic(schedule, seed, sample_time, snr_db, noise_std, command, jitter, drop, internal_rate, base)
    try:
        with np.errstate(all="ignore"):
            result = _simulate(schedule, seed, sample_time, snr_db, noise_std, operating_point, command,
                               amplitude, jitter, drop, int(internal_rate), base)
    except (ArithmeticError, np.linalg.LinAlgError) as err:
        raise ScheduleError(UNUSABLE.format(f"{type(err).__name__}: {err}")) from None
    if not (np.isfinite(result.y).all() and np.isfinite(result.u).all()):
        raise ScheduleError(UNUSABLE.format("the output is not finite"))
    return result


def _simulate(schedule, seed, sample_time, snr_db, noise_std, operating_point, command, amplitude,
              jitter, drop, internal_rate, base) -> SimResult:
    rng = np.random.default_rng(seed)
    switches = np.concatenate([[0.0], np.cumsum([c.duration for c in schedule])])
    total = float(switches[-1])
    cmd = make_command(command, total, rng, amplitude=amplitude, sample_time=sample_time, offset=operating_point)
    step = sample_time / internal_rate
    bounds = np.round(switches / step).astype(np.int64)
    bounds[-1] += 1  # one instant past the end, to interpolate the last logged sample
    t_fine = np.arange(bounds[-1]) * step
    r_fine = cmd(t_fine)
    params = [base.with_overrides(dict(c.overrides)) for c in schedule]
    stretches = [(p, int(b - a)) for p, a, b in zip(params, bounds[:-1], bounds[1:])]
    pos_fine, _ = integrate(stretches, r_fine, step, params[0].rest(operating_point))

    t, dropped = sample_instants(total, sample_time, rng, jitter=jitter, drop=drop)
    clean = np.interp(t, t_fine, pos_fine)
    u = cmd(t)
    stretch = np.clip(np.searchsorted(switches, t, side="right") - 1, 0, len(schedule) - 1)
    names: list[str] = []
    conditions: dict[str, dict] = {}
    for c, p in zip(schedule, params):
        if c.name not in conditions:
            names.append(c.name)
            conditions[c.name] = {"params": p.as_dict(), "arx": true_arx(p.linearised(), sample_time)}
    cond = np.array([names.index(c.name) for c in schedule], dtype=np.int64)[stretch]
    if snr_db is not None:
        noise_std = float(np.std(clean)) / 10 ** (snr_db / 20)
    noise_std = float(noise_std or 0.0)
    measured = clean + rng.normal(0.0, noise_std, len(t)) if noise_std > 0 else clean
    resolution = np.array([p.resolution for p in params])[stretch]
    y = np.round(measured / resolution) * resolution

    segments = []
    for i, c in enumerate(schedule):
        idx = np.flatnonzero(stretch == i)
        if len(idx):
            segments.append({"condition": c.name, "input": command, "start": int(idx[0]), "end": int(idx[-1]) + 1,
                             "t_start": float(switches[i]), "t_end": float(switches[i + 1])})
    truth = {
        "schema": "fdi-audit/truth-1",
        "seed": seed, "sample_time": sample_time, "samples": len(t),
        "snr_db": snr_db, "noise_std": noise_std, "equation_noise_std": 0.0,
        "operating_point": operating_point,
        "segments": segments,
        "conditions": conditions,
        "simulator": {"kind": "continuous", "plant": type(base).__name__, "internal_rate": internal_rate,
                      "command": command, "command_amplitude": amplitude,
                      "command_blocks": [[float(a), float(b), k] for a, b, k, _ in cmd.blocks],
                      "jitter": jitter, "drop": drop, "dropped": dropped,
                      "note": "arx: the linearised plant's exact discretisation (no saturation, Coulomb "
                              "friction or quantisation), of the plant's order"},
    }
    return SimResult(t, u, y, cond, names, truth)


def real_plant(name: str, base=None) -> Plant:
    """The continuous-time simulator's plant ``name``, with ``base`` as its parameters if given."""
    from fdi_audit.sim.faults import get_plant

    get_plant(name)  # the same error for an unknown name
    plant = REAL_PLANTS[name]
    return plant if base is None else dataclasses.replace(plant, params=base)
