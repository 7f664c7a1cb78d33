"""``analyze --annotate``: the input MCAP copied unchanged, plus the analysis as new channels.

Copied: every schema, channel (topic, encoding, metadata) and message (log_time,
publish_time, sequence, data bytes) of the input, in file order. Added (JSON, jsonschema):

    /fdi_audit/parameters  {"k", "a1".."b_nb"}            running ARX estimate
    /fdi_audit/residuals   {"k", "energy", "statistic"}   window energy, parameter-test F
    /fdi_audit/zone        {"k", "state", "converged"}    transition | converged | guard | unexcited
    /fdi_audit/decision    {"k", "cluster", "label", "new"} cluster id, -1 outside clusters
    /fdi_audit/events      foxglove.Log                   zone entered / change point / cluster decided / unexcited

and metadata records ``fdi_audit`` (tool, version), ``fdi_audit.config`` (JSON) and
``fdi_audit.source`` (path, sha256). For CSV input the new file holds the aligned u, y on
``/fdi_audit/signals`` instead of the copied channels."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import Writer

from fdi_audit.errors import LogWriteError
from fdi_audit.logs.output_file import replaced_whole
from fdi_audit.report.json_report import finite
from fdi_audit.report.trace import LogView

LOG_LEVELS = {"UNKNOWN": 0, "DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}

#: the foxglove.Log JSON schema (foxglove/schemas jsonschema/Log.json, same fields and types)
FOXGLOVE_LOG_SCHEMA = {
    "title": "foxglove.Log", "description": "A log message", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "description": "Timestamp of log message",
                      "properties": {"sec": {"type": "integer", "minimum": 0},
                                     "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}},
        "level": {"title": "foxglove.LogLevel", "description": "Log level",
                  "oneOf": [{"title": k, "const": v} for k, v in LOG_LEVELS.items()]},
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
}

TOPICS = ("/fdi_audit/parameters", "/fdi_audit/residuals", "/fdi_audit/zone",
          "/fdi_audit/decision", "/fdi_audit/events")


def _object_schema(title: str, props: dict[str, dict]) -> bytes:
    return json.dumps({"title": title, "type": "object", "properties": props,
                       "required": list(props)}).encode()


def log_message(ns: int, level: str, message: str, source: str) -> dict:
    """A foxglove.Log message at ``ns`` nanoseconds."""
    return {"timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
            "level": LOG_LEVELS[level], "message": message, "name": "fdi-audit",
            "file": source, "line": 0}


def events(view: LogView, t0_ns: int) -> list[tuple[int, dict]]:
    """(log_time ns, foxglove.Log) for every transition zone, unexcited span and decided segment."""
    labels, name = view.labels, Path(view.path).name
    out = []
    for s in view.segments:
        at = t0_ns + round(view.seconds(s.start) * 1e9)
        if s.kind == "unexcited":
            out.append((at, log_message(at, "WARNING", f"unexcited input {view.seconds(s.start):.2f}-"
                                        f"{view.seconds(s.end):.2f} s: the input does not excite the "
                                        "model, not classified", name)))
        elif s.kind == "transition":
            what = (f"{s.test} test fired at {view.seconds(s.detected_at):.2f} s" if s.detected_at is not None
                    else "next to unexcited input, no test fired" if s.test == "unexcited"
                    else "start-up transient")
            out.append((at, log_message(at, "WARNING", f"transition zone {view.seconds(s.start):.2f}-"
                                        f"{view.seconds(s.end):.2f} s: {what}", name)))
            if s.change_at is not None:
                when = t0_ns + round(view.seconds(s.change_at) * 1e9)
                lo, hi = (view.seconds(k) for k in s.change_ci)
                out.append((when, log_message(when, "WARNING", f"change point at {view.seconds(s.change_at):.2f} s "
                                              f"(interval {lo:.2f}-{hi:.2f} s)", name)))
        elif s.kind == "guard":
            out.append((at, log_message(at, "INFO", f"guard zone from {view.seconds(s.start):.2f} s: "
                                        "not decided yet", name)))
        else:
            label = labels.get(s.cluster)
            text = f"cluster {s.cluster}" + (f" ({label})" if label else " (no label)")
            level = "ERROR" if s.new_cluster else "INFO"
            text = ("NEW " if s.new_cluster else "") + text
            q = s.distance
            q = f"Q = {q:.3g}" if q is not None and math.isfinite(q) else "first pattern"
            out.append((at, log_message(at, level, f"{text} from {view.seconds(s.start):.2f} s, {q}", name)))
    return out


class _Annotator:
    def __init__(self, writer: Writer, view: LogView):
        self.w, self.view = writer, view
        num = {"type": ["number", "null"]}
        k = {"type": "integer"}
        specs = {
            "/fdi_audit/parameters": ("fdi_audit.Parameters", {"k": k} | {n: num for n in view.names}),
            "/fdi_audit/residuals": ("fdi_audit.Residuals", {"k": k, "energy": num, "statistic": num}),
            "/fdi_audit/zone": ("fdi_audit.Zone", {"k": k, "state": {"type": "string"},
                                                   "converged": {"type": "boolean"}}),
            "/fdi_audit/decision": ("fdi_audit.Decision", {"k": k, "cluster": k,
                                                           "label": {"type": ["string", "null"]},
                                                           "new": {"type": "boolean"}}),
        }
        self.channels = {}
        for topic, (title, props) in specs.items():
            sid = writer.register_schema(title, "jsonschema", _object_schema(title, props))
            self.channels[topic] = writer.register_channel(topic, "json", sid)
        sid = writer.register_schema("foxglove.Log", "jsonschema", json.dumps(FOXGLOVE_LOG_SCHEMA).encode())
        self.channels["/fdi_audit/events"] = writer.register_channel("/fdi_audit/events", "json", sid)
        self.seq = {topic: 0 for topic in self.channels}

    def add(self, topic: str, ns: int, msg: dict) -> None:
        self.w.add_message(self.channels[topic], log_time=ns, publish_time=ns,
                           sequence=self.seq[topic], data=json.dumps(msg).encode())
        self.seq[topic] += 1

    def write(self, t0_ns: int) -> None:
        v = self.view
        decision, kinds, labels = v.decision(), v.kind_at(), v.labels
        new = v.new_clusters
        evs = sorted(events(v, t0_ns), key=lambda ev: ev[0])  # a change point lies inside its zone
        e = 0
        for i, k in enumerate(v.k.tolist()):
            ns = t0_ns + round(v.t[i] * 1e9)
            while e < len(evs) and evs[e][0] <= ns:
                self.add("/fdi_audit/events", *evs[e])
                e += 1
            self.add("/fdi_audit/parameters", ns, {"k": k} | {n: finite(x) for n, x in zip(v.names, v.theta[i])})
            self.add("/fdi_audit/residuals", ns, {"k": k, "energy": finite(v.energy[i]),
                                                  "statistic": finite(v.statistic[i])})
            self.add("/fdi_audit/zone", ns, {"k": k, "state": kinds[i], "converged": bool(v.converged[i])})
            c = -1 if np.isnan(decision[i]) else int(decision[i])
            self.add("/fdi_audit/decision", ns, {"k": k, "cluster": c, "label": labels.get(c),
                                                 "new": c in new})
        for ev in evs[e:]:
            self.add("/fdi_audit/events", *ev)


def _metadata(w: Writer, view: LogView, config: dict, sha256: str) -> None:
    from fdi_audit import __version__

    w.add_metadata("fdi_audit", {"tool": "fdi-audit", "version": str(__version__)})
    w.add_metadata("fdi_audit.config", {"json": json.dumps(config, sort_keys=True)})
    w.add_metadata("fdi_audit.source", {"path": str(view.path), "sha256": sha256})


def _copy(src, w: Writer) -> None:
    """Copy schemas, channels and messages of the open MCAP ``src`` into ``w``, file order."""
    reader = make_reader(src)
    summary = reader.get_summary()
    if summary is not None and summary.channels:
        messages = reader.iter_messages(log_time_order=False)
    else:
        src.seek(0)
        messages = NonSeekingReader(src).iter_messages(log_time_order=False)
    schemas: dict[int, int] = {0: 0}
    channels: dict[int, int] = {}
    for schema, channel, message in messages:
        if channel.id not in channels:
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            channels[channel.id] = w.register_channel(
                channel.topic, channel.message_encoding,
                schemas[schema.id if schema is not None else 0], dict(channel.metadata))
        w.add_message(channels[channel.id], log_time=message.log_time, data=message.data,
                      publish_time=message.publish_time, sequence=message.sequence)


def annotate(view: LogView, log, out: str | Path, config: dict) -> Path:
    """Write ``out``: the input log (``log``: LogData; MCAP copied, CSV as u/y messages)
    plus the annotations of ``view``. Returns ``out``."""
    from fdi_audit.logs.reader import MCAP_MAGIC
    from fdi_audit.logs.writers import SAMPLE_SCHEMA, SCHEMA_NAME

    out, src_path = Path(out), Path(log.path)
    if out.resolve() == src_path.resolve():
        raise LogWriteError(f"--annotate {out} would overwrite the input log; pick another file name")
    with open(src_path, "rb") as f:
        is_mcap = f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    t0_ns = round(log.t0 * 1e9) if is_mcap else 0
    with replaced_whole(out, "wb") as fout:
        w = Writer(fout)
        w.start(profile="", library="fdi-audit")
        if is_mcap:
            with open(src_path, "rb") as src:
                _copy(src, w)
        else:
            sid = w.register_schema(SCHEMA_NAME, "jsonschema", json.dumps(SAMPLE_SCHEMA).encode())
            cid = w.register_channel("/fdi_audit/signals", "json", sid)
            for k, (tk, uk, yk) in enumerate(zip(log.t.tolist(), log.u.tolist(), log.y.tolist())):
                ns = round(tk * 1e9)
                w.add_message(cid, log_time=ns, publish_time=ns, sequence=k,
                              data=json.dumps({"t": tk, "u": uk, "y": yk}).encode())
        _Annotator(w, view).write(t0_ns)
        _metadata(w, view, config, log.sha256)
        w.finish()
    return out
