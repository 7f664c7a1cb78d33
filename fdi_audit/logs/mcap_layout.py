"""Where the numbers sit in the messages of one channel, learnt from its first message.

``layout_of(channel, schema, data, decoders)`` decodes the first message once more with
*tapped* numbers: every number is an ``ITok`` / ``FTok`` (an int / float that also knows its place),
so a selector resolved on it (``fields.resolve``) names the place of the selected number.

- ROS 2 CDR: the place is (byte offset, numpy dtype). Every byte of the first payload that
  is not a number stored in the message (the encapsulation header, string and sequence
  lengths, strings, padding) is layout: a later payload of the same length with the same
  layout bytes is read by the decoder through exactly the same offsets. The payload is read
  by our own walk of the ros2msg definitions (``_Cdr``), used only if it gives the message
  the ROS 2 decoder gives (``_same``).
- JSON: the place is the index of the number token. A later message with the same bytes
  outside its number tokens (``_mcap.json_template``) parses to the same structure; its
  numbers are converted as json.loads does: ints exactly, floats correctly rounded (the
  Eisel-Lemire algorithm on <= 19 significant digits; longer numbers go one by one).

Anything else (protobuf, big-endian ``>i8``-like times, an unparsable schema) has no layout:
those channels are decoded message by message."""

from __future__ import annotations

import functools
import json
import re
import struct
from types import SimpleNamespace
from dataclasses import dataclass

import numpy as np

from fdi_audit.errors import refuse_stale_build
from fdi_audit.logs import _mcap as K
from fdi_audit.logs.mcap_decode import MAX_JSON

refuse_stale_build(K, "_mcap.c")


@functools.cache
def pow5() -> np.ndarray:
    """The 128-bit truncated powers of five 5**q, q = Q_MIN..Q_MAX, as Eisel-Lemire needs
    them: high uint64 words, then low words, shape (2 * (Q_MAX - Q_MIN + 1),). Made when a
    JSON layout first needs it."""
    hi, lo = [], []
    for q in range(K.Q_MIN, K.Q_MAX + 1):
        if q < 0:
            p5 = 5 ** -q
            z = p5.bit_length()  # 2**z > p5 (no power of five is a power of two)
            c = 2 ** (z + 127) // p5 + 1 if q >= -27 else 2 ** (2 * z + 128) // p5 + 1
        else:
            c = 5 ** q
        c = c << (128 - c.bit_length()) if c.bit_length() < 128 else c >> (c.bit_length() - 128)
        hi.append(c >> 64)
        lo.append(c & (2**64 - 1))
    return np.array(hi + lo, dtype=np.uint64)


class ITok(int):
    """An int decoded from a message, with its ``place``."""

    place = None


class FTok(float):
    """A float decoded from a message, with its ``place``."""

    place = None


def _tok(value, place):
    tok = (ITok if isinstance(value, int) else FTok)(value)
    tok.place = place
    return tok


@dataclass(frozen=True)
class CdrLayout:
    """Payload ``size`` [bytes] and the layout bytes ``expected`` at ``positions``."""

    size: int
    positions: np.ndarray
    expected: np.ndarray

    def extract(self, buf, start, end, places) -> list[np.ndarray] | None:
        """The numbers at ``places`` ((offset, dtype) each) of every payload, native dtype,
        shape (n,) each; None if a payload does not have this layout."""
        if K.first_mismatch(buf, start, end, self.size, self.positions, self.expected) >= 0:
            return None
        out = []
        for off, dt in places:
            field = np.empty((len(start), dt.itemsize), dtype=np.uint8)
            K.gather(buf, start, off, field)
            out.append(field.view(dt)[:, 0])
        return out


@dataclass(frozen=True)
class JsonLayout:
    """The message bytes outside number tokens and each token's position in them."""

    template: np.ndarray
    slots: np.ndarray

    def extract(self, buf, start, end, places) -> list[np.ndarray] | None:
        """The number tokens ``places`` (token indices) of every message: int64 where all
        are integers, else float64 (an integer as ``float(int)``); None on a mismatch."""
        n, w = len(start), len(places)
        if n and int((end - start).max()) > MAX_JSON:
            return None  # refused one by one
        ival = np.empty((n, w), dtype=np.int64)
        fbits = np.empty((n, w), dtype=np.uint64)
        kind = np.empty((n, w), dtype=np.int64)
        want = np.array(places, dtype=np.int64)
        if K.json_match(buf, start, end, self.template, self.slots, want, ival, fbits,
                        kind, pow5()) >= 0:
            return None
        out = []
        for c in range(w):
            isint = kind[:, c] == K.INT
            out.append(ival[:, c].copy() if isint.all() else
                       np.where(isint, ival[:, c].astype(np.float64), fbits[:, c].view(np.float64)))
        return out


def layout_of(channel, schema, data: bytes, decoders):
    """(layout, tapped message) of the first message ``data`` of ``channel``, or None;
    ``decoders``: the ``mcap_decode.Decoders`` whose message a CDR layout must reproduce."""
    try:
        if channel.message_encoding == "json":
            return _json_layout(data)
        if channel.message_encoding == "cdr" and schema is not None \
                and schema.encoding == "ros2msg":
            got = _cdr_layout(schema, data)
            return got if _same(got[1], decoders.decode(channel, schema, data)) else None
    except Exception:  # noqa: BLE001 - no layout: the channel is decoded one by one
        return None
    return None


def _json_layout(data: bytes):
    if b"\x00" in data or data.startswith(b"\xef\xbb\xbf"):
        return None  # not plain UTF-8: json.loads would re-encode first
    count = [0]

    def number(kind):
        def hook(text):
            count[0] += 1
            return _tok(kind(text), count[0] - 1)
        return hook

    tapped = json.loads(data, parse_int=number(int), parse_float=number(float))
    template = np.empty(len(data), dtype=np.uint8)
    slots = np.empty(len(data), dtype=np.int64)
    nt, ns = K.json_template(data, 0, len(data), template, slots, pow5())
    if ns != count[0]:
        return None
    return JsonLayout(template[:nt].copy(), slots[:ns].copy()), tapped


_PRIMITIVE = {"byte": "u1", "char": "i1", "int8": "i1", "uint8": "u1", "int16": "i2",
              "uint16": "u2", "int32": "i4", "uint32": "u4", "int64": "i8", "uint64": "u8",
              "float32": "f4", "float64": "f8"}
_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "i8": "q", "u8": "Q",
           "f4": "f", "f8": "d"}
_TIME = [("int32", "sec", None), ("uint32", "nanosec", None)]


def _msgdefs(name: str, text: str) -> dict[str, list]:
    """{message name (full and pkg/Name): [(type, field name, array), ...]} of a ros2msg
    schema (its own definition, then those after "===" / "MSG: pkg/msg/Name" lines); array:
    None, -1 (a sequence) or its fixed size."""
    defs = {"builtin_interfaces/Time": _TIME, "builtin_interfaces/Duration": _TIME}
    for section in re.split(r"^={3,}$", text, flags=re.MULTILINE):
        m = re.search(r"^MSG:\s+(\S+)$", section, flags=re.MULTILINE)
        if m:
            name, section = m.group(1), section[:m.start()] + section[m.end():]
        pkg, fields = name.split("/")[0], []
        for line in section.splitlines():
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            ftype, rest = line.split(None, 1)
            if "=" in rest:
                continue  # a constant
            array = None
            if ftype.endswith("]"):
                ftype, size = ftype[:-1].split("[")
                array = int(size) if size and not size.startswith("<=") else -1
            ftype = ftype.split("<=")[0]
            if ftype not in _PRIMITIVE and ftype not in ("bool", "string"):
                ftype = ftype if "/" in ftype else f"{pkg}/{ftype}"
            fields.append((ftype, rest.split()[0], array))
        defs[name] = defs[f"{pkg}/{name.split('/')[-1]}"] = fields
    return defs


class _Cdr:
    """Reads a CDR payload as the ROS 2 decoder does, each number an ITok / FTok with its
    place (byte offset, numpy dtype)."""

    def __init__(self, data: bytes, defs: dict):
        self.data, self.defs, self.at = data, defs, 4
        self.order = "<" if data[1] & 1 else ">"

    def number(self, code: str):
        dt = np.dtype(self.order + code) if code[1] != "1" else np.dtype(code)
        if dt.itemsize > 1:
            self.at += -(self.at - 4) % dt.itemsize
        place, self.at = (self.at, dt), self.at + dt.itemsize
        return _tok(struct.unpack_from(self.order + _STRUCT[code], self.data, place[0])[0], place)

    def string(self) -> str:
        n = int(self.number("u4"))
        text, self.at = self.data[self.at:self.at + max(n - 1, 0)], self.at + n
        if len(text) < n - 1:
            raise ValueError("string beyond the payload")
        return text.decode("utf-8")

    def one(self, ftype: str):
        if ftype == "bool":
            return self.number("u1") != 0
        if ftype == "string":
            return self.string()
        if ftype in _PRIMITIVE:
            return self.number(_PRIMITIVE[ftype])
        fields = self.defs[ftype]
        if not fields:
            self.at += 1  # an empty message holds one uint8
        return SimpleNamespace(**{name: self.field(t, a) for t, name, a in fields})

    def field(self, ftype: str, array):
        if array is None:
            return self.one(ftype)
        n = int(self.number("u4")) if array < 0 else array
        if ftype in ("byte", "uint8"):
            raw, self.at = self.data[self.at:self.at + n], self.at + n
            return raw
        return [self.one(ftype) for _ in range(n)]


def _cdr_layout(schema, data: bytes):
    defs = _msgdefs(schema.name, schema.data.decode())
    tapped = _Cdr(data, defs).one(schema.name)
    free = np.zeros(len(data), dtype=bool)
    for tok in _leaves(tapped):
        off, dt = tok.place
        free[off:off + dt.itemsize] = True
    positions = np.flatnonzero(~free)
    expected = np.frombuffer(data, dtype=np.uint8)[positions].copy()
    return CdrLayout(len(data), positions, expected), tapped


def _same(ours, theirs) -> bool:
    """Whether tapped message ``ours`` holds what the decoder made of the same payload: the
    same fields in the same order, lists as long, values equal (NaN too)."""
    if isinstance(ours, SimpleNamespace):
        names = list(vars(ours))
        return names == list(getattr(type(theirs), "__slots__", ())) and all(
            _same(getattr(ours, k), getattr(theirs, k)) for k in names)
    if isinstance(ours, list):
        return isinstance(theirs, list) and len(ours) == len(theirs) and all(
            map(_same, ours, theirs))
    kind = int if isinstance(ours, ITok) else float if isinstance(ours, FTok) else type(ours)
    if type(theirs) is not kind:
        return False
    return ours == theirs or (ours != ours and theirs != theirs)


def _leaves(obj):
    """Every ITok/FTok stored in a decoded ROS 2 message (lists and nested messages)."""
    stack = [obj]
    while stack:
        o = stack.pop()
        if isinstance(o, (ITok, FTok)):
            yield o
        elif isinstance(o, list):
            stack.extend(o)
        elif isinstance(o, SimpleNamespace):
            stack.extend(vars(o).values())


def place_of(tok) -> object | None:
    """The place of a resolved number (None if it is not a tapped number)."""
    return tok.place if isinstance(tok, (ITok, FTok)) else None
