"""Audit a fleet's logs into a registry: stage 1 of every log as a task (``tasks``) on an
executor (``executors``: this process or a Dask cluster), results streaming back as they
finish; stage 2 and the writes on the client, in a deterministic order.

First every log is probed (its sha256 and start time, ``tasks.Probe``, in tasks of up to
``PROBES_A_TASK`` logs); a log whose content the system holds is not analysed again, so an
interrupted audit, run again, resumes. The rest are ordered by start time, then path, whatever the number of workers and
the order tasks finish in, and stored in that order as soon as the logs before them are
done, in write transactions of up to ``BATCH`` logs (``registry.persist.store``): the
registry ends as a sequential ``analyze`` of the same logs in that order leaves it, and the
client holds only the results that finished ahead of their turn. A log that fails is
reported with its one-line reason and the rest goes on; nothing of it reaches the
registry."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from time import perf_counter
from typing import Callable, Iterable

from fdi_audit.analysis import LogResult, Selectors
from fdi_audit.config import Config
from fdi_audit.errors import FdiAuditError
from fdi_audit.fleet.discover import discover
from fdi_audit.fleet.executors import executor
from fdi_audit.fleet.tasks import Failed, Probe, probe_logs, stage1_task
from fdi_audit.registry import Registry
from fdi_audit.registry import repository as repo
from fdi_audit.registry.persist import admit, check_names, settled_model, store
from fdi_audit.stage2 import ClusterState, Segment

#: logs per write transaction: a registry write costs milliseconds, a log's stage 2 less
BATCH = 64
#: logs per probe task at most
PROBES_A_TASK = 32


@dataclass
class LogOutcome:
    """How one log of an audit ended. ``status``: "analysed" (stored now as run
    ``run_id``), "stored" (its content was in the registry already: run ``run_id``, not
    analysed again), "failed" (``reason``: the one line that says why). ``segments``: how
    many its run has; ``clusters``: the ids of its converged segments (the segments
    themselves are in the registry: a fleet's would not fit in the client's memory)."""

    path: str
    status: str
    reason: str | None = None
    run_id: int | None = None
    samples: int = 0
    segments: int = 0
    clusters: tuple[int, ...] = ()

    @classmethod
    def of_run(cls, path: str, status: str, run_id: int, samples: int, segments: list[Segment]) -> "LogOutcome":
        seen = sorted({s.cluster for s in segments if s.kind == "converged" and s.cluster is not None})
        return cls(path, status, None, run_id, samples, len(segments), tuple(seen))


@dataclass
class Progress:
    """The audit so far, after each log of a ``phase`` ("probe": sha256 and start time;
    "stage1"): ``path`` and its ``status`` ("ok", "stored" or "failed"); ``done`` of the
    phase's ``total`` logs; ``failed``, ``stored`` (before) and ``committed`` (written by
    this audit) logs so far; ``samples`` analysed by stage 1; ``elapsed`` [s] since the
    audit began; ``workers``."""

    phase: str
    path: str | None
    status: str | None
    done: int
    total: int
    failed: int
    stored: int
    committed: int
    samples: int
    elapsed: float
    workers: int = 1

    @property
    def remaining(self) -> int:
        return self.total - self.done

    @property
    def samples_per_s(self) -> float:
        return self.samples / self.elapsed if self.elapsed > 0 else 0.0

    @property
    def logs_per_s(self) -> float:
        return self.done / self.elapsed if self.elapsed > 0 else 0.0


@dataclass
class AuditResult:
    """``logs``: one LogOutcome a log, analysed ones in the order stage 2 took them, then
    the ones stored before, then the failed; ``clusters``: the system's clusters at the
    end; ``new_clusters``: the ids founded by this audit; ``elapsed`` [s]; ``workers``."""

    logs: list[LogOutcome]
    clusters: list[ClusterState]
    new_clusters: set[int]
    elapsed: float
    workers: int
    registry: str
    system: str

    @property
    def failed(self) -> list[LogOutcome]:
        return [o for o in self.logs if o.status == "failed"]

    @property
    def samples(self) -> int:
        return sum(o.samples for o in self.logs if o.status == "analysed")

    @property
    def counts(self) -> dict[str, int]:
        """{"analysed", "stored", "failed": how many logs ended so}."""
        return {k: sum(o.status == k for o in self.logs) for k in ("analysed", "stored", "failed")}


class Tally:
    """The counts behind ``Progress``, reported to ``callback`` after each log."""

    def __init__(self, callback: Callable[[Progress], None] | None, workers: int):
        self.callback, self.workers = callback, workers
        self.began = perf_counter()
        self.failed = self.stored = self.committed = self.samples = 0

    def phase(self, name: str, total: int) -> None:
        self.name, self.total, self.done = name, total, 0

    def log(self, path: str, status: str, samples: int = 0) -> None:
        self.done += 1
        self.failed += status == "failed"
        self.stored += status == "stored"
        self.samples += samples
        if self.callback is not None:
            self.callback(Progress(self.name, path, status, self.done, self.total, self.failed, self.stored,
                                   self.committed, self.samples, perf_counter() - self.began, self.workers))


def audit(paths: Iterable, config: Config | None = None, *, registry: Registry | str | None = None,
          system: str = "default", scheduler: str | None = None, workers: int | None = None,
          time: str | None = "t", input: str = "u", output: str = "y", time_unit: str = "s",
          sample_time: float | None = None, force: bool = False, batch: int = BATCH,
          progress: Callable[[Progress], None] | None = None) -> AuditResult:
    """Audit the logs at ``paths`` (files, folders, glob patterns: ``discover``) into
    ``registry`` (a Registry, a path or a SQLAlchemy URL; None: the default location)
    under ``system``. ``scheduler``: None runs every task in this process; "local" starts a
    Dask LocalCluster of ``workers`` processes; else the address of a Dask scheduler.
    Selectors and ``force`` as ``api.analyze``; ``batch``: logs per write transaction at
    most; ``progress(Progress)`` is called after each log of each phase. Raises
    FdiAuditError only for what stops the whole audit (no logs, the registry, the
    scheduler): what was committed before stays."""
    files = discover(paths)
    config = Config() if config is None else config
    selectors = Selectors(time, input, output, time_unit, sample_time)
    if isinstance(registry, Registry):
        return audit_into(registry, files, config, selectors, system, scheduler, workers, force, batch, progress)
    with Registry(registry) as reg:
        return audit_into(reg, files, config, selectors, system, scheduler, workers, force, batch, progress)


def audit_into(reg: Registry, files: list[str], config: Config, selectors: Selectors, system: str,
               scheduler: str | None, workers: int | None, force: bool, batch: int, progress) -> AuditResult:
    check_names(files, system)
    config, model = settled_model(files, config, reg, system, selectors)
    writer = Writer(reg, system, config, selectors, model, force)
    with executor(scheduler, workers) as ex:
        tally = Tally(progress, ex.workers)
        probes, failed = probe_all(ex, files, selectors, tally)
        stored = [] if force else writer.stored_before(probes)
        tally.stored, tally.failed = len(stored), len(failed) + len(writer.failed)
        done = {o.path for o in stored + writer.failed}
        order = sorted((p for p in probes if p not in done), key=lambda p: (probes[p].start, p))
        run_in_order(ex, order, selectors, config, tally, writer, batch)
    clusters = writer.clusters if writer.clusters is not None else system_clusters(reg, system)
    by_path = lambda o: o.path  # noqa: E731 - these come in the order their tasks finished
    return AuditResult(writer.outcomes + sorted(stored, key=by_path) + sorted(failed + writer.failed, key=by_path),
                       clusters, writer.founded & {c.id for c in clusters}, perf_counter() - tally.began,
                       tally.workers, reg.display, system)


def probe_all(ex, files: list[str], selectors: Selectors, tally: Tally) -> tuple[dict[str, Probe], list[LogOutcome]]:
    """({path: Probe}, the outcomes of the logs that failed it): tasks of up to
    PROBES_A_TASK logs, so that every worker gets some."""
    tally.phase("probe", len(files))
    size = max(1, min(PROBES_A_TASK, -(-len(files) // (4 * ex.workers))))
    chunks = [files[i:i + size] for i in range(0, len(files), size)]
    futures = ex.map(probe_logs, chunks, selectors=selectors)
    index = {future: i for i, future in enumerate(futures)}
    probes, failed = {}, []
    for future, got in ex.as_completed(futures):
        chunk = chunks[index[future]]
        for path, one in zip(chunk, [task_failure(p, got) for p in chunk] if isinstance(got, BaseException) else got):
            if isinstance(one, Failed):
                failed.append(LogOutcome(path, "failed", one.reason))
            else:
                probes[path] = one
            tally.log(path, "failed" if isinstance(one, Failed) else "ok")
    return probes, failed


def task_failure(path: str, error: BaseException) -> Failed:
    """The failure of a log whose task raised ``error`` RETRIES + 1 times (a fault, not bad
    input), or whose workers kept dying."""
    return Failed(path, f"its task failed on the workers ({type(error).__name__}: {error}); run "
                        f"`fdi-audit analyze {path} --debug` to see why")


def run_in_order(ex, order: list[str], selectors: Selectors, config: Config, tally: Tally, writer: "Writer",
                 batch: int) -> None:
    """Stage 1 of the logs ``order`` as tasks (submitted in that order); each result, once
    every log before it is in, joins the next write of up to ``batch`` logs."""
    tally.phase("stage1", len(order))
    futures = ex.map(stage1_task, order, selectors=selectors, config=config)
    index = {future: i for i, future in enumerate(futures)}
    ahead: dict[int, LogResult | Failed] = {}
    turn, due = 0, []
    for future, got in ex.as_completed(futures):
        i = index[future]
        if isinstance(got, BaseException):
            got = task_failure(order[i], got)
        ahead[i] = got
        if isinstance(got, Failed):
            writer.failed.append(LogOutcome(got.path, "failed", got.reason))
            tally.log(got.path, "failed")
        else:
            tally.log(got.log.path, "ok", len(got.log))
        while turn in ahead:
            due.append(ahead.pop(turn))
            turn += 1
        if len(due) >= batch:
            tally.committed += writer.write(due)
            due = []
    tally.committed += writer.write(due)


class Writer:
    """Stores the logs of an audit in order (``write``), keeping their ``outcomes``, the
    ``failed`` ones, the ``clusters`` after the last write and the ids ``founded``."""

    def __init__(self, reg: Registry, system: str, config: Config, selectors: Selectors, model, force: bool):
        self.reg, self.system, self.config, self.selectors = reg, system, config, selectors
        self.model, self.force = model, force
        self.outcomes: list[LogOutcome] = []
        self.failed: list[LogOutcome] = []
        self.clusters: list[ClusterState] | None = None
        self.founded: set[int] = set()
        self.first = None  # the LogData of the first log admitted (a new system's sample time)

    def stored_before(self, probes: dict[str, Probe]) -> list[LogOutcome]:
        """The outcomes of the logs whose content the system holds: its stored run; a log
        stored with other selectors or another config fails (into ``failed``)."""
        out = []
        how = asdict(self.selectors), self.config.as_dict()
        with self.reg.session() as session:
            sysrow = repo.get_system(session, self.system)
            stored = repo.runs_by_sha(session, sysrow.id, {p.sha256 for p in probes.values()}) if sysrow else {}
            for path, p in probes.items():
                run = stored.get(p.sha256)
                if run is None:
                    continue
                try:
                    repo.refuse_other_analysis(run, path, *how)
                    out.append(LogOutcome.of_run(path, "stored", run.id, run.samples, repo.segments_of_run(run)))
                except FdiAuditError as e:
                    self.failed.append(LogOutcome(path, "failed", str(e)))
        return out

    def write(self, due: list) -> int:
        """Store the LogResults of ``due`` (in order; Failed ones were counted) that the
        system admits (sample time and structure: ``persist.admit``) in one transaction;
        the number of logs written."""
        with self.reg.session() as session:
            sysrow = repo.get_system(session, self.system)
        admitted = []
        for r in due:
            if isinstance(r, Failed):
                continue
            try:
                admit(r.log, sysrow, self.config, r.log if self.first is None else self.first)
            except FdiAuditError as e:
                self.failed.append(LogOutcome(r.log.path, "failed", str(e)))
                continue
            self.first = r.log if self.first is None else self.first
            admitted.append(r)
        if not admitted:
            return 0
        result = store(self.reg, self.system, self.config, self.selectors, admitted, self.model, self.force)
        for r in result.logs:
            self.outcomes.append(LogOutcome.of_run(r.log.path, "stored" if r.stored else "analysed", r.run_id,
                                                   len(r.log), r.segments))
        self.clusters, self.founded = result.clusters, self.founded | result.new_clusters
        return len(admitted)


def system_clusters(reg: Registry, system: str) -> list[ClusterState]:
    with reg.session() as session:
        sysrow = repo.get_system(session, system)
        return [repo.to_state(r) for r in repo.clusters_of(session, sysrow.id)] if sysrow else []
