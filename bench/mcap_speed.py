"""MCAP reading speed and analyze end to end on a large two-topic log (by hand, never in the tests):

    PYTHONPATH=$PWD python bench/mcap_speed.py [--pairs 10000000] [--dir DIR] [--formats ros2 json]
                        [--no-analyze] [--no-read] [--presets default paper] [--reference]
                        [--y-lag-ns NS]

The logs: u on /u and y on /y, one message each per sample (--pairs message pairs), 20 ms
apart (y --y-lag-ns after u, default 0: the same stamps; the reading rates assume 0), written
by the mcap writer (chunked, zstd, 1 MiB chunks, summary and indexes), as ROS 2
std_msgs/msg/Float64 (CDR, checked to equal mcap_ros2's encoding) or JSON {"data": x}. The
samples are bench/speed.py's tiled servo log. Files are kept in --dir and reused.

Measured, per format:
- the bulk path alone (``mcap_walk.collect``), then ``read_mcap`` whole (bulk walk +
  sorting, alignment of the two topics, sha256), in a process whose MCAP modules are loaded;
- on a --compare-pairs prefix log: the message-by-message path and the stock mcap reader
  (``iter_decoded_messages``, the same fields);
- ``fdi-audit analyze FILE --input /u:data --output /y:data --json`` in a fresh process
  (--presets, default and paper; --registry in a temp dir; the MCAP is streamed into stage 1
  while it is read): wall time, CPU time (all threads) and peak RSS (ru_maxrss);
- with --reference, the same analyze with the log read whole and then fed to stage 1 (the
  path before streaming)."""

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
#: prints the process's peak RSS (VmHWM: ru_maxrss of a child started by fork + exec can be
#: its parent's) and CPU time (user + system, all threads) on stderr at exit (the CLI ends
#: with os._exit, which skips atexit: it is wrapped)
_USAGE = ("import atexit, os, resource, sys\n"
          "def _usage():\n"
          "    r = resource.getrusage(resource.RUSAGE_SELF)\n"
          "    hwm = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')]\n"
          "    print('peak-rss-kb', (hwm or [r.ru_maxrss])[0], 'cpu-s', r.ru_utime + r.ru_stime,\n"
          "          file=sys.stderr)\n"
          "atexit.register(_usage)\n"
          "_exit = os._exit\n"
          "def _exit_after_usage(code):\n"
          "    sys.stdout.flush()\n"
          "    _usage()\n"
          "    _exit(code)\n"
          "os._exit = _exit_after_usage\n")
_CLI = "import runpy; sys.argv[0] = 'fdi-audit'; runpy.run_module('fdi_audit', run_name='__main__')"
#: runs the CLI (argv after -c)
_RSS_WRAPPER = _USAGE + _CLI
#: the same with the MCAP read whole, then fed to stage 1 (the path before mcap_stream)
_WHOLE_WRAPPER = _USAGE + ("import fdi_audit.logs.mcap_stream as m\n"
                           "m._try_stream = lambda *args: None\n") + _CLI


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


def write_log(path: Path, kind: str, pairs: int, y_lag_ns: int = 0) -> None:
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
                add(cy, log_time=ns + y_lag_ns, publish_time=ns + y_lag_ns, data=py[k],
                    sequence=a + k)
        w.finish()
    tmp.rename(path)


def log_file(directory: Path, kind: str, pairs: int, y_lag_ns: int = 0) -> Path:
    p = directory / f"pairs-{kind}-{pairs}{f'-lag{y_lag_ns}' if y_lag_ns else ''}.mcap"
    if not p.exists():
        t = time.perf_counter()
        write_log(p, kind, pairs, y_lag_ns)
        print(f"  wrote {p} ({p.stat().st_size / 2**20:.0f} MiB) in "
              f"{time.perf_counter() - t:.0f} s", flush=True)
    return p


def read_rates(path: Path, pairs: int) -> dict:
    from fdi_audit.logs.mcap_file import ScanState
    from fdi_audit.logs.mcap_reader import _Collector, read_mcap
    from fdi_audit.logs.mcap_walk import collect
    size = path.stat().st_size
    c = _Collector(path.name, ScanState(size), [], "/u:data", "/y:data", "t", 1.0)
    t = time.perf_counter()
    with open(path, "rb") as f:
        stats = collect(f, size, c)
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


def child(cmd: list[str]) -> tuple[str, dict]:
    """Run ``cmd`` (a python -c with _USAGE); (stdout, wall_s, cpu_s, peak_rss_mb)."""
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"{cmd[3:5]} failed ({p.returncode}): {p.stderr.strip()[-300:]}")
    usage = p.stderr.rsplit("peak-rss-kb ", 1)[1].split()
    return p.stdout, {"wall_s": wall, "cpu_s": float(usage[2]),
                      "peak_rss_mb": int(usage[0]) / 1024}


def analyze(path: Path, pairs: int, preset: str | None, whole: bool = False) -> dict:
    """``fdi-audit analyze`` end to end: streamed (mcap_stream), or with ``whole`` the log
    read whole first and then fed to stage 1."""
    with tempfile.TemporaryDirectory() as reg:
        cmd = [sys.executable, "-c", _WHOLE_WRAPPER if whole else _RSS_WRAPPER, "analyze",
               str(path), "--input", "/u:data", "--output", "/y:data", "--json", "--registry",
               str(Path(reg) / "r.sqlite")]
        out, usage = child(cmd + (["--preset", preset] if preset else []))
    n = json.loads(out)["logs"][0]["samples"]
    # kept to compare the two paths' reports (e.g. with diff)
    (path.parent / f"{path.stem}-{preset or 'default'}-{'whole' if whole else 'streamed'}"
     ".json").write_text(out)
    return {**usage, "msgs_per_s": 2 * pairs / usage["wall_s"], "samples": n}


def warm_up(directory: Path) -> None:
    """Load the MCAP modules once (a small log of each format), off the clock."""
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
    ap.add_argument("--no-read", action="store_true", help="skip the reading rates")
    ap.add_argument("--presets", nargs="+", default=["default", "paper"])
    ap.add_argument("--y-lag-ns", type=int, default=0,
                    help="y stamped this many ns after u (u and y at their own times)")
    ap.add_argument("--reference", action="store_true",
                    help="also time analyze with the log read whole, then fed to stage 1")
    args = ap.parse_args()
    args.dir.mkdir(parents=True, exist_ok=True)
    check_cdr_encoding()
    warm_up(args.dir)
    for kind in args.formats:
        print(f"{kind}: {args.pairs} message pairs", flush=True)
        big = log_file(args.dir, kind, args.pairs, args.y_lag_ns)
        if not args.no_read:
            res = {"file_mib": big.stat().st_size / 2**20, **read_rates(big, args.pairs)}
            small = log_file(args.dir, kind, args.compare_pairs)
            res.update(compare_rates(small, args.compare_pairs))
            print(json.dumps({kind: res}, indent=1), flush=True)
        for preset in [] if args.no_analyze else args.presets:
            preset = None if preset == "default" else preset
            got = analyze(big, args.pairs, preset)
            print(json.dumps({f"{kind} analyze {preset or 'default'}": got}), flush=True)
            if args.reference:
                got = analyze(big, args.pairs, preset, whole=True)
                print(json.dumps({f"{kind} analyze {preset or 'default'}, read whole": got}),
                      flush=True)
    print(f"rss of this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB"
          f"; cpu count {os.cpu_count()}")


if __name__ == "__main__":
    main()
