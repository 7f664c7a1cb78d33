"""Write logs (CSV, MCAP) and their ground truth, in the formats the readers accept."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.writer import Writer

from fdi_audit.errors import LogWriteError
from fdi_audit.logs.output_file import replaced_whole

HINT = "pass a file path in a writable directory"

SCHEMA_NAME = "fdi_audit.Sample"
SAMPLE_SCHEMA = {"type": "object", "title": SCHEMA_NAME,
                 "properties": {"u": {"type": "number"}, "y": {"type": "number"}},
                 "required": ["u", "y"]}


def _columns(t, u, y) -> tuple[list[float], list[float], list[float]]:
    """t, u, y as equal-length lists of Python floats (shape (n,) each)."""
    cols = [np.asarray(a, dtype=np.float64) for a in (t, u, y)]
    if any(c.ndim != 1 for c in cols) or len({c.shape for c in cols}) != 1:
        raise ValueError(f"t, u, y must be 1-D arrays of one length, got shapes "
                         f"{[c.shape for c in cols]}")
    return tuple(c.tolist() for c in cols)


def write_csv(path: str | Path, t, u, y) -> None:
    """CSV with header ``t,u,y``; floats in repr form, so reading gives identical values.
    ``t`` [s], ``u``, ``y``: shape (n,)."""
    ts, us, ys = _columns(t, u, y)
    with replaced_whole(path, "w", HINT) as f:
        f.write("t,u,y\n")
        f.writelines(f"{a!r},{b!r},{c!r}\n" for a, b, c in zip(ts, us, ys))


def write_mcap(path: str | Path, t, u, y, *, topic: str = "/servo") -> None:
    """MCAP with one JSON channel ``topic``; message k is {"u": u_k, "y": y_k} with
    log_time = publish_time = round(t_k * 1e9) ns. ``t`` [s] >= 0, ``u``, ``y``: shape (n,)."""
    ts, us, ys = _columns(t, u, y)
    if ts and min(ts) < 0:
        raise ValueError("MCAP log times are unsigned nanoseconds: t must be >= 0")
    with replaced_whole(path, "wb", HINT) as f:
        w = Writer(f)
        w.start()
        schema_id = w.register_schema(name=SCHEMA_NAME, encoding="jsonschema",
                                      data=json.dumps(SAMPLE_SCHEMA).encode())
        channel_id = w.register_channel(topic=topic, message_encoding="json",
                                        schema_id=schema_id)
        for k, (tk, uk, yk) in enumerate(zip(ts, us, ys)):
            ns = round(tk * 1e9)
            w.add_message(channel_id, log_time=ns, publish_time=ns, sequence=k,
                          data=json.dumps({"u": uk, "y": yk}).encode())
        w.finish()


def _jsonable(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def write_truth(log_path: str | Path, truth: dict) -> Path:
    """Write ``truth`` as ``<log stem>.truth.json`` beside the log; returns that path."""
    log_path = Path(log_path)
    out = log_path.with_name(log_path.stem + ".truth.json")
    text = json.dumps(truth, indent=2, sort_keys=False, default=_jsonable) + "\n"
    with replaced_whole(out, "w", HINT) as f:
        f.write(text)
    return out


def write_log(path: str | Path, t, u, y) -> None:
    """Write a .csv or .mcap log, chosen by the suffix of ``path``."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        write_csv(path, t, u, y)
    elif suffix == ".mcap":
        write_mcap(path, t, u, y)
    else:
        raise LogWriteError(f"cannot write {path}: unknown log format {suffix or '(none)'}; "
                            "name the output .csv or .mcap")
