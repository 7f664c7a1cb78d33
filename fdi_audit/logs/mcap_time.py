"""Time order of the two MCAP signals: sorted, or split into episodes where the clock restarts.

MCAP messages need not be in time order in the file (chunks may be written out of order), so
each signal is sorted by time. A multi-episode recording restarts its clock instead: each
episode begins at or before the earliest time of the one before it, so sorting would
repeat or interleave timestamps. ``episodes`` finds those restarts in file order (a step
back to at or before the earliest time of the current episode, which has at least
``MIN_EPISODE`` samples) and keeps the episodes apart when sorting cannot undo them (see
``episodes``); otherwise the whole signal is one episode, sorted as before.

Errors name the message's place in the file ("message 1001 on /state": the 1001st message
of the signal's topic), not its place after sorting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_audit.errors import LogDataError

MIN_EPISODE = 8  #: samples an episode needs before a step back can end it


@dataclass
class Series:
    """One signal in file order: ``raw`` times (int64 ns or float64 in the time unit),
    ``v`` values, shape (n,) each; ``topic`` it was read from."""

    raw: np.ndarray
    v: np.ndarray
    topic: str

    def where(self, i: int) -> str:
        """The words that find file-order sample ``i`` in the file."""
        return f"message {i + 1} on {self.topic}"


def restarts(raw: np.ndarray) -> list[int]:
    """File-order indices where a new episode begins (the first, 0, not included)."""
    back = np.flatnonzero(raw[1:] < raw[:-1]) + 1
    if not back.size:
        return []
    starts = np.r_[0, back]
    low = np.minimum.reduceat(raw, starts)  # earliest time of each run between steps back
    out, begin, earliest = [], 0, low[0]
    for j, i in enumerate(back.tolist(), start=1):
        if raw[i] <= earliest and i - begin >= MIN_EPISODE:
            out.append(i)
            begin, earliest = i, low[j]
        else:
            earliest = min(earliest, low[j])
    return out


def episodes(raw: np.ndarray) -> list[np.ndarray]:
    """File-order index ranges [a, b) of the episodes of ``raw``, shape (2,) each. One range
    (the whole signal, to be sorted) unless the restarts split it into episodes that overlap
    in time and sorting cannot undo: it would repeat a timestamp, or interleave them (its
    median step is under half the episodes' own)."""
    cuts = [0, *restarts(raw), len(raw)]
    whole = [np.array([0, len(raw)])]
    if len(cuts) == 2:
        return whole
    spans = [np.array([a, b]) for a, b in zip(cuts, cuts[1:])]
    lo = np.array([raw[a:b].min() for a, b in spans])
    hi = np.array([raw[a:b].max() for a, b in spans])
    order = np.argsort(lo, kind="stable")
    if (lo[order][1:] > hi[order][:-1]).all():
        return whole  # out of order, not restarting
    srt = np.sort(raw)
    if (srt[1:] > srt[:-1]).all():
        own = np.concatenate([np.diff(np.sort(raw[a:b])) for a, b in spans])
        if not np.median(np.diff(srt)) < 0.5 * np.median(own):
            return whole  # local disorder: sorting restores the steps
    return spans


def sorted_part(s: Series, span: np.ndarray, name: str, source: str, fix: str):
    """(raw, values, file index) of samples [a, b) of ``s`` in time order; raises unless
    their times strictly increase (naming the file position)."""
    a, b = int(span[0]), int(span[1])
    raw, v, at = s.raw[a:b], s.v[a:b], np.arange(a, b)
    if raw.dtype != np.int64 or (raw[1:] < raw[:-1]).any():  # int64 in order: sort = identity
        order = np.argsort(raw, kind="stable")
        raw, v, at = raw[order], v[order], at[order]
    with np.errstate(invalid="ignore"):
        bad = np.flatnonzero(~(raw[1:] > raw[:-1]))
    if bad.size:
        k = int(bad[0]) + 1
        i, j = sorted((int(at[k]), int(at[k - 1])))
        raise LogDataError(f"{name} value {float(raw[k]):.10g} at {s.where(j)} of {source} "
                           f"repeats the timestamp of {s.where(i)}; timestamps must strictly "
                           f"increase: drop the duplicate messages, {fix}")
    return raw, v, at


def fix_hint(shared: bool) -> str:
    """How a user gets past bad timestamps (``shared``: input and output on one topic)."""
    if shared:
        return "or pass --sample-time SECONDS to take the messages as uniformly spaced"
    return ("or pass --time header / --time log_time if another time base is clean "
            "(--sample-time cannot help: input and output are on different topics)")


def restart_warning(source: str, s: Series, spans: list[np.ndarray], gap: float,
                    sample_time: float | None) -> str:
    """The warning line for a signal split into ``spans`` (more than one)."""
    at = ", ".join(s.where(int(a)) for a, _ in spans[1:4]) + (", ..." if len(spans) > 4 else "")
    how = (f"each taken as uniformly spaced at --sample-time {sample_time:g} s" if sample_time
           else "each its own piece")
    return (f"{source}: the timestamps restart {len(spans) - 1} time(s) (at {at}); analysed "
            f"as {len(spans)} episodes, {how}, laid end to end {gap:.6g} s apart (times after "
            f"the first episode are shifted)")
