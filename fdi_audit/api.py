"""The library API: what the CLI, the bench and a Dask worker call.

    from fdi_audit import Config, analyze, read_log

    result = analyze("run.mcap", input="/cmd:data", output="/pos:data")   # nothing persisted
    result = analyze(["a.csv", "b.csv"], registry="fdi-registry.sqlite", system="bench")
    for log in result.logs:
        for s in log.segments:
            print(s.kind, s.start, s.end, s.cluster)     # sample indices [start, end)

Results: ``AnalysisResult`` (``logs``: one ``LogResult`` per path, in order; ``clusters``:
``ClusterState`` with ``mean`` (d,), ``covariance`` (d, d), ``count``, ``label``; ``model``:
how the structure was got, ``analysis.structure.ModelChoice``), d = na + nb. With
``Config(model=ModelConfig(auto=True))`` the structure is chosen from the head of the first
log (``stage1.structure``), or is the registry system's."""

from __future__ import annotations

import os
from typing import Callable, Iterable

from fdi_audit.analysis import AnalysisResult, Selectors
from fdi_audit.analysis import analyze as analyze_logs
from fdi_audit.config import Config
from fdi_audit.registry import Registry
from fdi_audit.registry.persist import analyze_with_registry


def analyze(paths: str | os.PathLike | Iterable[str | os.PathLike], config: Config | None = None, *,
            registry: Registry | str | None = None, system: str = "default", time: str | None = "t",
            input: str = "u", output: str = "y", time_unit: str = "s", sample_time: float | None = None,
            force: bool = False, keep_samples: bool = False, trace_every: int | None = 0,
            progress: Callable[[str], None] | None = None) -> AnalysisResult:
    """Analyse the logs at ``paths`` (CSV or MCAP) in order with ``config`` (default:
    ``Config()``, the default preset); they share their clusters.

    ``registry``: None analyses from no known cluster and stores nothing; a ``Registry``,
    a file path or a SQLAlchemy URL starts from the clusters ``system`` has learned there
    and stores the runs (a log stored before is reported from the registry unless
    ``force``). ``time``, ``input``, ``output``: the columns (CSV) or ``TOPIC:FIELD`` (MCAP)
    of the signals; ``time_unit``: s, ms, us or ns; ``sample_time`` [s]: rows taken as
    uniformly sampled. ``keep_samples``: keep each log's t, u, y arrays (``LogData``);
    ``trace_every``: keep stage 1's per-sample trace in ``LogResult.trace`` (plots), one
    point every that many samples; None: at most 50 000 points a log (needs keep_samples);
    ``progress(path)`` is called as each log begins. Raises ``FdiAuditError`` subclasses
    with a message that says how to fix the input."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [os.fspath(p) for p in paths]
    config = Config() if config is None else config
    selectors = Selectors(time, input, output, time_unit, sample_time)
    if registry is None:
        return analyze_logs(paths, config, selectors, progress=progress, arrays=keep_samples, trace_every=trace_every)
    if isinstance(registry, Registry):
        return analyze_with_registry(paths, config, registry, system, selectors, force, progress, keep_samples,
                                     trace_every)
    with Registry(os.fspath(registry)) as reg:
        return analyze_with_registry(paths, config, reg, system, selectors, force, progress, keep_samples,
                                     trace_every)
