"""The good material the hostile cases are made from: simulated logs (by the real
``fdi-audit simulate``), a populated base registry (two analysed logs, three clusters, one
label) and its export; ``write_ros2`` writes ROS 2 MCAPs with mcap_ros2."""

from __future__ import annotations

import io
import json
import shutil
import sqlite3
from pathlib import Path

import numpy as np

from .harness import FDI, Context, child_env, run_process

JOINT_STATE = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
ROS2_SELECT = ["--input", "/cmd:data", "--output", "/joint_states:position[name=servo]"]
T0_NS = 1_700_000_000_000_000_000


def tool(ctx: Context, *argv: str, timeout: float = 900) -> None:
    """Make an input with the tool itself; no memory guard (it is not a case) and a timeout
    for a loaded machine."""
    proc = run_process([str(FDI), *argv], ctx.inputs, child_env({"FDI_AUDIT_REGISTRY": str(ctx.inputs / "scratch.sqlite")}),
                       timeout, memory_kill_mb=float("inf"))
    if proc.exit != 0:
        raise RuntimeError(f"fdi-audit {' '.join(argv)} failed ({proc.exit}): {proc.stderr[-500:]}")


def load_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    return data[:, 0], data[:, 1], data[:, 2]


def write_ros2(path: Path, t, u, y, compression: str = "zstd", chunk_size: int = 16 * 1024,
               restart_at: int | None = None) -> bytes:
    """u as std_msgs/Float64 on /cmd, y as JointState position[name=servo] on
    /joint_states; ``restart_at``: log times restart from 0 at that sample (episodes)."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer as Ros2Writer

    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    f = io.BytesIO()
    w = Ros2Writer(f, compression=comp, chunk_size=chunk_size)
    fl = w.register_msgdef("std_msgs/msg/Float64", "float64 data")
    js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
    for k, (tk, a, b) in enumerate(zip(t.tolist(), u.tolist(), y.tolist())):
        if restart_at is not None and k >= restart_at:
            tk = tk - t[restart_at]
        ns = T0_NS + round(tk * 1e9)
        w.write_message("/cmd", fl, {"data": a}, log_time=ns, publish_time=ns, sequence=k)
        w.write_message("/joint_states", js, {
            "header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "base"},
            "name": ["wheel", "servo"], "position": [0.0, b], "velocity": [0.0, 0.0], "effort": []},
            log_time=ns, publish_time=ns, sequence=k)
    w.finish()
    data = f.getvalue()
    if path is not None:
        Path(path).write_bytes(data)
    return data


class Inputs:
    """Paths of the good material, made on first use."""

    def __init__(self, ctx: Context):
        self.ctx = ctx

    def _sim(self, name: str, schedule: str, seed: int) -> Path:
        return self.ctx.ensure(name, lambda p: tool(self.ctx, "simulate", "--schedule", schedule, "--snr", "40",
                                                    "--seed", str(seed), "-o", str(p)))

    @property
    def good_csv(self) -> Path:  # the material of the CSV variants: 2000 samples, 2 conditions
        return self._sim("good.csv", "nominal:20,high-friction:20", 5)

    @property
    def third_csv(self) -> Path:  # a good log not in the base registry
        return self._sim("third.csv", "nominal:30,low-armature-resistance:30", 13)

    def arrays(self):
        return load_csv(self.good_csv)

    def make_base(self) -> Path:
        """The base registry: first.csv and second.csv analysed, cluster 1 labelled; one
        file (checkpointed, no -wal)."""
        ctx = self.ctx
        first = self._sim("first.csv", "nominal:30,high-friction:30", 11)
        second = self._sim("second.csv", "high-friction:30,nominal:30,no-speed-feedback:30", 12)
        base = ctx.inputs / "base.sqlite"
        if not base.exists():
            tmp = ctx.inputs / "base-build.sqlite"
            for p in (tmp, Path(str(tmp) + "-wal"), Path(str(tmp) + "-shm")):
                p.unlink(missing_ok=True)
            tool(ctx, "analyze", str(first), str(second), "--registry", str(tmp), "-q")
            tool(ctx, "label", "1", "nominal", "--registry", str(tmp))
            con = sqlite3.connect(tmp)
            con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            con.close()
            for p in (Path(str(tmp) + "-wal"), Path(str(tmp) + "-shm")):
                p.unlink(missing_ok=True)
            shutil.move(tmp, base)
        ctx.base_registry = base
        return base

    def measure_baseline(self) -> float:
        """Peak RSS [MB] of a plain `analyze` of a good 3000-sample log into a new registry:
        the tool's own footprint, against which the other cases' memory is judged."""
        from .harness import run_process as run

        reg = self.ctx.inputs / "baseline.sqlite"
        for p in (reg, Path(str(reg) + "-wal"), Path(str(reg) + "-shm")):
            p.unlink(missing_ok=True)
        argv = [str(FDI), "analyze", str(self.third_csv), "--registry", str(reg), "-q"]
        proc = run(argv, self.ctx.inputs, child_env(), 900, memory_kill_mb=float("inf"))
        if "compiling" in proc.stderr:  # a fresh install compiled the kernels: measure again
            for p in (reg, Path(str(reg) + "-wal"), Path(str(reg) + "-shm")):
                p.unlink(missing_ok=True)
            proc = run(argv, self.ctx.inputs, child_env(), 900, memory_kill_mb=float("inf"))
        if proc.exit != 0:
            raise RuntimeError(f"the baseline analyze failed: {proc.stderr[-400:]}")
        self.ctx.baseline_mb = proc.peak_mb
        return proc.peak_mb

    @property
    def export_json(self) -> Path:
        def make(p):
            tool(self.ctx, "export", str(p), "--registry", str(self.make_base()))
        return self.ctx.ensure("export.json", make)

    def export_doc(self) -> dict:
        return json.loads(self.export_json.read_text())
