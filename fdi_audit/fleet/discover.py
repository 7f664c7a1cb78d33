"""The log files an audit is given: files, folders (searched recursively) and glob patterns."""

from __future__ import annotations

import glob
import os
from pathlib import Path

from fdi_audit.errors import LogReadError

#: the suffixes looked for inside a folder (a file named on its own may have any)
FOLDER_SUFFIXES = (".csv", ".tsv", ".mcap")


def discover(paths) -> list[str]:
    """The log files at ``paths`` (files, folders, glob patterns such as ``logs/**/*.mcap``),
    sorted, each file once (by its resolved path). A folder gives its files ending in
    ``FOLDER_SUFFIXES`` at any depth. Raises LogReadError for a path that names nothing."""
    found: dict[str, str] = {}  # resolved -> as found
    for value in map(os.fspath, paths):
        p = Path(value)
        if p.is_dir():
            hits = [str(f) for f in sorted(p.rglob("*")) if f.suffix.lower() in FOLDER_SUFFIXES and f.is_file()]
        elif p.exists() or p.is_symlink():
            hits = [value]
        elif glob.has_magic(value):
            hits = [h for h in sorted(glob.glob(value, recursive=True)) if not Path(h).is_dir()]
        else:
            raise LogReadError(f"log file {value} not found; check the path")
        if not hits:
            raise LogReadError(f"{value} holds no log ({', '.join(FOLDER_SUFFIXES)}); pass a folder of logs, "
                               f"log files or a glob pattern such as 'logs/**/*.mcap'")
        for h in hits:
            found.setdefault(os.path.realpath(h), h)
    return sorted(found.values())
