"""``replaced_whole``: write a file whole or not at all, the one way every output is written
(logs, ground truth, plots, annotated MCAPs, HTML pages, registry exports)."""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

from fdi_audit.errors import LogWriteError


def check_target(path: str | Path, hint: str = "pass a file name") -> None:
    """Refuse a target that exists and is not a regular file (a directory, a device node, a
    FIFO): renaming over it would replace it, and writing into it never ends or fails late."""
    path = Path(path)
    if path.is_dir():
        raise LogWriteError(f"{path} is a directory; {hint}")
    if path.exists() and not path.is_file():
        raise LogWriteError(f"{path} is not a regular file; {hint}")


@contextmanager
def replaced_whole(path: str | Path, mode: str = "w", hint: str = "pass a writable file path"
                   ) -> Iterator[IO]:
    """A new file opened with ``mode`` ("w" text as UTF-8, or "wb") in the folder of ``path``;
    when the block ends without an error it is renamed over ``path``, else removed, so
    ``path`` is never half-written (a full disk, a crash). OSError becomes LogWriteError
    naming the file; ``hint`` says how to fix it."""
    path = Path(path)
    check_target(path, hint)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.absolute().parent)
    except OSError as err:
        raise LogWriteError(f"cannot write {path}: {err.strerror or err}; {hint}") from None
    try:
        mask = os.umask(0o022)
        os.umask(mask)
        os.fchmod(fd, 0o666 & ~mask)  # as a plain open() would (mkstemp makes it 0600)
        text = {} if "b" in mode else {"encoding": "utf-8", "newline": ""}
        with os.fdopen(fd, mode, **text) as f:
            yield f
        os.replace(tmp, path)
    except BaseException as err:
        os.unlink(tmp)
        if isinstance(err, OSError):
            raise LogWriteError(f"cannot write {path}: {err.strerror or err}; {hint}") from None
        raise
