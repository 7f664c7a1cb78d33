"""Where the numbers sit in the messages of one channel, learnt from its first message.

``layout_of(channel, schema, data)`` decodes the first message once more with *tapped*
numbers: every number is an ``ITok`` / ``FTok`` (an int / float that also knows its place),
so a selector resolved on it (``fields.resolve``) names the place of the selected number.

- ROS 2 CDR: the place is (byte offset, numpy dtype). Every byte of the first payload that
  is not a number stored in the message (the encapsulation header, string and sequence
  lengths, strings, padding) is layout: a later payload of the same length with the same
  layout bytes is read by the decoder through exactly the same offsets.
- JSON: the place is the index of the number token. A later message with the same bytes
  outside its number tokens (``_mcap.json_template``) parses to the same structure; its
  numbers are converted as json.loads does: ints exactly, floats correctly rounded (the
  Eisel-Lemire algorithm on <= 19 significant digits; longer numbers go one by one).

Anything else (protobuf, big-endian ``>i8``-like times, an unparsable schema) has no layout:
those channels are decoded message by message."""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fdi_audit.logs import _mcap as K
from fdi_audit.logs.mcap_decode import MAX_JSON, quiet

_SOURCE = Path(K.__file__).with_name("_mcap.c")
if _SOURCE.is_file() and hashlib.sha256(_SOURCE.read_bytes()).hexdigest() != K.SOURCE_SHA256:
    raise ImportError(f"{K.__file__} was built from another _mcap.c than the one beside it: "
                      "rebuild it (pip install -e . in a source tree)")


def _pow5_table() -> np.ndarray:
    """The 128-bit truncated powers of five 5**q, q = Q_MIN..Q_MAX, as Eisel-Lemire needs
    them: high uint64 words, then low words, shape (2 * (Q_MAX - Q_MIN + 1),)."""
    hi, lo = [], []
    for q in range(K.Q_MIN, K.Q_MAX + 1):
        if q < 0:
            p5 = 5 ** -q
            z = p5.bit_length()  # 2**z > p5 (no power of five is a power of two)
            if q >= -27:
                c = 2 ** (z + 127) // p5 + 1
            else:
                c = 2 ** (2 * z + 128) // p5 + 1
                while c >= 1 << 128:
                    c //= 2
        else:
            c = 5 ** q
            while c < 1 << 127:
                c *= 2
            while c >= 1 << 128:
                c //= 2
        hi.append(c >> 64)
        lo.append(c & (2**64 - 1))
    return np.array(hi + lo, dtype=np.uint64)


POW5 = _pow5_table()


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
                        kind, POW5) >= 0:
            return None
        out = []
        for c in range(w):
            isint = kind[:, c] == K.INT
            out.append(ival[:, c].copy() if isint.all() else
                       np.where(isint, ival[:, c].astype(np.float64), fbits[:, c].view(np.float64)))
        return out


def layout_of(channel, schema, data: bytes):
    """(layout, tapped message) of the first message ``data`` of ``channel``, or None."""
    try:
        if channel.message_encoding == "json":
            return _json_layout(data)
        if channel.message_encoding == "cdr" and schema is not None \
                and schema.encoding == "ros2msg":
            with quiet(io.StringIO()):  # the schema parser prints what it does not like
                return _cdr_layout(schema, data)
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
    nt, ns = K.json_template(data, 0, len(data), template, slots, POW5)
    if ns != count[0]:
        return None
    return JsonLayout(template[:nt].copy(), slots[:ns].copy()), tapped


def _cdr_layout(schema, data: bytes):
    from mcap_ros2 import _cdr
    from mcap_ros2._dynamic import TimeDefinition, _for_each_msgdef, _read_complex_type

    dtypes = {}
    for name, size in (("int16", 2), ("uint16", 2), ("int32", 4), ("uint32", 4), ("int64", 8),
                       ("uint64", 8), ("float32", 4), ("float64", 8)):
        code = name[0] if name[0] in "uf" else "i"
        for end, order in (("le", "<"), ("be", ">")):
            dtypes[getattr(_cdr, f"unpack_{name}{end}")] = np.dtype(f"{order}{code}{size}")
    dtypes[_cdr.unpack_int8], dtypes[_cdr.unpack_uint8] = np.dtype("i1"), np.dtype("u1")

    class Tap(_cdr.CdrReader):
        __slots__ = ()

        def _unpack(self, fn, size):
            if size > 1:
                self._align(size)
            value = fn(self.data, self.offset)[0]
            place = (self.offset, dtypes[fn])
            self.offset += size
            return _tok(value, place)

    msgdefs = {"builtin_interfaces/Time": TimeDefinition,
               "builtin_interfaces/Duration": TimeDefinition}

    def keep(name, short, msgdef):
        msgdefs[name] = msgdefs[short] = msgdef

    _for_each_msgdef(schema.name, schema.data.decode(), keep)
    tapped = _read_complex_type(msgdefs[schema.name], msgdefs, Tap(data), {})
    free = np.zeros(len(data), dtype=bool)
    for tok in _leaves(tapped):
        off, dt = tok.place
        free[off:off + dt.itemsize] = True
    positions = np.flatnonzero(~free)
    expected = np.frombuffer(data, dtype=np.uint8)[positions].copy()
    return CdrLayout(len(data), positions, expected), tapped


def _leaves(obj):
    """Every ITok/FTok stored in a decoded ROS 2 message (lists and nested messages)."""
    stack = [obj]
    while stack:
        o = stack.pop()
        if isinstance(o, (ITok, FTok)):
            yield o
        elif isinstance(o, list):
            stack.extend(o)
        elif hasattr(type(o), "__slots__") and not isinstance(o, (str, bytes)):
            stack.extend(getattr(o, s, None) for s in type(o).__slots__)


def place_of(tok) -> object | None:
    """The place of a resolved number (None if it is not a tapped number)."""
    return tok.place if isinstance(tok, (ITok, FTok)) else None
