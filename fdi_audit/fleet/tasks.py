"""What a fleet worker runs, one log per task: its ``Probe`` (sha256 and start time), or its
stage 1. A
log that cannot be analysed comes back as ``Failed`` with its one-line reason, so it is not
retried; anything else raised is a fault of the worker, which Dask retries."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from fdi_audit.analysis import LogResult, Selectors, stage1_log
from fdi_audit.analysis.selectors import read_args
from fdi_audit.config import Config
from fdi_audit.errors import FdiAuditError
from fdi_audit.logs.data import file_sha256
from fdi_audit.logs.start import start_time


@dataclass(frozen=True)
class Failed:
    """A log that failed: its path and the one line that says why and how to fix it."""

    path: str
    reason: str


@dataclass(frozen=True)
class Probe:
    """What is known of a log before it is read whole: the hex sha256 of its bytes and its
    start time [s] (``logs.start.start_time``)."""

    sha256: str
    start: float


def probe(path: str, selectors: Selectors) -> Probe | Failed:
    """The Probe of the log at ``path``."""
    try:
        return Probe(file_sha256(path), start_time(path, **read_args(selectors)))
    except FdiAuditError as e:
        return Failed(path, str(e))


def probe_logs(paths: list[str], selectors: Selectors) -> list[Probe | Failed]:
    """The Probes of several logs in one task (a probe takes milliseconds, about what a
    task costs the scheduler)."""
    return [probe(p, selectors) for p in paths]


def stage1_task(path: str, selectors: Selectors, config: Config) -> LogResult | Failed:
    """Stage 1 of the log at ``path``: a LogResult with its LogData (``compact``: no
    samples, no times), stretches and the samples kept around its zones, no segments yet."""
    try:
        result = stage1_log(path, selectors, config)
        result.log = result.log.compact()
        return result
    except FdiAuditError as e:
        return Failed(path, str(e))


def code_digest() -> str:
    """The sha256 of this fdi-audit: its Python files and the sources its C extensions were
    built from, so that an editable install and a wheel of the same code agree."""
    from fdi_audit.logs import mcap_layout
    from fdi_audit.stage1 import tracker
    from fdi_audit.stage2 import ddc

    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes())
    for module in (tracker.K, ddc.K, mcap_layout.K):
        digest.update(module.SOURCE_SHA256.encode())
    return digest.hexdigest()
