"""Compiled (numba) stage 1. Nothing here imports numba until ``compiled_tracker`` is
called, so the CLI's ``--help`` and the commands that analyse nothing stay fast."""

from __future__ import annotations

COMPILED_ESTIMATORS = ("rls", "iv", "sriv", "auto")


def available() -> bool:
    """True if numba can be imported."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def covers(config) -> bool:
    """True if the compiled stage 1 covers this configuration (kalman does not)."""
    return config.estimator.name in COMPILED_ESTIMATORS


def compiled_tracker(config):
    """A ``CompiledZoneTracker`` for ``config`` (imports numba and the cached kernel)."""
    from fdi_audit.kernel.tracker import CompiledZoneTracker

    return CompiledZoneTracker(config)
