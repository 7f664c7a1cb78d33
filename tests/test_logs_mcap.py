"""MCAP round trips through the real writers (JSON, ROS 2, protobuf) against the same data
in CSV: same samples, same segments; selectors, header time, alignment of two topics."""

from __future__ import annotations

import json

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool
from google.protobuf.message_factory import GetMessageClass
from mcap.writer import CompressionType, IndexType, Writer
from mcap_protobuf.writer import Writer as ProtoWriter
from mcap_ros2.writer import Writer as Ros2Writer

from fdi_audit.analysis import analyze
from fdi_audit.config import load_config
from fdi_audit.errors import SelectorError
from fdi_audit.logs import read_log, write_csv
from fdi_audit.sim import parse_schedule, simulate

T0_NS = 1_700_000_000_000_000_000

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


def _proto_sample():
    F = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(name="fdi_test/sample.proto", package="fdi_test")
    m = fdp.message_type.add(name="Sample")
    m.field.add(name="u", number=1, type=F.TYPE_DOUBLE, label=F.LABEL_OPTIONAL)
    m.field.add(name="y", number=2, type=F.TYPE_DOUBLE, label=F.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return GetMessageClass(pool.FindMessageTypeByName("fdi_test.Sample"))


Sample = _proto_sample()
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


def ns_of(t):
    return [T0_NS + round(x * 1e9) for x in t]


def write_json(path, t, u, y, *, compression="zstd", chunked=True, summary=True):
    with open(path, "wb") as f:
        w = Writer(f, compression=COMPRESSIONS[compression], use_chunking=chunked,
                   chunk_size=16 * 1024, use_summary_offsets=summary, use_statistics=summary,
                   index_types=IndexType.ALL if summary else IndexType.NONE,
                   repeat_channels=summary, repeat_schemas=summary)
        w.start()
        sid = w.register_schema("fdi.Sample", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/servo", "json", sid)
        for k, (ns, a, b) in enumerate(zip(ns_of(t), u.tolist(), y.tolist())):
            w.add_message(cid, log_time=ns, publish_time=ns, sequence=k,
                          data=json.dumps({"u": a, "y": b}).encode())
        w.finish()
    return path


def write_ros2(path, t, u, y, *, compression="zstd", jitter_ns=None):
    """u as std_msgs/Float64 on /cmd, y as JointState position[1] ("servo") on /joint_states
    with header.stamp = the true sample time and log_time = stamp + ``jitter_ns``."""
    with open(path, "wb") as f:
        w = Ros2Writer(f, compression=COMPRESSIONS[compression], chunk_size=16 * 1024)
        fl = w.register_msgdef("std_msgs/msg/Float64", "float64 data")
        js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        for k, (ns, a, b) in enumerate(zip(ns_of(t), u.tolist(), y.tolist())):
            w.write_message("/cmd", fl, {"data": a}, log_time=ns, sequence=k)
            stamp = {"sec": ns // 10**9, "nanosec": ns % 10**9}
            late = 0 if jitter_ns is None else int(jitter_ns[k])
            w.write_message("/joint_states", js, {
                "header": {"stamp": stamp, "frame_id": "base"}, "name": ["wheel", "servo"],
                "position": [0.0, b], "velocity": [0.0, 0.0], "effort": []},
                log_time=ns + late, sequence=k)
        w.finish()
    return path


def write_proto(path, t, u, y, *, compression="zstd"):
    with open(path, "wb") as f:
        w = ProtoWriter(f, compression=COMPRESSIONS[compression], chunk_size=16 * 1024)
        for k, (ns, a, b) in enumerate(zip(ns_of(t), u.tolist(), y.tolist())):
            w.write_message("/servo", Sample(u=a, y=b), log_time=ns, publish_time=ns, sequence=k)
        w.finish()
    return path


@pytest.fixture(scope="module")
def sim():
    return simulate(parse_schedule("nominal:30,high-friction:30"), seed=3, snr_db=40)


@pytest.fixture(scope="module")
def reference(sim, tmp_path_factory):
    p = tmp_path_factory.mktemp("ref") / "run.csv"
    write_csv(p, sim.t, sim.u, sim.y)
    return read_log(p), segments(p)


def segments(path, **sel):
    from fdi_audit.analysis import Selectors
    res = analyze([str(path)], load_config(), Selectors(**sel))
    return [(s.kind, s.start, s.end, s.cluster) for s in res.logs[0].segments]


LAYOUTS = [("json", dict(compression=c, chunked=True, summary=s))
           for c in COMPRESSIONS for s in (True, False)] + \
          [("json", dict(chunked=False, summary=True)),
           ("json", dict(chunked=False, summary=False)),
           ("ros2", dict(compression="zstd")), ("ros2", dict(compression="lz4")),
           ("ros2", dict(compression="none")), ("proto", dict(compression="zstd")),
           ("proto", dict(compression="lz4"))]
SELECT = {"json": {}, "proto": {},
          "ros2": dict(input="/cmd:data", output="/joint_states:position[name=servo]")}
WRITE = {"json": write_json, "ros2": write_ros2, "proto": write_proto}


@pytest.mark.parametrize("kind,layout", LAYOUTS,
                         ids=[f"{k}-{'-'.join(f'{a}={b}' for a, b in v.items())}"
                              for k, v in LAYOUTS])
def test_round_trip_same_samples_as_csv(sim, reference, tmp_path, kind, layout):
    p = WRITE[kind](tmp_path / "run.mcap", sim.t, sim.u, sim.y, **layout)
    sel = SELECT[kind]
    log = read_log(p, input_col=sel.get("input", "u"), output_col=sel.get("output", "y"))
    ref, _ = reference
    assert np.array_equal(log.u, ref.u) and np.array_equal(log.y, ref.y)
    assert np.allclose(log.t, ref.t, atol=1e-9) and log.sample_time == pytest.approx(0.02)
    assert log.pieces == [(0, len(ref))] and log.warnings == []
    assert log.t0 == pytest.approx(T0_NS / 1e9)


@pytest.mark.parametrize("kind", ["json", "ros2", "proto"])
def test_round_trip_same_segments_as_csv(sim, reference, tmp_path, kind):
    p = WRITE[kind](tmp_path / "run.mcap", sim.t, sim.u, sim.y)
    assert segments(p, **SELECT[kind]) == reference[1]
    assert len({s[3] for s in reference[1] if s[0] == "converged"}) == 2


def test_ros2_header_time_and_jittered_log_time(sim, reference, tmp_path):
    rng = np.random.default_rng(0)
    jit = rng.uniform(0, 3e6, len(sim.t))  # y logged 0..3 ms late
    p = write_ros2(tmp_path / "j.mcap", sim.t, sim.u, sim.y, jitter_ns=jit)
    sel = dict(input_col="/cmd:data", output_col="/joint_states:position[1]")
    log = read_log(p, time_col="header", **sel)
    ref, _ = reference
    assert np.array_equal(log.y, ref.y) and np.array_equal(log.u, ref.u)
    late = read_log(p, **sel)  # log_time: resampled onto a grid, jitter reported
    assert late.sample_time == pytest.approx(0.02, rel=1e-3)
    assert 0.5e-3 < late.jitter["output"]["std"] < 1.5e-3
    assert late.jitter["input"]["max_dev"] < 1e-6
    assert np.max(np.abs(late.y - ref.y[: len(late)])) < 0.05 * np.ptp(ref.y)


def test_two_topics_different_rates_and_gap(tmp_path):
    """u at 10 Hz (held), y at 50 Hz with a 1 s hole: two pieces, nothing across the gap."""
    ty = np.arange(0, 20, 0.02)
    ty = ty[(ty < 8) | (ty >= 9)]
    tu = np.arange(0, 20, 0.1)
    with open(tmp_path / "r.mcap", "wb") as f:
        w = Ros2Writer(f)
        fl = w.register_msgdef("std_msgs/msg/Float64", "float64 data")
        events = [(round(x * 1e9), "/cmd", x) for x in tu] + \
                 [(round(x * 1e9), "/pos", 2 * x) for x in ty]
        for ns, topic, v in sorted(events):
            w.write_message(topic, fl, {"data": v}, log_time=T0_NS + ns)
        w.finish()
    log = read_log(tmp_path / "r.mcap", input_col="/cmd:data", output_col="/pos:data")
    assert log.sample_time == pytest.approx(0.02)
    assert len(log.pieces) == 2 and log.pieces[0][0] == 0 and log.pieces[-1][1] == len(log)
    assert any("gap" in w for w in log.warnings)
    a, b = log.pieces[0]
    assert np.allclose(log.y[a:b], 2 * log.t[a:b], atol=1e-9)  # linear interpolation exact
    k = log.pieces[1][0]
    assert log.t[k] - log.t[k - 1] > 0.9  # the grid jumps the gap
    held = np.floor(log.t / 0.1 + 1e-6) * 0.1  # zero-order hold of the 10 Hz command
    assert np.allclose(log.u, held, atol=1e-9)


def test_ros2_selector_errors(sim, tmp_path):
    p = write_ros2(tmp_path / "r.mcap", sim.t[:50], sim.u[:50], sim.y[:50])
    with pytest.raises(SelectorError) as e:
        read_log(p, input_col="/cmd:data", output_col="/joint_states:pos")
    assert "/joint_states:position[name=servo]" in str(e.value)
    with pytest.raises(SelectorError) as e:
        read_log(p, input_col="/cmd:data", output_col="/joint_states:position[name=elbow]")
    assert "position[name=servo]" in str(e.value)
    with pytest.raises(SelectorError) as e:
        read_log(p, input_col="/cmd:data", output_col="/joint_states:position[[1")
    assert "TOPIC:FIELD" in str(e.value)
    with pytest.raises(SelectorError) as e:
        read_log(p, input_col="/cmd:data", output_col="/cmd:data", time_col="header")
    assert "header.stamp" in str(e.value)
