"""MCAP reading speed and analyze end to end on a large two-topic log (by hand, never in the tests):

    PYTHONPATH=$PWD python bench/mcap_speed.py [--pairs 10000000] [--dir DIR] [--formats ros2 json]
                                               [--no-analyze]

The logs: u on /u and y on /y, one message each per sample (--pairs message pairs), 20 ms
apart, written by the mcap writer (chunked, zstd, 1 MiB chunks, summary and indexes), as ROS 2
std_msgs/msg/Float64 (CDR, checked to equal mcap_ros2's encoding) or JSON {"data": x}. The
samples are bench/speed.py's tiled servo log. Files are kept in --dir and reused.

Measured, per format:
- the bulk path alone (``mcap_bulk.collect_bulk``), then ``read_mcap`` whole (bulk walk +
  sorting, alignment of the two topics, sha256), in a process whose numba kernels are loaded;
- on a --compare-pairs prefix log: the message-by-message path and the stock mcap reader
  (``iter_decoded_messages``, the same fields);
- ``fdi-audit analyze FILE --input /u:data --output /y:data --json`` in a fresh process
  (default and --preset paper; --registry in a temp dir): wall time and peak RSS."""

from __future__ import annotations

import argparse
import io
import json
import os
import resource
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from speed import make_log  # noqa: E402

CDR_HEADER = b"\x00\x01\x00\x00"  # CDR little endian, no options
#: runs the CLI (argv after -c) and prints its own peak RSS on stderr at exit
_RSS_WRAPPER = ("import atexit, resource, runpy, sys; atexit.register(lambda: print('peak-rss-kb',"
                " resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)); "
                "sys.argv[0] = 'fdi-audit'; runpy.run_module('fdi_audit', run_name='__main__')")


def payloads(kind: str, values: np.ndarray) -> list[bytes]:
    if kind == "ros2":
        return [CDR_HEADER + struct.pack("<d", v) for v in values.tolist()]
    return [json.dumps({"data": v}).encode() for v in values.tolist()]


def check_cdr_encoding() -> None:
    """Our Float64 payload is byte for byte what mcap_ros2's writer encodes."""
    from mcap.reader import make_reader
    from mcap_ros2.writer import Writer as Ros2Writer
    f = io.BytesIO()
    w = Ros2Writer(f)
    w.write_message("/u", w.register_msgdef("std_msgs/msg/Float64", "float64 data"),
                    {"data": -1.25e-3}, log_time=0)
    w.finish()
    f.seek(0)
    (_, _, m), = make_reader(f).iter_messages()
    assert m.data == payloads("ros2", np.array([-1.25e-3]))[0], m.data


def write_log(path: Path, kind: str, pairs: int) -> None:
    from mcap.writer import CompressionType, Writer
    u, y = make_log(pairs)
    tmp = path.with_suffix(".part")
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=1 << 20)
        w.start(profile="ros2" if kind == "ros2" else "", library="bench/mcap_speed.py")
        if kind == "ros2":
            sid = w.register_schema("std_msgs/msg/Float64", "ros2msg", b"float64 data")
            enc = "cdr"
        else:
            sid = w.register_schema("Float64", "jsonschema", b'{"type": "object"}')
            enc = "json"
        cu, cy = w.register_channel("/u", enc, sid), w.register_channel("/y", enc, sid)
        add, block = w.add_message, 1 << 20
        for a in range(0, pairs, block):
            pu, py = payloads(kind, u[a:a + block]), payloads(kind, y[a:a + block])
            for k in range(len(pu)):
                ns = (a + k) * 20_000_000
                add(cu, log_time=ns, publish_time=ns, data=pu[k], sequence=a + k)
                add(cy, log_time=ns, publish_time=ns, data=py[k], sequence=a + k)
        w.finish()
    tmp.rename(path)


def log_file(directory: Path, kind: str, pairs: int) -> Path:
    p = directory / f"pairs-{kind}-{pairs}.mcap"
    if not p.exists():
        t = time.perf_counter()
        write_log(p, kind, pairs)
        print(f"  wrote {p} ({p.stat().st_size / 2**20:.0f} MiB) in "
              f"{time.perf_counter() - t:.0f} s", flush=True)
    return p


def read_rates(path: Path, pairs: int) -> dict:
    from fdi_audit.logs.mcap_bulk import collect_bulk
    from fdi_audit.logs.mcap_reader import _Collector, read_mcap
    from fdi_audit.logs.mcap_scan import ScanState
    size = path.stat().st_size
    c = _Collector(path.name, ScanState(size), [], "/u:data", "/y:data", "t", 1.0)
    t = time.perf_counter()
    with open(path, "rb") as f:
        stats = collect_bulk(f, size, c)
    walk = time.perf_counter() - t
    del c
    t = time.perf_counter()
    log = read_mcap(path, input_col="/u:data", output_col="/y:data")
    whole = time.perf_counter() - t
    assert len(log) == pairs and stats["bulk"] == 2 * pairs - 2, (len(log), stats)
    return {"bulk_walk_s": walk, "bulk_walk_msgs_per_s": 2 * pairs / walk,
            "read_mcap_s": whole, "read_mcap_msgs_per_s": 2 * pairs / whole}


def compare_rates(path: Path, pairs: int) -> dict:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from fdi_audit.logs.mcap_reader import read_mcap
    t = time.perf_counter()
    read_mcap(path, input_col="/u:data", output_col="/y:data", bulk=False)
    one = time.perf_counter() - t
    t = time.perf_counter()
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        if "ros2" in path.name:
            vals = [m.data for _, _, _, m in r.iter_decoded_messages(topics=["/u", "/y"])]
        else:
            vals = [json.loads(m.data)["data"] for _, _, m in r.iter_messages(topics=["/u", "/y"])]
    stock = time.perf_counter() - t
    assert len(vals) == 2 * pairs
    return {"one_by_one_msgs_per_s": 2 * pairs / one, "stock_reader_msgs_per_s": 2 * pairs / stock}


def analyze(path: Path, pairs: int, preset: str | None) -> dict:
    with tempfile.TemporaryDirectory() as reg:
        cmd = [sys.executable, "-c", _RSS_WRAPPER, "analyze", str(path), "--input", "/u:data",
               "--output", "/y:data", "--json", "--registry", str(Path(reg) / "r.sqlite")]
        cmd += ["--preset", preset] if preset else []
        t = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"analyze failed ({p.returncode}): {p.stderr.strip()[-300:]}")
    n = json.loads(p.stdout)["logs"][0]["samples"]
    rss = int(p.stderr.rsplit("peak-rss-kb ", 1)[1].split()[0]) / 1024
    return {"wall_s": wall, "msgs_per_s": 2 * pairs / wall, "samples": n, "peak_rss_mb": rss}


def warm_up(directory: Path) -> None:
    """Load the numba kernels once (a small log of each format), off the clock."""
    from fdi_audit.logs.mcap_reader import read_mcap
    for kind in ("ros2", "json"):
        read_mcap(log_file(directory, kind, 20_000), input_col="/u:data", output_col="/y:data",
                  bulk=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=10_000_000)
    ap.add_argument("--compare-pairs", type=int, default=200_000)
    ap.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()) / "fdi-mcap-bench")
    ap.add_argument("--formats", nargs="+", default=["ros2", "json"], choices=["ros2", "json"])
    ap.add_argument("--no-analyze", action="store_true")
    args = ap.parse_args()
    args.dir.mkdir(parents=True, exist_ok=True)
    check_cdr_encoding()
    warm_up(args.dir)
    for kind in args.formats:
        print(f"{kind}: {args.pairs} message pairs", flush=True)
        big = log_file(args.dir, kind, args.pairs)
        res = {"file_mib": big.stat().st_size / 2**20, **read_rates(big, args.pairs)}
        small = log_file(args.dir, kind, args.compare_pairs)
        res.update(compare_rates(small, args.compare_pairs))
        print(json.dumps({kind: res}, indent=1), flush=True)
        if not args.no_analyze:
            for preset in (None, "paper"):
                got = analyze(big, args.pairs, preset)
                print(json.dumps({f"{kind} analyze {preset or 'default'}": got}), flush=True)
    print(f"rss of this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB"
          f"; cpu count {os.cpu_count()}")


if __name__ == "__main__":
    main()
