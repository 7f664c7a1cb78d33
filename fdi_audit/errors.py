"""Error types. Every message says what is wrong and how to fix it. And the one check that a
C extension was built from the sources beside it (``refuse_stale_build``)."""

import hashlib
from pathlib import Path


class FdiAuditError(Exception):
    """Base class; the CLI prints ``str(err)`` on one line and exits with ``exit_code``."""

    exit_code = 1


class ConfigError(FdiAuditError):
    """A tunable is out of range or a config file is malformed."""


class LogReadError(FdiAuditError):
    """A log cannot be read: missing file, unknown format, undecodable content."""


class LogDataError(FdiAuditError):
    """A log was read but its data cannot be analysed (NaN, bad timestamps, too short)."""


class SelectorError(FdiAuditError):
    """A column or topic selector names nothing in the log."""


class ScheduleError(FdiAuditError):
    """A simulator schedule or parameter override cannot be parsed."""


class RegistryError(FdiAuditError):
    """The cluster registry cannot be opened, migrated or written."""


class SchedulerError(FdiAuditError):
    """The Dask scheduler of an audit cannot be reached or started."""


class LogWriteError(FdiAuditError):
    """A log or its ground truth cannot be written (missing directory, permissions)."""


def refuse_stale_build(module, *sources: str) -> None:
    """Raise ImportError if the C extension ``module`` was built from other sources than the
    files ``sources`` beside it (in hatch_build.py's order; their sha256 is its
    SOURCE_SHA256): they were edited since, in a source tree or an editable install. An
    installed wheel has no sources beside its modules: nothing to check."""
    paths = [Path(module.__file__).with_name(name) for name in sources]
    if all(p.is_file() for p in paths):
        if hashlib.sha256(b"".join(p.read_bytes() for p in paths)).hexdigest() != module.SOURCE_SHA256:
            raise ImportError(f"{module.__file__} was built from other sources than the ones beside it: "
                              "rebuild it (pip install -e . in a source tree)")
