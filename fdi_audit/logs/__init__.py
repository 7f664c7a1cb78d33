"""Log readers yielding uniform (t, u, y) arrays, and writers for CSV, MCAP and ground truth.

Every name loads on first use: the config imports ``logs.regular_file`` before anything
heavy, and the MCAP libraries (writer, zstd, lz4) are not needed to analyse a CSV."""

import importlib

#: public name -> the module of this package that defines it
_LAZY = {"TIME_UNITS": "data", "LogData": "data", "read_log": "reader",
         "stream_log": "reader", "feed_log": "align", "format_inspect": "inspect",
         "inspect_log": "inspect", "write_csv": "writers", "write_log": "writers", "write_mcap": "writers",
         "write_truth": "writers"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"fdi_audit.logs.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_LAZY)
