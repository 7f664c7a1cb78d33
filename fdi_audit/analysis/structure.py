"""The model structure of an analysis (``[model] auto``, ``--model auto``): chosen from the
head of the first log (``stage1.structure``) before stage 1 starts, or the registry
system's, or as configured. The head is read alone and the read stops there: at most
``stage1.structure.head_samples(N)`` samples of the first gap-free piece, so a log of any
length costs one head's reading more (an MCAP whose input and output have their own
timestamps is read once through before it is aligned, as analyze does)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from fdi_audit.analysis.selectors import Selectors, read_args
from fdi_audit.config import Config
from fdi_audit.logs import stream_log
from fdi_audit.stage1.structure import StructureChoice, choose_structure, head_samples


@dataclass(frozen=True)
class ModelChoice:
    """How the analysis got its (``na``, ``nb``, ``nk``): ``source`` "configured", "data"
    (chosen from the head of ``path``: ``choice``) or "system" (the registry ``system``'s,
    which its clusters and runs use)."""

    na: int
    nb: int
    nk: int
    source: str
    path: str | None = None
    system: str | None = None
    choice: StructureChoice | None = None

    def as_dict(self, sample_time: float | None) -> dict:
        """JSON-ready; the choice's stretch in seconds at ``sample_time`` [s] (the log's)."""
        out = {"na": self.na, "nb": self.nb, "nk": self.nk, "source": self.source, "path": self.path,
               "system": self.system}
        out["choice"] = None if self.choice is None else self.choice.as_dict(sample_time or float("nan"))
        return out

    def line(self, sample_time: float | None = None) -> str:
        """One line for the summary, e.g. 'model: ARX(3, 2, 1) chosen from the first 1200
        samples (24 s) of run.csv by ...'."""
        arx = f"ARX({self.na}, {self.nb}, {self.nk})"
        if self.source == "system":
            return (f"model: {arx} of system {self.system!r} in the registry (its clusters and runs use it; "
                    f"--system NAME chooses afresh)")
        if self.source == "configured" or self.choice is None:
            return f"model: {arx} as configured"
        c = self.choice
        span = f" ({(c.end - c.start) * sample_time:.3g} s)" if sample_time else ""
        runner = next((t for t in c.table[1:] if math.isfinite(t.score)), None)
        second = "" if runner is None or c.table[0].score <= 0 else (
            f"; next ARX({runner.na}, {runner.nb}, {runner.nk}) at {runner.score / c.table[0].score:.3g} x its score")
        return (f"model: {arx} chosen from the first {c.end - c.start} samples{span} of {self.path} "
                f"({c.criterion}{second})")


class _Enough(Exception):
    """The head is complete: stop reading the log."""


class HeadSink:
    """A sink (``logs.align``) that keeps the first ``limit`` samples of the first piece,
    then stops the read by raising ``_Enough``."""

    def __init__(self, limit: int):
        self.limit = limit
        self.u: list[np.ndarray] = []
        self.y: list[np.ndarray] = []
        self.n = 0

    def start_piece(self, start: int) -> None:
        if self.n:  # a second piece: the head is the first one
            raise _Enough

    def feed(self, u, y) -> None:
        take = min(len(y), self.limit - self.n)
        self.u.append(np.array(u[:take], float))
        self.y.append(np.array(y[:take], float))
        self.n += take
        if self.n >= self.limit:
            raise _Enough

    def end_piece(self) -> None:
        raise _Enough

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        join = lambda parts: np.concatenate(parts) if parts else np.empty(0)  # noqa: E731
        return join(self.u), join(self.y)


def read_head(path: str, selectors: Selectors, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """u, y (m,), m <= ``samples``: the start of the first gap-free piece of the log."""
    sinks: list[HeadSink] = []

    def sink() -> HeadSink:
        sinks.append(HeadSink(samples))
        return sinks[-1]

    try:
        stream_log(path, sink, **read_args(selectors))
    except _Enough:
        pass
    return sinks[-1].arrays()


def resolve_model(paths: list[str], config: Config, selectors: Selectors,
                  system: tuple[str, int, int, int] | None = None) -> tuple[Config, ModelChoice]:
    """(the config with its structure settled, how). Not ``[model] auto``: as configured.
    ``system`` (name, na, nb, nk): the registry system the logs go to, whose structure wins.
    Else chosen from the head of ``paths[0]`` (raises ``StructureError`` when the head cannot
    tell: too short or not excited); all the logs share it."""
    m = config.model
    if not m.auto or not paths:
        return config, ModelChoice(m.na, m.nb, m.nk, "configured")
    if system is not None:
        name, na, nb, nk = system
        return replace(config, model=replace(m, na=na, nb=nb, nk=nk)), ModelChoice(na, nb, nk, "system", system=name)
    u, y = read_head(paths[0], selectors, head_samples(config.detection.window))
    choice = choose_structure(u, y, where=f"the head of {paths[0]}")
    chosen = replace(config, model=replace(m, na=choice.na, nb=choice.nb, nk=choice.nk))
    return chosen, ModelChoice(choice.na, choice.nb, choice.nk, "data", path=paths[0], choice=choice)
