"""Compiled stage 1: the per-sample loop in C (``_stage1``, an extension module built when the
package is installed, see hatch_build.py), driven by ``tracker.CompiledZoneTracker``. Nothing
is compiled at run time and nothing is cached."""

from __future__ import annotations

COMPILED_ESTIMATORS = ("rls", "els", "iv", "sriv", "auto", "kalman")


def available() -> bool:
    """True if the C extension imports and was built from the sources beside it, if any
    (see ``tracker.check_built``); False in a source tree nobody built or rebuilt."""
    try:
        from fdi_audit.kernel import tracker  # noqa: F401
    except ImportError:
        return False
    return True


def covers(config) -> bool:
    """True if the compiled stage 1 covers this configuration (every estimator)."""
    return config.estimator.name in COMPILED_ESTIMATORS


def compiled_tracker(config, trace_every: int = 0):
    """A ``CompiledZoneTracker`` for ``config`` (with a trace every ``trace_every`` samples if > 0)."""
    from fdi_audit.kernel.tracker import CompiledZoneTracker

    return CompiledZoneTracker(config, trace_every)
