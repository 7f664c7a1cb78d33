"""MCAP logs with JSON-encoded channels: u and y are fields of the same message.

Selectors are a field name (``u``) or ``TOPIC:FIELD`` (``/servo:u``) to pick one topic.
Time base: the message ``log_time`` [ns], unless ``time_col`` names a field of the messages,
which is then read in ``time_unit``; a ``time_col`` that is not a field falls back to log_time.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

from fdi_audit.errors import FdiAuditError, LogDataError, LogReadError, SelectorError
from fdi_audit.logs.data import (LogData, check_sample_time, listing, one_line, sha256_file,
                                 time_divisor)
from fdi_audit.logs.validate import check_finite, timebase

#: what the mcap package raises on damaged input (lz4: RuntimeError; bad seeks: OSError)
_CORRUPT = (McapError, struct.error, ValueError, EOFError, KeyError, IndexError, RuntimeError,
            OverflowError, MemoryError, OSError, zstandard.ZstdError)
_MAX_LISTED = 20


def _split(selector: str) -> tuple[str | None, str]:
    """'/topic:field' -> ('/topic', 'field'); 'field' -> (None, 'field')."""
    if ":" in selector:
        topic, field = selector.rsplit(":", 1)
        return topic, field
    return None, selector


class _Source:
    """Message iteration over an open MCAP file; linear when the summary lacks channels."""

    def __init__(self, f):
        self.f = f
        self.reader = make_reader(f)
        summary = self.reader.get_summary()
        self.indexed = summary is not None and bool(summary.channels)
        self.channels = list(summary.channels.values()) if self.indexed else None

    def messages(self, topics, log_time_order):
        if self.indexed:
            return self.reader.iter_messages(topics=topics, log_time_order=log_time_order)
        self.f.seek(0)
        return NonSeekingReader(self.f).iter_messages(topics=topics, log_time_order=log_time_order)

    def json_fields(self, source: str) -> dict[str, list[str]]:
        """{topic: top-level keys of its first message} for every JSON channel."""
        first: dict[str, object] = {}
        if self.indexed:
            topics = sorted({c.topic for c in self.channels if c.message_encoding == "json"})
            others = sorted({f"{c.topic} [{c.message_encoding}]" for c in self.channels
                             if c.message_encoding != "json"})
            for topic in topics:
                for _, _, msg in self.messages([topic], log_time_order=False):
                    first[topic] = msg.data
                    break
        else:
            topics_set, others_set = set(), set()
            for _, ch, msg in self.messages(None, log_time_order=False):
                if ch.message_encoding != "json":
                    others_set.add(f"{ch.topic} [{ch.message_encoding}]")
                    continue
                topics_set.add(ch.topic)
                first.setdefault(ch.topic, msg.data)
            topics, others = sorted(topics_set), sorted(others_set)
        if not topics:
            if not others:
                raise LogDataError(f"{source} contains no messages; record or export a log with "
                                   f"JSON messages carrying the input and output")
            raise LogReadError(f"{source} has no JSON-encoded channel (found: "
                               f"{listing(others, _MAX_LISTED)}); only JSON MCAP channels are "
                               f"supported yet: re-export the signals as JSON messages")
        if not first:
            raise LogDataError(f"the JSON channels of {source} ({listing(topics)}) have no "
                               f"messages; record or export a log with messages on them")
        fields = {}
        for topic, data in first.items():
            try:
                msg = json.loads(data)
            except ValueError:
                msg = None
            fields[topic] = list(msg) if isinstance(msg, dict) else []
        return fields


def _select(fields: dict[str, list[str]], input_col: str, output_col: str, source: str) -> str:
    """The one topic whose messages carry both the input and the output field."""
    (it, inf), (ot, outf) = _split(input_col), _split(output_col)
    if it and ot and it != ot:
        raise SelectorError(f"--input is on {it} but --output on {ot}; both fields must be in the "
                            f"same message for now: pick one topic for both")
    want = it or ot
    cands = [tp for tp, keys in fields.items()
             if (want is None or tp == want) and inf in keys and outf in keys]
    if not cands:
        pairs = [f"{tp}:{k}" for tp, keys in fields.items() for k in keys]
        where = f" on {want}" if want else ""
        raise SelectorError(f"no JSON channel of {source}{where} has both fields {inf!r} and "
                            f"{outf!r}; available topic:field pairs: "
                            f"{listing(pairs, _MAX_LISTED)}; pass "
                            f"--input TOPIC:FIELD --output TOPIC:FIELD (one topic for both)")
    if len(cands) > 1:
        raise SelectorError(f"fields {inf!r} and {outf!r} are on several topics of {source}: "
                            f"{listing(cands)}; pick one, e.g. --input {cands[0]}:{inf} "
                            f"--output {cands[0]}:{outf}")
    return cands[0]


def _fits_float(v: int | float) -> bool:
    try:
        float(v)
        return True
    except OverflowError:
        return False


def _numbers(values: list, field: str, topic: str, source: str) -> np.ndarray:
    """JSON numbers as float64, shape (n,); raises naming the first non-number."""
    bad = next((i for i, v in enumerate(values) if type(v) not in (int, float)), None)
    if bad is None:
        try:
            return np.fromiter(values, dtype=np.float64, count=len(values))
        except OverflowError:
            bad = next(i for i, v in enumerate(values) if not _fits_float(v))
    raise LogDataError(f"field {field!r} of message {bad + 1} on {topic} of {source} is "
                       f"{one_line(repr(values[bad]), 40)}, not a float64 number; fix the "
                       f"exporter so every message carries a number")


def read_mcap(path: str | Path, *, time_col: str | None = "t", input_col: str = "u",
              output_col: str = "y", time_unit: str = "s",
              sample_time: float | None = None) -> LogData:
    """Read an MCAP log; see the module docstring for selectors and time base."""
    divisor = time_divisor(time_unit)
    sample_time = check_sample_time(sample_time)
    path = Path(path)
    source = path.name
    try:
        f = open(path, "rb")
    except OSError as e:
        raise LogReadError(f"cannot read {source}: {e.strerror or e}; check that the file "
                           f"exists and is readable") from None
    try:
        with f:
            src = _Source(f)
            fields = src.json_fields(source)
            topic = _select(fields, input_col, output_col, source)
            tfield = None
            if time_col is not None:
                tt, tf = _split(time_col)
                if tt is not None and (tt != topic or tf not in fields[topic]):
                    raise SelectorError(f"time field {time_col!r} not found in {source}; fields "
                                        f"of {topic}: {listing(fields[topic])}; pass --time "
                                        f"{topic}:FIELD, or leave --time unset to use log_time")
                tfield = tf if tf in fields[topic] else None
            names = [_split(input_col)[1], _split(output_col)[1]] + ([tfield] if tfield else [])
            cols: list[list] = [[] for _ in names]
            log_times: list[int] = []
            for k, (_, _, msg) in enumerate(src.messages([topic], log_time_order=False)):
                try:
                    d = json.loads(msg.data)
                    for c, name in zip(cols, names):
                        c.append(d[name])
                except (ValueError, KeyError, TypeError):
                    raise LogDataError(f"message {k + 1} on {topic} of {source} is not a JSON "
                                       f"object with fields {', '.join(map(repr, names))}; every "
                                       f"message on the topic must carry them") from None
                log_times.append(msg.log_time)
    except FdiAuditError:
        raise
    except _CORRUPT as e:
        detail = f"{type(e).__name__}: {one_line(e, 120)}" if str(e) else type(e).__name__
        raise LogReadError(f"{source} is corrupt or truncated ({detail}); re-export or "
                           f"re-record it (salvaging damaged MCAP files is not supported yet)"
                           ) from None
    order = np.argsort(np.asarray(log_times, dtype=np.int64), kind="stable")  # file order on ties
    if np.any(order[1:] < order[:-1]):
        cols, log_times = [[c[i] for i in order] for c in cols], [log_times[i] for i in order]
    u, y = (_numbers(c, n, topic, source) for c, n in zip(cols[:2], names[:2]))
    locate = lambda i: f"message {i + 1} on {topic}"  # noqa: E731
    check_finite(u, f"field {names[0]!r}", source=source, locate=locate)
    check_finite(y, f"field {names[1]!r}", source=source, locate=locate)
    if tfield:
        tvals = cols[2] if sample_time is None else cols[2][:1]  # with sample_time: t0 only
        if sample_time is not None and type(tvals[0]) not in (int, float):
            tvals = [0.0]
        raw, div, tname = _numbers(tvals, tfield, topic, source), divisor, f"field {tfield!r}"
    else:
        raw, div, tname = np.asarray(log_times, dtype=np.int64), 1e9, "log_time"
    t, ts, t0 = timebase(raw, div, len(u), sample_time, source=source, name=tname, locate=locate)
    return LogData(str(path), t, u, y, ts, t0, sha256_file(path))
