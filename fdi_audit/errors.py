"""Error types. Every message says what is wrong and how to fix it."""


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


class LogWriteError(FdiAuditError):
    """A log or its ground truth cannot be written (missing directory, permissions)."""
