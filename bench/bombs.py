"""Decompression bombs against every MCAP read path (by hand, never in the tests):

    PYTHONPATH=$PWD python bench/bombs.py [--dir DIR] [--kinds one-256 twenty-16 ...]
                                          [--contents servo other ...] [--paths inspect ...]

Issue 14, defect 2: a 1.2 MB MCAP with one 256 MiB lz4 chunk took 1.8 GB and 32 s; 20 chunks
of 16 MiB took 350 MB and 36 s. This script writes such files (with the mcap library's
records: the Writer would take minutes and add a 16-byte index entry per message, which the
attack leaves out) and runs each read path in a fresh process under /usr/bin/time -v, with
a 60 s timeout and a 4 GB address-space limit so that a regression cannot take the machine
down. It prints one line per (file, path): peak RSS [MB], wall time [s], exit code, and the
first line of stderr. The target: every line under 300 MB and 5 s.

Kinds (--kinds): ``one-256`` one 256 MiB chunk, ``twenty-16`` twenty chunks of 16 MiB, each
in lz4 and zstd; ``edge`` ten chunks of 4 MiB after 1.5 MiB of random bytes (an unknown
record), just under the budget (``mcap_file.BUDGET_RATIO`` times the file size): read, not
refused. Contents (--contents): ``servo`` identical tiny JSON messages {"u", "y"} on
/servo, the topic the default selectors read; ``other`` the same on an unselected topic;
``orphan`` messages on a channel id the file never defines; ``junk`` records of an unknown
opcode; ``huge`` one message as large as the chunk on /servo. Paths (--paths): ``inspect``,
``analyze`` (the CLI, streaming), ``bulk`` and ``single`` (``read_mcap(bulk=True/False)``).
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import tempfile
import zlib
from pathlib import Path

import lz4.frame
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message

MAGIC = b"\x89MCAP0\r\n"
MIB = 2**20
KINDS = {"one-256": (1, 256 * MIB - 4096), "twenty-16": (20, 16 * MIB),
         "edge": (10, 4 * MIB)}
EDGE_PAD = 3 * MIB // 2  #: random bytes that make an ``edge`` file big enough for its chunks
CONTENTS = ("servo", "other", "orphan", "junk", "huge")
_READ = ("import sys\nfrom fdi_audit.errors import FdiAuditError\n"
         "from fdi_audit.logs.mcap_reader import read_mcap\n"
         "try:\n    read_mcap('{{f}}', bulk={bulk})\n"
         "except FdiAuditError as e:\n    sys.exit(f'error: {{{{e}}}}')\n")
PATHS = {
    "inspect": ["-m", "fdi_audit.cli", "inspect", "{f}"],
    "analyze": ["-m", "fdi_audit.cli", "analyze", "{f}", "--registry", "{reg}", "-q"],
    "bulk": ["-c", _READ.format(bulk=True)],
    "single": ["-c", _READ.format(bulk=False)],
}


def _record(write) -> bytes:
    b = RecordBuilder()
    write(b)
    return b.end()


def chunk_bytes(content: str, size: int) -> bytes:
    """The records bytes of one bomb chunk of about ``size`` bytes."""
    topic = "/other" if content == "other" else "/servo"
    head = _record(Channel(id=1, topic=topic, message_encoding="json", metadata={},
                           schema_id=0).write)
    if content == "huge":
        return head + _record(Message(channel_id=1, sequence=0, log_time=0, publish_time=0,
                                      data=b" " * (size - len(head) - 31)).write)
    if content == "junk":
        rec = bytes([0x80]) + (1015).to_bytes(8, "little") + b"\x00" * 1015
    else:
        rec = _record(Message(channel_id=7 if content == "orphan" else 1, sequence=0,
                              log_time=0, publish_time=0, data=b'{"u": 1, "y": 2}').write)
    return head + rec * ((size - len(head)) // len(rec))


def write_bomb(path: Path, kind: str, content: str, compression: str) -> int:
    """Write bomb ``kind`` x ``content`` compressed with ``compression``; returns its size."""
    count, size = KINDS[kind]
    data = chunk_bytes(content, size)
    packed = lz4.frame.compress(data) if compression == "lz4" else \
        zstandard.ZstdCompressor().compress(data)
    chunk = _record(Chunk(compression=compression, data=packed, message_start_time=0,
                          message_end_time=0, uncompressed_crc=zlib.crc32(data),
                          uncompressed_size=len(data)).write)
    with open(path, "wb") as f:
        f.write(MAGIC + _record(Header(profile="", library="bomb").write))
        if kind == "edge":
            f.write(bytes([0x80]) + EDGE_PAD.to_bytes(8, "little") + os.urandom(EDGE_PAD))
        for _ in range(count):
            f.write(chunk)
        f.write(_record(DataEnd(0).write) + _record(Footer(0, 0, 0).write) + MAGIC)
    return path.stat().st_size


def write_baseline(path: Path) -> int:
    """A valid log of 3000 samples (nominal servo) through the mcap Writer; returns its size."""
    from mcap.writer import Writer

    from fdi_audit.sim import parse_schedule, simulate
    s = simulate(parse_schedule("nominal:60"), seed=1, snr_db=40)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel("/servo", "json", 0)
        for k, (t, u, y) in enumerate(zip(s.t.tolist(), s.u.tolist(), s.y.tolist())):
            ns = round(t * 1e9)
            w.add_message(cid, log_time=ns, publish_time=ns, sequence=k,
                          data=f'{{"u": {u!r}, "y": {y!r}}}'.encode())
        w.finish()
    return path.stat().st_size


def measure(path: str, argv: list[str], reg: str) -> tuple[float, float, int, str]:
    """(peak RSS [MB], wall [s], exit code, first stderr line) of one read in a fresh
    process."""
    args = [a.format(f=path, reg=reg) for a in argv]
    if args[0] == "-c":  # as a file: /usr/bin/time would print the code's lines
        script = Path(reg).with_suffix(".py")
        script.write_text(args[1])
        args = [str(script)]
    cmd = f"ulimit -v 4000000; exec /usr/bin/time -v timeout 60 {sys.executable} " + \
        " ".join(shlex.quote(a) for a in args)
    p = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True,
                       env={**os.environ, "PYTHONWARNINGS": "ignore"})
    rss = wall = float("nan")
    said = ""
    for line in p.stderr.splitlines():
        s = line.strip()
        if s.startswith("Maximum resident set size"):
            rss = int(s.split()[-1]) / 1024
        elif s.startswith("Elapsed (wall clock)"):
            m, sec = s.split()[-1].split(":")[-2:]
            wall = 60 * float(m) + float(sec)
        elif not said and s and not s.startswith(("Command being timed", "Command exited")) \
                and "\t" not in line:
            said = s[:150]
    return rss, wall, p.returncode, said


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dir", default=None, help="where the bombs are written (default: a temp dir)")
    ap.add_argument("--kinds", nargs="+", default=list(KINDS), choices=list(KINDS))
    ap.add_argument("--contents", nargs="+", default=list(CONTENTS), choices=CONTENTS)
    ap.add_argument("--compressions", nargs="+", default=["lz4", "zstd"], choices=["lz4", "zstd"])
    ap.add_argument("--paths", nargs="+", default=list(PATHS), choices=list(PATHS))
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(a.dir or tmp)
        out.mkdir(parents=True, exist_ok=True)
        worst = (0.0, 0.0)
        print(f"{'file':34} {'bytes':>9} {'path':8} {'MB':>6} {'s':>6} rc  stderr")
        base = out / "baseline.mcap"
        size = write_baseline(base)
        for name in a.paths:  # a valid 3000-sample log: what each path costs anyway
            rss, wall, rc, said = measure(str(base), PATHS[name], str(Path(tmp) / "b.sqlite"))
            print(f"{base.name:34} {size:9d} {name:8} {rss:6.0f} {wall:6.2f} {rc:2d}  {said}",
                  flush=True)
        for kind in a.kinds:
            for content in a.contents:
                for comp in a.compressions:
                    f = out / f"{kind}-{content}-{comp}.mcap"
                    size = write_bomb(f, kind, content, comp)
                    for name in a.paths:
                        reg = str(Path(tmp) / f"{f.stem}-{name}.sqlite")
                        rss, wall, rc, said = measure(str(f), PATHS[name], reg)
                        worst = (max(worst[0], rss), max(worst[1], wall))
                        print(f"{f.name:34} {size:9d} {name:8} {rss:6.0f} {wall:6.2f} {rc:2d}  "
                              f"{said}", flush=True)
        print(f"worst: {worst[0]:.0f} MB, {worst[1]:.2f} s")


if __name__ == "__main__":
    main()
