"""``inspect_log(path) -> dict``: what a log holds, so a user can pick selectors.

MCAP: per channel the topic, encodings, message count, rate [Hz], time span [s] and the
selectors of the numeric fields of its first message. CSV: columns, which are numeric, row
count and the span/rate of a time column named t/time/timestamp. ``format_inspect`` renders
the dict as text (without its ``warnings``, which go to stderr); the dict itself is the
``--json`` output.
"""

from __future__ import annotations

import os
from contextlib import closing
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv

from fdi_audit.errors import FdiAuditError, LogDataError, LogReadError
from fdi_audit.logs.csv_source import MAX_LINE, split_cells, is_number, read_head, sniff
from fdi_audit.logs.data import one_line, open_log_file
from fdi_audit.logs.fields import numeric_paths
from fdi_audit.logs.mcap_decode import Decoders
from fdi_audit.logs.mcap_file import CORRUPT, MAX_PAYLOAD, ScanState, survey
from fdi_audit.logs.mcap_walk import scan

MCAP_MAGIC = b"\x89MCAP0\r\n"
TIME_NAMES = ("t", "time", "timestamp", "stamp")


def inspect_log(path: str | Path) -> dict:
    """Summary dict of the CSV or MCAP log at ``path`` (see module docstring)."""
    p = Path(path)
    with open_log_file(p, "pass a CSV or MCAP log file") as f:  # refuses FIFOs, devices
        try:
            magic = f.read(len(MCAP_MAGIC))
        except OSError as e:
            raise LogReadError(f"cannot read {p}: {e.strerror or e}; check the path") from None
    return _mcap(p) if magic == MCAP_MAGIC else _csv(p)


def _mcap(p: Path) -> dict:
    warnings: list[str] = []
    chans: dict[str, dict] = {}
    times: dict[str, list[int]] = {}  # topic: [messages, first, last log_time]
    decoders = Decoders(p.name)
    with open(p, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        survey(f, size, p.name)
        state = ScanState(size)
        try:
            for ch, msg in scan(f, size, warnings, state, p.name):
                c = chans.get(ch.topic)
                if c is None:
                    c = chans[ch.topic] = _channel(ch, state.schema_of(ch), msg, decoders)
                    times[ch.topic] = [0, msg.log_time, msg.log_time]
                tally = times[ch.topic]
                tally[0] += 1
                if msg.log_time < tally[1]:
                    tally[1] = msg.log_time
                elif msg.log_time > tally[2]:
                    tally[2] = msg.log_time
        except CORRUPT as e:
            warnings.append(f"{p.name}: reading stopped ({type(e).__name__})")
    for topic, c in chans.items():
        c["messages"], c["first"], c["last"] = times[topic]
        span = (c["last"] - c["first"]) / 1e9
        c["rate_hz"] = (c["messages"] - 1) / span if span > 0 else None
        c["first"], c["last"] = c["first"] / 1e9, c["last"] / 1e9
    starts = [c["first"] for c in chans.values()]
    ends = [c["last"] for c in chans.values()]
    return {"path": str(p), "format": "mcap", "bytes": size, "complete": state.complete,
            "messages": sum(c["messages"] for c in chans.values()),
            "time_span": _span(starts, ends), "channels": sorted(chans.values(),
                                                                 key=lambda c: c["topic"]),
            "warnings": warnings}


def _channel(ch, schema, msg, decoders) -> dict:
    """The inspect entry of channel ``ch`` from its first message ``msg`` (without counts)."""
    c = {"topic": ch.topic, "message_encoding": ch.message_encoding,
         "schema": schema.name if schema else None,
         "schema_encoding": schema.encoding if schema else None,
         "messages": 0, "first": 0, "last": 0, "fields": [], "decodable": True, "note": None}
    why = decoders.why_unsupported(ch, schema)
    if why is None and msg.data is None:
        why = f"messages over {MAX_PAYLOAD / 2**20:g} MiB, too large to decode"
    try:
        if why:
            raise LogReadError(why)
        c["fields"] = [f"{ch.topic}:{x}" for x in
                       numeric_paths(decoders.decode(ch, schema, msg.data))]
    except FdiAuditError as e:
        c["decodable"], c["note"] = False, str(e)
    return c


def _span(starts, ends) -> dict | None:
    if not starts:
        return None
    a, b = min(starts), max(ends)
    return {"start": a, "end": b, "duration": b - a}


def _csv(p: Path) -> dict:
    """Columns, rows and the time span of a CSV, sniffed as the reader sniffs it
    (``csv_source.sniff``: it refuses what the reader refuses) and counted by pyarrow."""
    with open_log_file(p, "pass a CSV or MCAP log file") as f:
        try:
            head, ended = read_head(f)
        except OSError as e:
            raise LogReadError(f"cannot read {p}: {e.strerror or e}; check the path") from None
        try:
            d = sniff(head, ended, p.suffix.lower(), p.name)
        except LogDataError:  # no header row
            raise LogReadError(f"{p.name} is empty; nothing to inspect") from None
        header = d.header
        first = d.sample if d.sample is not None else _first_row(f, d, p.name)
        numeric = [h for i, h in enumerate(header) if first is not None and i < len(first) and is_number(first[i])]
        tcol = next((h for h in header if h.lower() in TIME_NAMES and h in numeric), None)
        f.seek(d.offset)
        n, last = _rows(f, d, header.index(tcol) if tcol else 0, p.name)
    doc = {"path": str(p), "format": "csv", "delimiter": d.delimiter, "columns": header,
           "numeric_columns": numeric, "rows": n, "time_column": None, "time_span": None,
           "rate_hz": None, "warnings": []}
    if tcol and last is not None and n:
        a, b = float(first[header.index(tcol)]), (float(last) if is_number(last) else None)
        if b is not None:
            doc["time_column"], doc["time_span"] = tcol, _span([a], [b])
            doc["rate_hz"] = (n - 1) / (b - a) if b > a else None
    return doc


def _first_row(f, d, source: str) -> list[str] | None:
    """The cells of the first data row (at ``d.offset``) when the head was too short to hold
    it: one line, at most ``MAX_LINE`` bytes."""
    f.seek(d.offset)
    line = f.readline(MAX_LINE).decode("utf-8", "replace")
    return [c.strip() for c in split_cells(line, d.delimiter, source)] if line.strip() else None


def _rows(f, d, column: int, source: str) -> tuple[int, str | None]:
    """(rows with the header's number of fields, the text of the last one's cell in
    ``column``) of the data rows from ``f``'s position, read by pyarrow, which converts that
    column only (a wide file stays small); other rows are left out, as blank and comment
    lines."""
    names = [f"c{i}" for i in range(len(d.header))]
    try:
        reader = pacsv.open_csv(
            f, read_options=pacsv.ReadOptions(use_threads=False, column_names=names),
            parse_options=pacsv.ParseOptions(delimiter=d.delimiter,
                                             invalid_row_handler=lambda row: "skip"),
            convert_options=pacsv.ConvertOptions(include_columns=[names[column]],
                                                 column_types={names[column]: pa.string()},
                                                 strings_can_be_null=False))
        n, last = 0, None
        with closing(reader):
            for batch in reader:
                if batch.num_rows:
                    n += batch.num_rows
                    last = batch.column(0)[-1].as_py().strip()
        return n, last
    except pa.ArrowInvalid as e:
        if "Empty CSV file" in str(e):
            return 0, None
        if "straddling object" in str(e):
            raise LogReadError(f"{source} has a row longer than 1 MB; check its quoting and "
                               f"line ends or re-export it") from None
        raise LogReadError(f"{source} is not a readable CSV or MCAP log ({one_line(e, 120)}); "
                           f"pass a CSV with a header row or an MCAP file") from None


def format_inspect(doc: dict) -> str:
    """Human-readable text of an ``inspect_log`` dict."""
    out = [f"{doc['path']} ({doc['format']})"]
    span = doc.get("time_span")
    if span:
        out.append(f"  time span: {span['duration']:.6g} s (from {span['start']:.6f})")
    if doc["format"] == "mcap":
        out.append(f"  {doc['messages']} messages, {len(doc['channels'])} channel(s)"
                   + ("" if doc["complete"] else ", file incomplete"))
        for c in doc["channels"]:
            rate = f"{c['rate_hz']:.4g} Hz" if c["rate_hz"] else "-"
            out.append(f"  {c['topic']}  [{c['message_encoding']}"
                       f"{', ' + c['schema'] if c['schema'] else ''}]  {c['messages']} msgs, "
                       f"{rate}")
            if not c["decodable"]:
                out.append(f"      cannot decode: {c['note']}")
            for sel in c["fields"]:
                out.append(f"      {sel}")
    else:
        rate = f", {doc['rate_hz']:.4g} Hz" if doc["rate_hz"] else ""
        out.append(f"  {doc['rows']} rows{rate}; columns (numeric marked *):")
        out.append("      " + ", ".join(c + ("*" if c in doc["numeric_columns"] else "")
                                         for c in doc["columns"]))
    return "\n".join(out)
