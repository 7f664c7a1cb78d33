"""Log readers yielding uniform (t, u, y) arrays, and writers for CSV, MCAP and ground truth."""

import importlib

from fdi_audit.logs.align import align
from fdi_audit.logs.data import TIME_UNITS, LogData
from fdi_audit.logs.reader import read_log, stream_log
from fdi_audit.logs.shared_stream import feed_log

# loaded on first use: the MCAP libraries (writer, zstd, lz4) are not needed to analyse a CSV
_LAZY = {"format_inspect": "inspect", "inspect_log": "inspect", "write_csv": "writers",
         "write_log": "writers", "write_mcap": "writers", "write_truth": "writers"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"fdi_audit.logs.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["LogData", "TIME_UNITS", "align", "feed_log", "format_inspect",
           "inspect_log", "read_log", "stream_log", "write_csv", "write_log", "write_mcap",
           "write_truth"]
