"""Compiled stage 1: the per-sample loop in C (``_stage1``, an extension module built when the
package is installed, see hatch_build.py), driven by ``tracker.CompiledZoneTracker``. Nothing
is compiled at run time and nothing is cached."""

from __future__ import annotations

COMPILED_ESTIMATORS = ("rls", "iv", "sriv", "auto")


def available() -> bool:
    """True if the C extension imports and was built from the sources beside it, if any
    (see ``tracker.check_built``); False in a source tree nobody built or rebuilt."""
    try:
        from fdi_audit.kernel import tracker  # noqa: F401
    except ImportError:
        return False
    return True


def covers(config) -> bool:
    """True if the compiled stage 1 covers this configuration (kalman and els do not)."""
    return config.estimator.name in COMPILED_ESTIMATORS


def compiled_tracker(config):
    """A ``CompiledZoneTracker`` for ``config``."""
    from fdi_audit.kernel.tracker import CompiledZoneTracker

    return CompiledZoneTracker(config)
