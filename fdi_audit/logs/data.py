"""The uniform log record every reader returns, and helpers shared by the readers."""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO

import numpy as np

from fdi_audit.errors import LogReadError
from fdi_audit.logs.regular_file import NotRegularFile, open_regular
from fdi_audit.logs.timeline import Timeline, seconds_of

#: divisor that turns a time value in this unit into seconds
TIME_UNITS = {"s": 1.0, "ms": 1e3, "us": 1e6, "ns": 1e9}


@dataclass
class LogData:
    """One log as uniform arrays. ``t``, ``u``, ``y``: shape (n,), float64; ``t`` in seconds
    since the first sample (``t[0] == 0.0``). ``sample_time`` [s]; ``t0`` absolute time of the
    first sample [s] (0.0 if unknown); ``sha256`` hex digest of the file's bytes.
    ``pieces``: contiguous [start, end) index ranges separated by gaps in the recording
    (stage 1 must run on each piece separately; default: one piece, the whole log).
    ``jitter``: {"input"|"output": {"median_step", "std", "max_dev"} [s]}, empty if unknown.
    ``warnings``: lines for the user (salvaged damage, gaps, jitter).
    A streamed log (``timeline`` set) keeps no per-sample arrays: ``t``, ``u``, ``y`` are
    None and ``timeline`` maps sample indices to the same seconds. A ``compact`` log keeps
    neither, only its number of samples (``samples``)."""

    path: str
    t: np.ndarray | None
    u: np.ndarray | None
    y: np.ndarray | None
    sample_time: float
    t0: float
    sha256: str
    pieces: list[tuple[int, int]] = field(default_factory=list)
    jitter: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    timeline: Timeline | None = None
    samples: int | None = None

    def __post_init__(self):
        if not self.pieces:
            self.pieces = [(0, len(self))]

    def __len__(self) -> int:
        if self.t is not None:
            return len(self.t)
        return self.timeline.samples if self.timeline is not None else self.samples

    def compact(self) -> "LogData":
        """This log without its samples and their times (what a fleet worker sends back):
        ``seconds`` is then unknown, the rest is kept."""
        return replace(self, t=None, u=None, y=None, timeline=None, samples=len(self))

    def seconds(self, k):
        """Seconds since the first sample of sample index ``k`` (int or int array); gaps in
        the recording are kept, and k = len(self) is one sample time past the last sample
        (where the last segment ends)."""
        if self.t is None:
            return self.timeline.seconds(k)
        return seconds_of(self.t.__getitem__, len(self.t), self.sample_time, k)


def time_divisor(time_unit: str) -> float:
    """Divisor from ``time_unit`` (s, ms, us, ns) to seconds."""
    try:
        return TIME_UNITS[time_unit]
    except (KeyError, TypeError):
        raise LogReadError(f"unknown time unit {time_unit!r}; pass --time-unit as one of "
                           f"{', '.join(TIME_UNITS)}") from None


def check_sample_time(sample_time: float | None) -> float | None:
    """``sample_time`` as float seconds, or None; rejects non-positive / non-finite values."""
    if sample_time is None:
        return None
    try:
        ts = float(sample_time)
    except (TypeError, ValueError):
        ts = float("nan")
    if not (np.isfinite(ts) and ts > 0):
        raise LogReadError(f"sample time {sample_time!r} is not a positive number of seconds; "
                           f"pass --sample-time SECONDS, e.g. --sample-time 0.02")
    return ts


def one_line(text: object, limit: int = 200) -> str:
    """``text`` collapsed to one line of at most ``limit`` characters (for error messages)."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def listing(names, limit: int = 30) -> str:
    """Comma-separated ``names`` for a message: odd ones quoted, at most ``limit`` shown."""
    shown = [n if n and n.isprintable() and n == n.strip() and "," not in n else repr(n)
             for n in list(names)[:limit]]
    more = f" ... ({len(names) - limit} more)" if len(names) > limit else ""
    return (", ".join(shown) or "none") + more


def open_log_file(path: str | Path, fix: str) -> IO[bytes]:
    """The log file at ``path`` opened for binary reading (``open_regular``: never blocks,
    only regular files); raises LogReadError for a missing, unreadable or non-regular path,
    ``fix`` saying what to pass instead of a non-regular one."""
    p = Path(path)
    try:
        return open_regular(p)
    except FileNotFoundError:
        raise LogReadError(f"log file {p} not found; check the path") from None
    except NotRegularFile as e:
        link = f" (a link to {os.path.realpath(p)})" if p.is_symlink() else ""
        if e.kind == "a directory":
            raise LogReadError(f"{p}{link} is a directory; {fix}") from None
        raise LogReadError(f"{p}{link} is {e.kind}, not a regular file; {fix}") from None
    except OSError as e:
        raise LogReadError(f"cannot read {p}: {e.strerror or e}; check that the file is "
                           f"readable") from None


def file_sha256(path: str | Path) -> str:
    """The hex sha256 of the bytes of the log file at ``path`` (as ``LogData.sha256``), the
    file opened as ``open_log_file`` opens it (never a FIFO or a device)."""
    with open_log_file(path, "pass a log file") as f:
        try:
            return hashlib.file_digest(f, "sha256").hexdigest()
        except OSError as e:
            raise LogReadError(f"cannot read {path}: {e.strerror or e}; check that the file is readable") from None
