"""fdi-audit: fault detection and isolation in recorded input/output logs.

Implements and extends Srinivasan & Batur (1994): recursive ARX identification,
moving-window transition-zone detection and decision-directed clustering.

    from fdi_audit import Config, analyze, read_log

See ``fdi_audit.api`` for ``analyze`` and its result objects. The names below load on
first use, so ``fdi-audit --help`` imports none of numpy, scipy or sqlalchemy.
"""

import importlib

__version__ = "0.1.0"

#: public name -> the module that defines it
_API = {"analyze": "fdi_audit.api", "Config": "fdi_audit.config", "load_config": "fdi_audit.config",
        "read_log": "fdi_audit.logs", "LogData": "fdi_audit.logs",
        "AnalysisResult": "fdi_audit.analysis", "LogResult": "fdi_audit.analysis",
        "Segment": "fdi_audit.stage2", "ClusterState": "fdi_audit.stage2",
        "Registry": "fdi_audit.registry", "simulate": "fdi_audit.sim", "parse_schedule": "fdi_audit.sim",
        "FdiAuditError": "fdi_audit.errors", "audit": "fdi_audit.fleet", "AuditResult": "fdi_audit.fleet"}

__all__ = sorted(_API)


def __getattr__(name: str):
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'fdi_audit' has no attribute {name!r}")
