"""``read_log``: pick the reader by content (MCAP magic) or by suffix (CSV)."""

from __future__ import annotations

from pathlib import Path

from fdi_audit.errors import LogReadError
from fdi_audit.logs.csv_reader import read_csv
from fdi_audit.logs.data import LogData
from fdi_audit.logs.mcap_reader import read_mcap

MCAP_MAGIC = b"\x89MCAP0\r\n"
CSV_SUFFIXES = (".csv", ".txt", ".tsv")
_SUPPORTED = ("supported: CSV (.csv, .tsv, .txt) and MCAP (.mcap with JSON, ROS 2 CDR or "
              "protobuf channels)")


def read_log(path: str | Path, *, time_col: str | None = "t", input_col: str = "u",
             output_col: str = "y", time_unit: str = "s",
             sample_time: float | None = None) -> LogData:
    """Read a CSV or MCAP log into uniform arrays (see ``LogData``).

    ``time_col`` names the time column / message field (None: no time column, then
    ``sample_time`` is required); its values are in ``time_unit`` (s, ms, us, ns) or, in CSV,
    ISO-8601 datetimes. A given ``sample_time`` [s] wins over the time column of rows that
    hold both u and y: t = arange(n) * sample_time. CSV: a missing ``time_col`` is an error
    unless ``sample_time`` is given. MCAP: selectors are ``TOPIC:PATH`` (``fields``), u and y
    may be on different topics; ``time_col`` may be "header" (header.stamp), "log_time",
    "publish_time" or a field, and the default "t" falls back to log_time. Irregular or
    gappy timestamps are aligned onto one grid (``align``): see ``LogData.pieces``,
    ``jitter`` and ``warnings``.
    """
    p = Path(path)
    try:
        if p.is_dir():
            raise LogReadError(f"{p} is a directory; pass a log file ({_SUPPORTED})")
        with open(p, "rb") as f:
            magic = f.read(len(MCAP_MAGIC))
    except FileNotFoundError:
        raise LogReadError(f"log file {p} not found; check the path") from None
    except OSError as e:
        raise LogReadError(f"cannot read {p}: {e.strerror or e}; check that the file is "
                           f"readable") from None
    kw = dict(time_col=time_col, input_col=input_col, output_col=output_col,
              time_unit=time_unit, sample_time=sample_time)
    if magic == MCAP_MAGIC:
        return read_mcap(p, **kw)
    suffix = p.suffix.lower()
    if suffix in CSV_SUFFIXES:
        return read_csv(p, **kw)
    if suffix == ".mcap":
        raise LogReadError(f"{p.name} is not an MCAP file (it does not start with the MCAP magic "
                           f"bytes); re-export it, or rename it if it is a CSV")
    raise LogReadError(f"{p.name}: unknown log format {suffix or '(no suffix)'!r}; {_SUPPORTED}")
