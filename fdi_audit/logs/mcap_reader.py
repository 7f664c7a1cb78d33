"""MCAP logs (JSON, ROS 2 CDR, protobuf channels) -> LogData.

Selectors: ``FIELD`` (any topic whose messages carry it) or ``TOPIC:PATH`` (see
``fields``); input and output may be on different topics, then they are aligned onto one
grid (``align``). Time base (``time_col``): ``"header"`` = the message's header.stamp
(or protobuf ``timestamp``); ``"log_time"`` / ``"publish_time"``; a numeric field name /
``TOPIC:PATH`` read in ``time_unit``; the default ``"t"`` falls back to log_time when no
such field exists. Each signal is put in time order; timestamps that restart (a
multi-episode recording) split the log into episodes, one piece each (``mcap_time``).
Files are read in one pass (``mcap_walk``): whole chunks at a time where a channel's layout
allows it, message by message otherwise, with the same result; damaged files are salvaged as
far as they can be read. A file whose chunks decompress to more than its budget (a
decompression bomb, ``mcap_file.ScanState.budget``) is refused before it is decompressed.
"""

from __future__ import annotations

import os
from array import array
from pathlib import Path

import numpy as np

from fdi_audit.errors import FdiAuditError, LogDataError, LogReadError, SelectorError
from fdi_audit.logs.align import GAP_FACTOR, align
from fdi_audit.logs.data import LogData, check_sample_time, listing, time_divisor
from fdi_audit.logs.fields import (header_stamp_ns, is_number, numeric_paths, parse_selector,
                                   resolve)
from fdi_audit.logs.mcap_decode import Decoders
from fdi_audit.logs.mcap_file import CORRUPT, MAX_PAYLOAD, HashedFile, ScanState, survey
from fdi_audit.logs.mcap_walk import collect
from fdi_audit.logs.mcap_time import (Series, episodes, fix_hint, restart_warning,
                                      sorted_part)
from fdi_audit.logs.validate import check_finite

_MAX_LISTED = 20
#: smallest file ``mcap_stream`` streams by default [bytes; a compressed file: what it
#: decompresses to]; smaller ones are read whole
BULK_MIN_BYTES = 4 * 2**20
_LOOKUP = (KeyError, IndexError, TypeError, ValueError, AttributeError)


class _Signal:
    """Values and times of one selector, collected message by message."""

    def __init__(self, selector: str, flag: str):
        self.sel = parse_selector(selector, flag)
        self.flag = flag
        self.topic: str | None = self.sel.topic
        self.values = array("d")
        self.times = array("q")  # becomes "d" when a time is not an int64
        self.drained = self.lost = False  # see ``drain``

    def add(self, v, t) -> None:
        """Append value ``v`` at time ``t`` (int ns or a number in the time unit)."""
        self.values.append(float(v))
        try:
            self.times.append(t)
        except (TypeError, OverflowError):
            self.times = array("d", self.times)
            self.times.append(float(t))

    def extend(self, values: np.ndarray, times: np.ndarray) -> None:
        """Append float64 ``values`` at ``times`` (int64 ns or float64 in the time unit), as
        ``add`` one by one would (one float time turns all times into floats)."""
        self.values.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
        if times.dtype != np.int64 and self.times.typecode == "q":
            self.times = array("d", self.times)
        self.times.frombytes(np.ascontiguousarray(times, dtype=self.times.typecode).tobytes())

    def reset(self, topic: str) -> None:
        self.lost |= self.drained  # values already handed out belonged to another topic
        self.topic, self.values, self.times = topic, array("d"), array("q")

    def drain(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, values) appended since the last drain, shape (m,) each (times int64 ns or
        float64 in the time unit); the signal keeps none of them (for streaming)."""
        times = np.frombuffer(self.times, dtype=np.int64 if self.times.typecode == "q"
                              else np.float64)
        values = np.frombuffer(self.values, dtype=np.float64)
        self.drained |= len(values) > 0
        self.values, self.times = array("d"), array(self.times.typecode)
        return times, values


def read_mcap(path: str | Path, *, time_col: str | None = "t", input_col: str = "u",
              output_col: str = "y", time_unit: str = "s",
              sample_time: float | None = None, bulk: bool | None = None) -> LogData:
    """Read an MCAP log; see the module docstring for selectors and time base. ``bulk``
    False: every message one by one (the reference the bulk path is tested against); True or
    None: the fixed-layout channels in bulk (``mcap_walk``)."""
    return _read(path, time_col, input_col, output_col, time_unit, sample_time, bulk)[0]


def _read(path, time_col, input_col, output_col, time_unit, sample_time, bulk):
    """(LogData, {"bulk": messages decoded in bulk, "single": one by one} or None when the
    file was read message by message only)."""
    path = Path(path)
    source = path.name
    f, size, collector, sample_time, _ = open_log(path, time_col, input_col, output_col,
                                                  time_unit, sample_time)
    stats, hashed = None, HashedFile(f)
    with f:
        try:
            c = collector()
            stats = collect(hashed, size, c, bulk is not False)
            fields, tdiv = c.finish()
            sha256 = hashed.hexdigest()
        except FdiAuditError:
            raise
        except CORRUPT as e:
            raise LogReadError(f"{source} is corrupt ({type(e).__name__}: {str(e)[:100]}); "
                               f"re-export or re-record it") from None
    for sig in c.sigs:
        if sig.topic is None or sig.topic not in fields:
            _no_match(sig, fields, source, c.state)
    mode, tsel = c.mode, c.tsel
    name = {"field": f"time field {tsel.text if tsel else ''!r}", "header": "header.stamp"
            }.get(mode, mode) if tdiv != 1e9 or mode != "field" else "log_time"
    return _finish(path, c.sig_u, c.sig_y, tdiv, sample_time, c.warnings, source, name,
                   c.state.damage, sha256), None if bulk is False else stats


def open_log(path: Path, time_col, input_col, output_col, time_unit, sample_time):
    """(open binary file, its size [bytes], a factory of fresh ``_Collector``s, the checked
    sample time, its extent: the larger of its size and what its chunks decompress to
    [bytes]) for the MCAP at ``path``; argument errors are raised before any I/O, a
    decompression bomb (``mcap_file.survey``) before anything is decompressed."""
    divisor = time_divisor(time_unit)
    sample_time = check_sample_time(sample_time)
    for selector, flag in ((input_col, "--input"), (output_col, "--output")):
        parse_selector(selector, flag)
    _time_mode(time_col)
    try:
        f = open(path, "rb")
        size = os.fstat(f.fileno()).st_size
    except OSError as e:
        raise LogReadError(f"cannot read {path.name}: {e.strerror or e}; check that the file "
                           f"exists and is readable") from None
    try:
        extent = max(size, survey(f, size, path.name))
    except BaseException:
        f.close()
        raise

    def collector():
        return _Collector(path.name, ScanState(size), [], input_col, output_col, time_col,
                          divisor)

    return f, size, collector, sample_time, extent


def _time_mode(time_col):
    if time_col in (None, "log_time"):
        return "log_time", None
    if time_col in ("header", "publish_time"):
        return time_col, None
    return "field", parse_selector(time_col, "--time")


class _Collector:
    """Fills the two signals message by message (``message``) in file order; the bulk path
    (``mcap_walk``) reads its state and extends the signals of proven channels directly."""

    def __init__(self, source, state, warnings, input_col, output_col, time_col, divisor):
        self.source, self.state, self.warnings = source, state, warnings
        self.sig_u, self.sig_y = _Signal(input_col, "--input"), _Signal(output_col, "--output")
        self.mode, self.tsel = _time_mode(time_col)
        self.divisor = divisor
        self.decoders = Decoders(source)
        self.fields: dict[str, list[str]] = {}  # first message's numeric paths per topic
        self.skip: set[str] = set()             # topics that cannot serve
        self.unsupported: dict[str, str] = {}
        self.want = {s.topic for s in (self.sig_u, self.sig_y)}
        self.tfield_ok: dict[str, bool] = {}

    @property
    def sigs(self) -> tuple[_Signal, _Signal]:
        return self.sig_u, self.sig_y

    def message(self, ch, msg) -> None:
        """Decode message ``msg`` of channel ``ch`` and append what the signals select."""
        if ch.topic in self.skip:
            return
        if msg.data is None:  # a payload over MAX_PAYLOAD: not read
            return self._oversize(ch)
        schema = self.state.schema_of(ch)
        if ch.topic not in self.fields:
            why = self.decoders.why_unsupported(ch, schema)
            if why:
                self.unsupported[ch.topic] = why
                self.skip.add(ch.topic)
                if ch.topic in self.want:
                    raise LogReadError(f"channel {ch.topic} of {self.source} cannot be decoded: "
                                       f"{why}")
                return
        d = self.decoders.decode(ch, schema, msg.data)
        if ch.topic not in self.fields:
            self.fields[ch.topic] = numeric_paths(d)
            if None not in self.want and ch.topic not in self.want:
                self.skip.add(ch.topic)
                return
            if not _claim(ch.topic, d, self.sigs, self.source):
                self.skip.add(ch.topic)
                return
        t = _time_of(d, msg, ch.topic, self.mode, self.tsel, self.tfield_ok, self.source)
        for sig in self.sigs:
            if sig.topic == ch.topic:
                _take(sig, d, t, ch.topic, self.fields[ch.topic], self.source)

    def _oversize(self, ch) -> None:
        why = f"messages over {MAX_PAYLOAD / 2**20:g} MiB, too large to decode"
        if ch.topic in self.want or any(s.topic == ch.topic for s in self.sigs):
            raise LogReadError(f"a message on {ch.topic} of {self.source} is over "
                               f"{MAX_PAYLOAD / 2**20:g} MiB, too large to decode; select "
                               f"topics with smaller messages")
        self.unsupported[ch.topic] = why
        self.skip.add(ch.topic)

    def time_divisor(self) -> float:
        """Divisor of the collected times to seconds (given the messages seen so far)."""
        if self.mode != "field" or not any(self.tfield_ok.values()):
            return 1e9  # a time field that no topic has: the default "t" fell back to log_time
        return self.divisor

    def finish(self) -> tuple[dict[str, list[str]], float]:
        """Checks after the last message. Returns ({topic: numeric paths}, divisor of the
        collected times to seconds)."""
        mode, source, sigs = self.mode, self.source, self.sigs
        if not self.fields:
            damage = self.state.damage
            if self.unsupported:
                found = [f"{t} [{w}]" for t, w in self.unsupported.items()]
                hurt = f"; it is also damaged: {_damage(damage)}" if damage else ""
                raise LogReadError(f"{source} has no channel that can be decoded (found: "
                                   f"{listing(found, 5)}){hurt}")
            if damage:
                raise LogReadError(f"{source} is damaged and none of its messages could be "
                                   f"read: {_damage(damage)}; re-export or re-record it")
            raise LogDataError(f"{source} contains no messages; record or export a log with "
                               f"messages carrying the input and output")
        ok = self.tfield_ok
        if mode == "header":
            used = {s.topic for s in sigs}
            bare = sorted(t for t, good in ok.items() if not good and t in used)
            if bare and len(bare) == len(used):
                raise SelectorError(f"the selected topics of {source} ({listing(bare)}) have "
                                    f"no header.stamp; leave --time unset to use log_time")
            if bare:
                self.warnings.append(f"{source}: {listing(bare)} has no header.stamp; its "
                                     f"log_time is used with --time header")
        tdiv = self.time_divisor()
        if mode == "field" and any(ok.values()) and not all(ok.get(s.topic, True) for s in sigs):
            raise SelectorError(f"time field {self.tsel.text!r} is on some but not all of the "
                                f"selected topics of {source}; pass --time log_time or --time "
                                f"header")
        return self.fields, tdiv


def _take(sig: _Signal, d, t, topic: str, paths: list[str], source: str) -> None:
    """Append the value of ``sig`` in decoded message ``d`` at time ``t``, or raise: a
    SelectorError when the first message lacks it, a LogDataError for a later one."""
    try:
        v = resolve(d, sig.sel.steps)
    except _LOOKUP:
        v = None
    if is_number(v):
        try:
            return sig.add(v, t)
        except OverflowError:
            v = str(v)
    what = "missing" if v is None else f"{str(v)[:40]!r}, not a float64 number"
    have = listing([f"{topic}:{p}" for p in paths], _MAX_LISTED)
    if not sig.values:
        raise SelectorError(f"{sig.flag} {topic}:{sig.sel.text} matches no numeric field of "
                            f"{source}; fields of {topic}: {have}; pass {sig.flag} TOPIC:FIELD")
    raise LogDataError(f"field {sig.sel.text!r} ({sig.flag}) of message {len(sig.values) + 1} "
                       f"on {topic} of {source} is {what}; every message on the topic must "
                       f"carry it (fields of its first message: {have})")


def _claim(topic, d, sigs, source) -> bool:
    """Give ``topic`` to every signal without a topic whose path it carries; True if any
    uses it. A path found on two topics is ambiguous."""
    used = False
    for sig, other in (sigs, sigs[::-1]):
        if sig.sel.topic is None:
            try:
                ok = is_number(resolve(d, sig.sel.steps))
            except _LOOKUP:
                ok = False
            if ok and other.sel.topic in (sig.topic, topic) and sig.topic is not None:
                ok = topic == other.sel.topic  # prefer the other signal's topic
            elif ok and sig.topic is not None and sig.topic != topic:
                both = f"{sig.topic}, {topic}"
                raise SelectorError(f"field {sig.sel.text!r} is on several topics of {source}: "
                                    f"{both}; pick one, e.g. {sig.flag} {sig.topic}:"
                                    f"{sig.sel.text}")
            if ok and sig.topic != topic:
                sig.reset(topic)
        used |= sig.topic == topic
    return used


def _time_of(d, msg, topic, mode, tsel, tfield_ok, source):
    if mode == "log_time":
        return msg.log_time
    if mode == "publish_time":
        return msg.publish_time
    if mode == "header":
        has = tfield_ok.get(topic)
        try:
            stamp = header_stamp_ns(d) if has is not False else None
        except _LOOKUP:
            if has:
                raise SelectorError(f"a message on {topic} of {source} has no header.stamp; "
                                    f"pass --time log_time instead of --time header") from None
            stamp = None
        tfield_ok[topic] = stamp is not None
        return msg.log_time if stamp is None else stamp
    ok = tfield_ok.get(topic)
    if ok is None and tsel.topic not in (None, topic):
        ok = False
    if ok is not False:
        try:
            v = resolve(d, tsel.steps)
        except _LOOKUP:
            v = None
        if is_number(v):
            tfield_ok[topic] = True
            return v
        if ok or tsel.topic is not None:
            given = f"{tsel.topic}:{tsel.text}" if tsel.topic else tsel.text
            raise SelectorError(f"time field {given!r} not found in a message on {topic} of "
                                f"{source}; pass --time TOPIC:FIELD, --time header, or leave "
                                f"--time unset to use log_time")
    tfield_ok[topic] = False
    return msg.log_time


def _damage(lines: list[str]) -> str:
    """The first damage lines of a scan, for an error message."""
    more = f" (and {len(lines) - 2} more)" if len(lines) > 2 else ""
    return "; ".join(lines[:2]) + more


def _no_match(sig, fields, source, state):
    pairs = [f"{tp}:{p}" for tp, ps in fields.items() for p in ps]
    damaged = (f" (the file is damaged, not all of it was read: {_damage(state.damage)})"
               if state.damage else "")
    if sig.sel.topic and sig.sel.topic not in fields:
        what = f"topic {sig.sel.topic} of {sig.flag} is not in {source}{damaged}"
    else:
        where = f" on {sig.sel.topic}" if sig.sel.topic else ""
        what = f"{sig.flag} {sig.sel.text!r} matches no numeric field{where} in {source}{damaged}"
    raise SelectorError(f"{what}; available: {listing(pairs, _MAX_LISTED)}; pass {sig.flag} "
                        f"TOPIC:FIELD (see `fdi-audit inspect {source}`)")


def _series(sig, source, damage) -> Series:
    """The file-order samples of ``sig``, checked finite."""
    if not sig.values:
        why = (f"the file is damaged: {_damage(damage)}; re-export or re-record it" if damage
               else "record a longer log")
        raise LogDataError(f"{sig.flag} {sig.topic}:{sig.sel.text} has no readable messages in "
                           f"{source}; {why}")
    raw = np.frombuffer(sig.times, dtype=np.int64 if sig.times.typecode == "q" else np.float64)
    s = Series(raw, np.frombuffer(sig.values, dtype=np.float64), sig.topic)
    check_finite(s.v, f"field {sig.sel.text!r}", source=source, locate=s.where)
    if raw.dtype != np.int64:
        check_finite(raw, "time", source=source, locate=s.where)
    return s


def _seconds(raw: np.ndarray, base, tdiv: float, source: str) -> np.ndarray:
    """(raw - base) / tdiv as float64 seconds; raises if that loses the order of ``raw``."""
    with np.errstate(over="ignore", invalid="ignore"):
        t = np.asarray(raw - base, dtype=np.float64) / tdiv
    if not np.isfinite(t).all():
        raise LogDataError(f"the time span of {source} overflows float64; check --time-unit")
    if not (t[1:] > t[:-1]).all():
        raise LogDataError(f"the time span of {source} is too long for its time resolution "
                           f"(two timestamps become one in float64 seconds); check --time-unit")
    return t


def _finish(path, sig_u, sig_y, tdiv, sample_time, warnings, source, name, damage,
            sha256: str) -> LogData:
    su, sy = _series(sig_u, source, damage), _series(sig_y, source, damage)
    shared = sig_u.topic == sig_y.topic
    eu, ey = episodes(su.raw), episodes(sy.raw)
    if sample_time is not None and shared:  # rows uniformly spaced
        return _uniform(path, su, sy, ey, tdiv, sample_time, warnings, source, name, sha256)
    if len(eu) != len(ey):
        raise LogDataError(f"the timestamps of {source} restart {len(eu) - 1} time(s) on "
                           f"{sig_u.topic} (--input) but {len(ey) - 1} time(s) on {sig_y.topic} "
                           f"(--output); pick an input and output recorded together")
    fix = fix_hint(shared)
    parts = [(sorted_part(su, a, name, source, fix), sorted_part(sy, b, name, source, fix))
             for a, b in zip(eu, ey)]
    if len(parts) == 1:
        (ru, u, _), (ry, y, _) = parts[0]
        base = min(ru[0], ry[0])
        tu, ty = _seconds(ru, base, tdiv, source), _seconds(ry, base, tdiv, source)
        log = align(path, tu, u, ty, y, float(base) / tdiv, sample_time)
        more = []
    else:
        tu, u, ty, y, t0, gap = _laid_out(parts, tdiv, sample_time, source)
        log = align(path, tu, u, ty, y, t0, sample_time, breaks=len(parts) - 1)
        more = [restart_warning(source, sy, ey, gap, None)]
    log.sha256, log.warnings = sha256, warnings + more + log.warnings
    return log


def _laid_out(parts, tdiv, sample_time, source):
    """(tu, u, ty, y, t0, gap): the episodes ``parts`` one after the other, each in seconds
    since its own start plus the end of the one before and a gap [s] that ``align`` splits
    pieces at; t0 [s]: absolute time of the first."""
    secs = []
    for (ru, u, _), (ry, y, _) in parts:
        base = min(ru[0], ry[0])
        secs.append((_seconds(ru, base, tdiv, source), u, _seconds(ry, base, tdiv, source), y))
    steps = [np.median(np.diff(t)) for tu, _, ty, _ in secs for t in (tu, ty) if len(t) > 1]
    gap = 4 * GAP_FACTOR * max(steps + [sample_time or 0.0, 1e-9])
    out, at = [], 0.0
    for tu, u, ty, y in secs:
        out.append((tu + at, u, ty + at, y))
        at += max(tu[-1], ty[-1]) + gap
    tu, u, ty, y = (np.concatenate([p[i] for p in out]) for i in range(4))
    (ru, _, _), (ry, _, _) = parts[0]
    return tu, u, ty, y, float(min(ru[0], ry[0])) / tdiv, gap


def _uniform(path, su, sy, spans, tdiv, sample_time, warnings, source, name,
             sha256: str) -> LogData:
    """Input and output on one topic with --sample-time: the messages in time order (in file
    order, one piece per episode, if their timestamps restart or repeat), uniformly spaced."""
    order = None
    if len(spans) == 1:
        try:
            order = sorted_part(sy, spans[0], name, source, "")[2]
        except LogDataError:
            pass  # repeated timestamps: file order
    n = len(sy.v)
    if order is not None:
        return LogData(str(path), np.arange(n, dtype=np.float64) * sample_time, su.v[order],
                       sy.v[order], sample_time, float(sy.raw.min()) / tdiv, sha256,
                       warnings=warnings)
    kept = [(int(a), int(b)) for a, b in spans if b - a >= 2]
    if not kept:
        raise LogDataError(f"every episode of {source} has fewer than two messages; record "
                           f"longer episodes")
    gap = 4 * GAP_FACTOR * sample_time
    t, pieces, at, k = [], [], 0.0, 0
    for a, b in kept:
        t.append(at + np.arange(b - a, dtype=np.float64) * sample_time)
        pieces.append((k, k + b - a))
        at, k = t[-1][-1] + gap, k + b - a
    idx = np.concatenate([np.arange(a, b) for a, b in kept])
    t0 = float(sy.raw[kept[0][0]:kept[0][1]].min()) / tdiv
    line = (restart_warning(source, sy, spans, gap, sample_time) if len(spans) > 1 else
            f"{source}: the timestamps of {sy.topic} repeat or go back; with --sample-time "
            f"{sample_time:g} s the messages are taken in file order, uniformly spaced")
    if len(kept) < len(spans):
        line += f"; {len(spans) - len(kept)} episode(s) of one message dropped"
    t = np.concatenate(t)
    return LogData(str(path), t, su.v[idx], sy.v[idx], sample_time, t0, sha256,
                   pieces=pieces, warnings=warnings + [line])
