"""``start_time(path)``: when a log begins, read from its first record only, so that a fleet
audit can order its logs before reading any of them whole."""

from __future__ import annotations

import os
from contextlib import closing
from pathlib import Path

from fdi_audit.logs.csv_source import CsvSource
from fdi_audit.logs.mcap_file import CORRUPT, ScanState, survey
from fdi_audit.logs.mcap_walk import scan
from fdi_audit.logs.reader import log_format


def start_time(path: str | Path, **selectors) -> float:
    """The time [s] of the first record of the log at ``path``: the time of its first data
    row (CSV; 0.0 without a time column) or the log_time of its first message in file order
    (MCAP; 0.0 if it holds none). ``selectors``: the keyword arguments of ``read_log``; a
    CSV whose columns are not there fails here as it would when read."""
    p = Path(path)
    if log_format(p) == "csv":
        src = CsvSource(p, **selectors)
        if src.ti is None:
            return 0.0
        if src.first_time is not None:
            return src.first_time
        with closing(src.blocks()) as blocks:  # a head too short for the first row
            next(blocks, None)  # the first block sets t0
        return src.t0
    with open(p, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        survey(f, size, p.name)
        try:
            for _, msg in scan(f, size, [], ScanState(size), p.name):
                return msg.log_time / 1e9
        except CORRUPT:
            pass
    return 0.0
