"""Commands in continuous time: PRBS, steps of random level and hold, ramps, sine sweeps,
long holds, and mixtures of them in blocks.

A command is a function of time [s] (``Command.__call__``), so it changes at its own
instants, not on any logging grid. ``amplitude`` A sets the spread: levels are uniform in
+-sqrt(3) A, the PRBS is +-A and the sweep's amplitude sqrt(2) A (variance A^2 each).
``scale`` stretches every duration (1 for the servo at 0.02 s; the sample time / 0.02 s
in general), so the commands suit each plant's speed."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fdi_audit.sim.prbs import prbs

#: the ``kind``s ``make_command`` takes; "hold" only inside "mixed" (a log of one level
#: excites nothing)
KINDS = ("prbs", "steps", "ramps", "sweep", "mixed")
BLOCK_KINDS = ("prbs", "steps", "ramps", "sweep", "hold")


@dataclass(frozen=True)
class Piecewise:
    """Values ``levels`` (k,) on [edges[i], edges[i + 1]) (edges (k + 1,), local time [s]);
    ``linear``: interpolate between knots (edges, levels both (k,)) instead of holding."""

    edges: np.ndarray
    levels: np.ndarray
    linear: bool = False

    def __call__(self, t: np.ndarray) -> np.ndarray:
        if self.linear:
            return np.interp(t, self.edges, self.levels)
        i = np.clip(np.searchsorted(self.edges, t, side="right") - 1, 0, len(self.levels) - 1)
        return self.levels[i]


@dataclass(frozen=True)
class Sweep:
    """Logarithmic sine sweep from f0 to f1 [Hz] over ``period`` [s], repeated; amplitude ``a``."""

    f0: float
    f1: float
    period: float
    a: float

    def __call__(self, t: np.ndarray) -> np.ndarray:
        tau = np.mod(t, self.period)
        k = np.log(self.f1 / self.f0) / self.period
        return self.a * np.sin(2 * np.pi * self.f0 * np.expm1(k * tau) / k)


@dataclass
class Command:
    """Blocks (start [s], end [s], kind, piece) in order, plus ``offset`` (the operating
    point). Evaluates at any times (t (m,) [s] -> (m,))."""

    blocks: list = field(default_factory=list)
    offset: float = 0.0

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.full(t.shape, self.offset)
        starts = np.array([b[0] for b in self.blocks])
        which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.blocks) - 1)
        for i, (start, _, _, piece) in enumerate(self.blocks):
            mask = which == i
            out[mask] += piece(t[mask] - start)
        return out

    @property
    def kinds(self) -> list[str]:
        return [b[2] for b in self.blocks]


def levels(rng: np.random.Generator, k: int, amplitude: float) -> np.ndarray:
    return rng.uniform(-np.sqrt(3) * amplitude, np.sqrt(3) * amplitude, k)


def holds(rng: np.random.Generator, duration: float, low: float, high: float) -> np.ndarray:
    """Edges 0 = e0 < e1 < ... >= duration, gaps log-uniform in [low, high] [s]."""
    gaps = []
    while sum(gaps) < duration:
        gaps.append(float(np.exp(rng.uniform(np.log(low), np.log(high)))))
    return np.concatenate([[0.0], np.cumsum(gaps)])


def block(kind: str, rng: np.random.Generator, duration: float, amplitude: float, scale: float,
          sample_time: float):
    """One piece of ``kind`` (``BLOCK_KINDS``) lasting ``duration`` [s], in local time."""
    if kind == "prbs":
        bit = 5 * sample_time  # the discrete PRBS's clock
        phase = rng.uniform(0.0, bit)  # its edges fall between logging instants
        nbit = int(np.ceil((duration - phase) / bit)) + 1
        values = prbs(nbit, rng, amplitude ** 2, clock=1)
        edges = np.concatenate([[0.0], phase + bit * np.arange(nbit)])
        return Piecewise(edges, np.concatenate([[values[-1]], values]))
    if kind == "steps":
        edges = holds(rng, duration, 0.3 * scale, 4.0 * scale)
        return Piecewise(edges, levels(rng, len(edges) - 1, amplitude))
    if kind == "ramps":
        ramp = holds(rng, duration, 0.5 * scale, 3.0 * scale)
        knots = [0.0]
        for a, b in zip(ramp[:-1], ramp[1:]):  # ramp over [a, b), then hold a part of it
            knots += [a + (b - a) * rng.uniform(0.3, 1.0), b]
        values = levels(rng, len(ramp), amplitude)
        v = [values[0]] + [x for pair in zip(values[1:], values[1:]) for x in pair]
        return Piecewise(np.array(knots), np.array(v), linear=True)
    if kind == "sweep":
        f1 = 1.0 / (20 * sample_time)
        return Sweep(f1 / 50, f1, rng.uniform(10.0, 30.0) * scale, np.sqrt(2) * amplitude)
    if kind == "hold":
        return Piecewise(np.array([0.0]), levels(rng, 1, amplitude))
    raise ValueError(f"unknown command block {kind!r}; use one of {', '.join(BLOCK_KINDS)}")


def make_command(kind: str, duration: float, rng: np.random.Generator, *, amplitude: float,
                 sample_time: float, offset: float = 0.0) -> Command:
    """A command of ``kind`` (``KINDS``) over [0, duration] s. "mixed": blocks of 5-15 s
    (times ``scale``), each of a kind drawn from ``BLOCK_KINDS``; the others: one block."""
    if kind not in KINDS:
        raise ValueError(f"unknown command {kind!r}; use one of {', '.join(KINDS)}")
    scale = sample_time / 0.02
    if kind != "mixed":
        return Command([(0.0, duration, kind, block(kind, rng, duration, amplitude, scale, sample_time))], offset)
    blocks, start = [], 0.0
    while start < duration:
        length = rng.uniform(5.0, 15.0) * scale
        k = BLOCK_KINDS[rng.integers(len(BLOCK_KINDS))]
        blocks.append((start, start + length, k, block(k, rng, length, amplitude, scale, sample_time)))
        start += length
    return Command(blocks, offset)
