"""Opening the files the user names (logs, configs, exports, registries) without blocking
and only if they are regular files (``open_regular``). Standard library
only: the config and the CLI import it before anything heavy."""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path
from typing import IO

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


class NotRegularFile(OSError):
    """A path that is not (a link to) a regular file; ``kind`` says what it is."""

    def __init__(self, path, kind: str):
        code = errno.EISDIR if kind == "a directory" else errno.EINVAL
        super().__init__(code, f"not a regular file but {kind}", str(path))
        self.kind = kind


def open_regular(path: str | Path, mode: str = "rb", **kwargs) -> IO:
    """``path`` opened for reading (``os.fdopen``'s ``mode`` and ``kwargs``) if it is, or
    links to, a regular file; raises NotRegularFile for a directory, FIFO, device or socket
    (whose reads could block or never end), OSError as ``open``. O_NONBLOCK: opening a FIFO
    with no writer does not block (it has no effect on a regular file)."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    try:
        st_mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(st_mode):
            raise NotRegularFile(path, next((k for test, k in _KINDS if test(st_mode)),
                                            "an unknown kind of file"))
        return os.fdopen(fd, mode, **kwargs)
    except BaseException:
        os.close(fd)
        raise

