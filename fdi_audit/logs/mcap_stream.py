"""Stream an MCAP log into a sink while it is read, in memory bounded by a few chunks.

A background thread walks the file with the bulk path (``mcap_walk.walk_steps``: C loops
without the GIL, zstd/lz4 release it too) and, after every chunk, takes the values
the two signals collected (``_Signal.drain``). Each signal is put in time order with a lag
of one chunk (``_Order``); blocks of (tu, u, ty, y), times in seconds since the first
sample, go to the calling thread, which aligns them (``align.stream_aligned``) and feeds
the sink (stage 1) while the next chunks are decoded: input and output at the same times
(one topic, or two stamped alike) in one pass (two if the first block's plan does not
hold); at their own times: one pass until they differ, one that only reads (the exact
plan), one that aligns.

What this path proves, it streams (a damaged file too: the walk salvages it as the whole read
does, with the same warnings); anything else raises ``Unusual`` and the log is read whole by
``read_mcap`` (its samples, warnings and errors exactly): a sample older than one already
handed on (chunks out of time order, disorder beyond a chunk), more than ``LOOKAHEAD`` samples of one signal waiting for
order or for the other signal, a signal whose topic changes after its first values, times
that switch from int to float, non-finite values, any error (the whole read raises it),
a given ``sample_time``."""

from __future__ import annotations

import queue
import threading
from concurrent.futures import Future
from contextlib import closing
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from fdi_audit.errors import FdiAuditError
from fdi_audit.logs.data import LogData
from fdi_audit.logs import mcap_reader
from fdi_audit.logs.mcap_reader import open_log, read_mcap
from fdi_audit.logs.mcap_file import CORRUPT, HashedFile
from fdi_audit.logs.mcap_walk import walk_steps
from fdi_audit.logs.align import Unusual, feed_log, log_of, stream_aligned

BLOCK = 1 << 16        #: samples per block handed to the aligner (at least; the last fewer)
LOOKAHEAD = 1 << 20    #: samples a signal may hold back for ordering or for the other signal
_NONE = (np.empty(0), np.empty(0))


def stream_mcap(path: str | Path, sink_factory: Callable, *, time_col: str | None = "t",
                input_col: str = "u", output_col: str = "y", time_unit: str = "s",
                sample_time: float | None = None, sha256: str | Future | None = None,
                bulk: bool | None = None):
    """(LogData, the sink that saw the samples) of the MCAP at ``path``: streamed (no arrays
    kept, see ``LogData.timeline``) if ``bulk`` (None: from ``BULK_MIN_BYTES`` on) and the
    path above can prove it, else read whole by ``read_mcap`` and fed from its arrays.
    Arguments as ``read_mcap``; ``sha256``: the file's, if known or being computed (a
    Future)."""
    path = Path(path)
    kw = dict(time_col=time_col, input_col=input_col, output_col=output_col,
              time_unit=time_unit, sample_time=sample_time)
    f, size, collector, sample_time, extent = open_log(path, *kw.values())
    f.close()  # each pass opens its own: a stopped pass's thread may still be reading
    if sample_time is None and (bulk or (bulk is None and
                                         extent >= mcap_reader.BULK_MIN_BYTES)):
        got = _try_stream(path, size, collector, sink_factory, sha256)
        if got is not None:
            return got
    log = read_mcap(path, **kw, bulk=bulk)
    return log, feed_log(log, sink_factory())


def _try_stream(path: Path, size: int, collector, sink_factory, sha256):
    """(LogData, sink) streamed, or None if this path cannot prove the result."""
    got = _Got(sha256)

    def blocks():
        return _prefetched(_blocks(path, size, collector(), got))

    try:
        try:
            s = stream_aligned(lambda: _paired(blocks(), LOOKAHEAD), sink_factory, shared=True)
        except _NotShared:
            s = stream_aligned(blocks, sink_factory, shared=False)
    except Unusual:
        return None
    log: LogData = log_of(path, s, got.t0)
    log.warnings = got.warnings + log.warnings
    log.sha256 = got.sha256 if isinstance(got.sha256, str) else got.sha256.result()
    return log, s.sink


class _Got:
    """What a pass learnt besides the samples: ``t0`` (absolute time of the first sample
    [s]), the collector's ``warnings`` and the file's ``sha256`` (given, or taken from the
    bytes of the first pass that reads the whole file)."""

    def __init__(self, sha256: str | Future | None):
        self.t0 = 0.0
        self.warnings: list[str] = []
        self.sha256 = sha256


def _blocks(path: Path, size: int, c, got: _Got):
    """(tu, u, ty, y) blocks (times in seconds since the first sample, each signal in time
    order) of the MCAP file at ``path`` (``size`` bytes) read by collector ``c``; raises
    Unusual where the whole read is needed. Runs in the prefetch thread."""
    with open(path, "rb") as f:
        yield from _walk(f if got.sha256 is not None else HashedFile(f), size, c, got)


def _walk(f, size: int, c, got: _Got):
    orders, out = (_Order(), _Order()), _Blocks(c, got)
    steps = walk_steps(f, size, c)
    while _advance(steps):
        if c.sig_u.lost or c.sig_y.lost:
            raise Unusual  # a selector moved to another topic after values were handed on
        done = out.add(*(o.add(*s.drain()) for o, s in zip(orders, c.sigs)))
        if done is not None:
            yield done
    last = out.add(*(o.flush() for o in orders))
    try:
        fields, tdiv = c.finish()
    except FdiAuditError:
        raise Unusual from None
    if tdiv != out.tdiv or any(
            s.topic is None or s.topic not in fields or s.lost for s in c.sigs):
        raise Unusual
    got.warnings = list(c.warnings)
    if got.sha256 is None:
        got.sha256 = f.hexdigest()
    for block in (last, out.rest()):
        if block is not None:
            yield block


def _advance(steps) -> bool:
    """Walk one more chunk; False at the end; Unusual for what the whole read must handle
    (it raises the error the collector met, in its words)."""
    try:
        return next(steps, None) is not None
    except (*CORRUPT, FdiAuditError):
        raise Unusual from None


class _Order:
    """One signal's samples, handed on in time order (a stable sort of all of them, as the
    whole read does), one batch later than they arrive: a batch's samples older than the
    oldest sample of the next batch are final. A sample older than one handed on, or more
    than LOOKAHEAD held back, raises Unusual."""

    def __init__(self):
        self.t, self.v = _NONE
        self.last = None  # newest time handed on

    def add(self, t: np.ndarray, v: np.ndarray):
        """Take a batch (times, values), shape (m,) each; returns the samples now final."""
        if not len(t):
            return _NONE
        oldest = t.min()
        if self.last is not None and not oldest > self.last:
            raise Unusual
        if len(self.t) and t.dtype != self.t.dtype:
            raise Unusual  # int times turned float: the whole read converts all of them
        self._hold(t, v)
        k = int(np.searchsorted(self.t, oldest, side="left"))
        if len(self.t) - k > LOOKAHEAD:
            raise Unusual
        return self._release(k)

    def flush(self):
        """All samples held back (at the end of the file)."""
        return self._release(len(self.t))

    def _hold(self, t, v) -> None:
        t, v = _join([self.t, t]), _join([self.v, v])
        if not (t[1:] >= t[:-1]).all():  # NaN too: it ends up last, then fails the checks
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
        self.t, self.v = t, v

    def _release(self, k: int):
        t, v = self.t[:k], self.v[:k]
        self.t, self.v = self.t[k:], self.v[k:]
        if k:
            self.last = t[-1]
        return t, v


class _Blocks:
    """Gathers the ordered samples of both signals into blocks of at least BLOCK and turns
    their times into seconds since the first sample, as the whole read does:
    (raw - first raw of either) / divisor."""

    def __init__(self, c, got: _Got):
        self.c, self.got = c, got
        self.parts: list[tuple] = []
        self.count = 0
        self.base = self.tdiv = None
        self.seen = [False, False]

    def add(self, u: tuple, y: tuple):
        """Take (raw times, values) of each signal; returns a full block or None."""
        for i, (t, v) in enumerate((u, y)):
            if not np.isfinite(v).all():
                raise Unusual
            self.seen[i] |= len(t) > 0
        self.parts.append((*u, *y))
        self.count += len(u[0]) + len(y[0])
        if self.base is None:
            if not all(self.seen):
                if self.count > 2 * LOOKAHEAD:
                    raise Unusual  # one signal has not begun
                return None
            ru, ry = (np.concatenate([p[i] for p in self.parts if len(p[i])]) for i in (0, 2))
            if ru.dtype != ry.dtype:
                raise Unusual  # int and float times: the whole read mixes them
            self.base, self.tdiv = min(ru[0], ry[0]), self.c.time_divisor()
            self.got.t0 = float(self.base) / self.tdiv
        return self.rest() if self.count >= BLOCK else None

    def rest(self):
        """The block of the samples gathered so far (None if none, or no base yet)."""
        if not self.parts or self.base is None:
            return None
        ru, u, ry, y = (_join([p[i] for p in self.parts]) for i in range(4))
        self.parts, self.count = [], 0
        with np.errstate(over="ignore", invalid="ignore"):
            tu, ty = (np.asarray(r - self.base, dtype=np.float64) / self.tdiv for r in (ru, ry))
        return tu, u, ty, y


def _join(arrays: list) -> np.ndarray:
    """The non-empty ``arrays`` one after the other: their dtype, not one an empty start
    (float64) would force on int64 times; float64 if all are empty."""
    arrays = [a for a in arrays if len(a)]
    return np.concatenate(arrays) if arrays else np.empty(0)


class _NotShared(Exception):
    """Input and output are not at the same times: align them as two signals."""


def _paired(items: Iterator, lookahead: int) -> Iterator:
    """(t, u, t, y) blocks of input and output at the same times from (tu, u, ty, y) blocks
    (each signal in time order); raises _NotShared at the first difference, Unusual if one
    signal runs more than ``lookahead`` samples ahead."""
    pending = [_NONE, _NONE]  # unmatched (times, values) of u and y
    with closing(items):
        for tu, u, ty, y in items:
            (tu, u), (ty, y) = ((np.concatenate([t0, t]), np.concatenate([v0, v]))
                                for (t0, v0), (t, v) in zip(pending, ((tu, u), (ty, y))))
            m = min(len(tu), len(ty))
            if not np.array_equal(tu[:m], ty[:m]):
                raise _NotShared
            if max(len(tu), len(ty)) - m > lookahead:
                raise Unusual
            pending = [(tu[m:], u[m:]), (ty[m:], y[m:])]
            if m:
                t = tu[:m]
                yield t, u[:m], t, y[:m]
    if len(pending[0][0]) or len(pending[1][0]):
        raise _NotShared  # more samples of one signal than of the other


def _prefetched(items: Iterator, depth: int = 2) -> Iterator:
    """``items`` made in a background thread, at most ``depth`` ahead (the kernels release
    the GIL while they decode, so decoding overlaps the consumer's work). Errors re-raise
    here; closing the iterator stops the thread."""
    q: queue.Queue = queue.Queue(depth)
    stop = threading.Event()

    def put(entry) -> bool:
        while not stop.is_set():
            try:
                q.put(entry, timeout=0.05)
                return True
            except queue.Full:
                pass
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put(("item", item)):
                    return
            put(("done", None))
        except BaseException as e:  # noqa: BLE001 - handed to the consumer
            put(("error", e))
        finally:
            items.close()

    threading.Thread(target=produce, daemon=True).start()
    try:
        while True:
            kind, item = q.get()
            if kind == "error":
                raise item
            if kind == "done":
                return
            yield item
    finally:
        stop.set()
