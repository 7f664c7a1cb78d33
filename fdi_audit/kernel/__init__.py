"""Compiled (numba) stage 1. Nothing here imports numba until ``compiled_tracker`` is
called, so the CLI's ``--help`` and the commands that analyse nothing stay fast."""

from __future__ import annotations

import os

COMPILED_ESTIMATORS = ("rls", "iv", "sriv", "auto")


def available() -> bool:
    """True if numba can be imported."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def covers(config) -> bool:
    """True if the compiled stage 1 covers this configuration (kalman and els do not)."""
    return config.estimator.name in COMPILED_ESTIMATORS


def needs_compile(dim: int = 4) -> bool:
    """True if the compiled stage 1 for models of ``dim`` parameters is not in numba's
    on-disk cache yet (first run after an install or upgrade: compiling takes about half a
    minute). Imports numba."""
    try:
        from fdi_audit.kernel import stage1

        index = stage1.kernel_for(dim)._cache._cache_file._index_path  # numba internals: may change
    except (ImportError, AttributeError):
        return False
    return not os.path.exists(index)


def will_compile(config) -> bool:
    """True if analysing with ``config`` will first compile the stage-1 kernel."""
    return (os.environ.get("FDI_AUDIT_KERNEL", "auto") != "reference" and covers(config)
            and available() and needs_compile(config.model.dim))


def compiled_tracker(config):
    """A ``CompiledZoneTracker`` for ``config`` (imports numba and the cached kernel)."""
    from fdi_audit.kernel.tracker import CompiledZoneTracker

    return CompiledZoneTracker(config)
