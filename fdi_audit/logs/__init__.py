"""Log readers yielding uniform (t, u, y) arrays, and writers for CSV, MCAP and ground truth."""

from fdi_audit.logs.align import align
from fdi_audit.logs.data import TIME_UNITS, LogData
from fdi_audit.logs.inspect import format_inspect, inspect_log
from fdi_audit.logs.csv_stream import feed_log
from fdi_audit.logs.reader import content_sha256, read_log, stream_log
from fdi_audit.logs.writers import write_csv, write_log, write_mcap, write_truth

__all__ = ["LogData", "TIME_UNITS", "align", "content_sha256", "feed_log", "format_inspect",
           "inspect_log", "read_log", "stream_log", "write_csv", "write_log", "write_mcap",
           "write_truth"]
