"""The logs' sha256, started ahead in a background thread (hashlib releases the GIL).

The registry needs every log's hash before stage 1 (a log it already has is not analysed
again), and hashing a 500 MB log takes ~0.35 s: about as long as the imports and the
registry's opening, which it overlaps when the CLI starts it first. Imports only the
standard library, so it can start before anything heavy is imported."""

from __future__ import annotations

import hashlib
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of the file's bytes."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


class HashAhead:
    """Hashes ``paths`` in order in one background thread from construction on."""

    def __init__(self, paths):
        pool = ThreadPoolExecutor(1, thread_name_prefix="fdi-audit sha256")
        self.futures = {str(p): pool.submit(file_sha256, p) for p in paths}
        pool.shutdown(wait=False)

    def future(self, path: str | Path) -> Future | None:
        """The Future of ``path``'s digest (None if it was not asked for)."""
        return self.futures.get(str(path))

    def sha256(self, path: str | Path) -> str | None:
        """The digest of ``path``; None if it was not asked for or could not be read
        (reading it again then says why)."""
        future = self.future(path)
        try:
            return None if future is None else future.result()
        except OSError:
            return None
