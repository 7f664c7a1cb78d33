"""Auditing a fleet's logs: stage 1 of each log as one task on an executor (this process,
or a Dask cluster), stage 2 and the registry on the client, in a deterministic order."""

from fdi_audit.fleet.audit import AuditResult, LogOutcome, Progress, audit
from fdi_audit.fleet.discover import discover

__all__ = ["AuditResult", "LogOutcome", "Progress", "audit", "discover"]
