"""Compiled stage 1: the per-sample loop in C (``_stage1``, an extension module built when the
package is installed, see hatch_build.py), driven by ``tracker.CompiledZoneTracker``. Nothing
is compiled at run time and nothing is cached.

``prepare_numba_cache`` decides, for the numba modules left in fdi_audit (clustering, logs),
where numba caches what it compiles; ``fdi_audit/__init__.py`` calls it before anything
imports numba."""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

COMPILED_ESTIMATORS = ("rls", "iv", "sriv", "auto")
#: the folders of fdi_audit's modules with ``@njit(cache=True)`` functions
NUMBA_PACKAGES = ("logs",)


def _can_create(path: Path) -> bool:
    """Whether ``path`` is (or can be made as) a folder this process may write in."""
    while not path.exists():
        if path.parent == path:
            return False
        path = path.parent
    return path.is_dir() and os.access(path, os.W_OK | os.X_OK)


def _user_cache_dir() -> Path:
    """numba's own user-wide cache folder (``numba.misc.appdirs.user_cache_dir``)."""
    if sys.platform == "darwin":
        return Path("~/Library/Caches/numba").expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")) / "numba"


def _private_dir() -> str:
    """A folder in the temp dir that only this user can write: the same one every run (so
    the compiled code is kept), or a fresh one if someone else holds that name."""
    import tempfile  # 20 ms: only here

    uid = os.getuid() if hasattr(os, "getuid") else os.getpid()
    path = os.path.join(tempfile.gettempdir(), f"fdi-audit-numba-{uid}")
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    except OSError:
        return tempfile.mkdtemp(prefix="fdi-audit-numba-")
    info = os.lstat(path)  # numba's cache holds pickles: refuse a folder others could plant
    if not stat.S_ISDIR(info.st_mode) or info.st_mode & 0o022 or (hasattr(os, "getuid") and info.st_uid != uid):
        return tempfile.mkdtemp(prefix="fdi-audit-numba-")
    return path


def prepare_numba_cache() -> str | None:
    """Point numba's cache at a private temp folder (NUMBA_CACHE_DIR) when it could cache
    nowhere: neither next to our modules (``__pycache__``, e.g. a read-only install) nor in
    the user's cache folder (e.g. no writable $HOME). numba would then refuse to load any
    module with ``cache=True`` ("no locator available"). Returns the folder chosen, or None
    when numba's own choice works or the user set NUMBA_CACHE_DIR."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    package = Path(__file__).resolve().parent.parent
    if all(_can_create(package / sub / "__pycache__") for sub in NUMBA_PACKAGES) or _can_create(_user_cache_dir()):
        return None
    try:
        path = _private_dir()
    except OSError:  # no writable temp dir either: numba will say so
        return None
    os.environ["NUMBA_CACHE_DIR"] = path  # read when numba is imported; inherited by --jobs workers
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba was imported before fdi_audit
        config.CACHE_DIR = path
    return path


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
