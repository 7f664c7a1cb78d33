"""CSV source reading speed, alone and beside a GIL-holding thread (by hand, never in the tests):

    PYTHONPATH=$PWD python bench/csv_parse.py [FILE] [--block-bytes N] [--busy-only | --alone-only]

Times every block of ``csv_source.CsvSource(FILE).blocks()`` (pyarrow parses, checks, sha256) on FILE (default
/tmp/big10m.csv, header t,u,y): once alone, then once in a thread while the main thread runs
a pure-Python busy loop (``sum(range(1000))`` until the read is done), which holds the GIL
except at the interpreter's switch interval (5 ms). A reader that needs the GIL often per
block waits up to 5 ms each time (GIL convoy); one that parses without it barely slows down.
Prints wall and CPU seconds of the reading thread, rows and the peak RSS of the process."""

from __future__ import annotations

import argparse
import resource
import sys
import threading
import time
from pathlib import Path

from fdi_audit.logs.csv_source import BLOCK_BYTES, CsvSource


def read(path: Path, block_bytes: int) -> int:
    return sum(len(y) for _, _, y in CsvSource(path, block_bytes=block_bytes).blocks())


def timed(path: Path, block_bytes: int) -> tuple[float, float, int]:
    """(wall seconds, CPU seconds of this thread, rows) of one read."""
    wall, cpu = time.perf_counter(), time.thread_time()
    rows = read(path, block_bytes)
    return time.perf_counter() - wall, time.thread_time() - cpu, rows


def beside_busy_thread(path: Path, block_bytes: int) -> tuple[float, float, int, int]:
    """(read wall seconds, read CPU seconds, rows, busy-loop iterations done meanwhile)."""
    done, result = threading.Event(), []

    def reader() -> None:
        result.extend(timed(path, block_bytes))
        done.set()

    thread = threading.Thread(target=reader)
    thread.start()
    loops = 0
    while not done.is_set():
        sum(range(1000))
        loops += 1
    thread.join()
    return (*result, loops)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("file", nargs="?", default="/tmp/big10m.csv", type=Path)
    ap.add_argument("--block-bytes", type=int, default=BLOCK_BYTES)
    ap.add_argument("--busy-only", action="store_true")
    ap.add_argument("--alone-only", action="store_true")
    a = ap.parse_args()
    print(f"switch interval {sys.getswitchinterval() * 1e3:.1f} ms, {a.file} "
          f"({a.file.stat().st_size / 1e6:.0f} MB), blocks of {a.block_bytes} B", flush=True)
    read(a.file, a.block_bytes)  # warm up: page cache, imports, kernel loaded
    if not a.busy_only:
        wall, cpu, rows = timed(a.file, a.block_bytes)
        print(f"alone: {wall:.2f} s ({cpu:.2f} s CPU), {rows} rows", flush=True)
    if not a.alone_only:
        wall, cpu, rows, loops = beside_busy_thread(a.file, a.block_bytes)
        print(f"beside a GIL-holding busy thread: {wall:.2f} s ({cpu:.2f} s CPU of the reader), "
              f"{rows} rows ({loops} busy iterations)", flush=True)
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
