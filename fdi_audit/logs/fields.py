"""Field selectors on decoded messages: ``TOPIC:PATH`` where PATH is dotted with indices.

Examples: ``/servo:u``, ``/imu:linear_acceleration.x``, ``/joint_states:position[1]``,
``/joint_states:position[name=servo]`` (index of "servo" in the sibling list ``name``).
Messages may be JSON (dicts and lists), ROS 2 (objects with ``__slots__``) or protobuf.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from fdi_audit.errors import SelectorError

_KEY = r"[A-Za-z_][\w-]*"
_PATH = re.compile(rf"{_KEY}(?:\.{_KEY}|\[-?\d+\]|\[[A-Za-z_]\w*=[^\]]*\])*")
_STEP = re.compile(rf"\.?({_KEY})|\[(-?\d+)\]|\[([A-Za-z_]\w*)=([^\]]*)\]")
MAX_DEPTH = 32      #: deepest nesting walked when listing fields
MAX_LISTED = 200    #: most numeric fields listed per message


@dataclass(frozen=True)
class Selector:
    """``topic`` (None: any) and ``steps``: tuple of ('key', name) | ('index', i) |
    ('match', key, value); ``text`` is the path as the user wrote it."""

    topic: str | None
    steps: tuple
    text: str


def split_selector(selector: str) -> tuple[str | None, str]:
    """'/topic:a.b' -> ('/topic', 'a.b'); 'a.b' -> (None, 'a.b')."""
    if ":" in selector:
        topic, path = selector.rsplit(":", 1)
        return topic or None, path
    return None, selector


def parse_selector(selector: str, flag: str = "--input") -> Selector:
    """Parse ``TOPIC:PATH``; raises SelectorError with the syntax on malformed paths."""
    topic, path = split_selector(str(selector))
    if not _PATH.fullmatch(path):
        raise SelectorError(f"cannot parse {flag} {selector!r}; write TOPIC:FIELD, e.g. "
                            f"/joint_states:position[1], /imu:linear_acceleration.x or "
                            f"/joint_states:position[name=servo]")
    steps = []
    for key, idx, mk, mv in _STEP.findall(path):
        if key:
            steps.append(("key", key))
        elif idx:
            steps.append(("index", int(idx)))
        else:
            steps.append(("match", mk, mv.strip().strip("'\"")))
    return Selector(topic, tuple(steps), path)


def _child(obj, name: str):
    if isinstance(obj, dict):
        return obj[name]
    if isinstance(obj, (list, tuple, str, bytes, int, float)) or obj is None:
        raise KeyError(name)
    try:
        return getattr(obj, name)
    except AttributeError:
        raise KeyError(name) from None


def resolve(msg, steps: tuple):
    """The value at ``steps`` in ``msg``; raises KeyError/IndexError/TypeError/ValueError."""
    parent, obj = None, msg
    for step in steps:
        if step[0] == "key":
            parent, obj = obj, _child(obj, step[1])
        elif step[0] == "index":
            if isinstance(obj, (dict, str)):
                raise TypeError("not a list")
            obj = obj[step[1]]
        else:
            names = list(_child(parent, step[1]))
            obj = obj[names.index(step[2])]
    return obj


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _items(obj):
    if isinstance(obj, dict):
        return list(obj.items())
    desc = getattr(obj, "DESCRIPTOR", None)
    if desc is not None and hasattr(desc, "fields"):  # protobuf
        return [(f.name, getattr(obj, f.name)) for f in desc.fields]
    slots = getattr(type(obj), "__slots__", None)
    if slots and not isinstance(obj, (list, tuple)):
        return [(s, getattr(obj, s, None)) for s in slots]
    return None


def numeric_paths(msg) -> list[str]:
    """Selector paths of the numeric leaves of ``msg`` (at most MAX_LISTED), e.g.
    ['header.stamp.sec', 'position[0]', 'position[name=servo]']."""
    out: list[str] = []

    def walk(obj, path, depth, siblings):
        if len(out) >= MAX_LISTED or depth > MAX_DEPTH:
            return
        if is_number(obj):
            out.append(path)
            return
        if isinstance(obj, (str, bytes, bool)) or obj is None:
            return
        items = _items(obj)
        if items is not None:
            strs = {k: list(v) for k, v in items
                    if not isinstance(v, (str, bytes, dict)) and _is_str_list(v)}
            for k, v in items:
                walk(v, f"{path}.{k}" if path else str(k), depth + 1, strs)
            return
        try:
            seq = list(obj)[:MAX_LISTED]
        except TypeError:
            return
        key, names = next(((k, v) for k, v in siblings.items()
                           if len(v) == len(seq) and not path.endswith(k)), (None, None))
        for i, v in enumerate(seq):
            if names is not None and is_number(v):
                out.append(f"{path}[{key}={names[i]}]")
            else:
                walk(v, f"{path}[{i}]", depth + 1, {})

    walk(msg, "", 0, {})
    return out


def _is_str_list(v) -> bool:
    try:
        seq = list(v) if isinstance(v, (list, tuple)) or hasattr(v, "__len__") else None
    except TypeError:
        return False
    return bool(seq) and all(isinstance(s, str) for s in seq)


_STAMPS = (("header", "stamp"), ("timestamp",))
_LOOKUP = (KeyError, IndexError, TypeError, ValueError, AttributeError)


def header_stamp_ns(msg) -> int:
    """header.stamp (sec, nanosec) or protobuf timestamp (seconds, nanos) as int ns."""
    sec, nsec = header_stamp(msg)
    return int(sec) * 1_000_000_000 + int(nsec)


def header_stamp(msg) -> tuple:
    """The (seconds, nanoseconds) numbers of header.stamp or a protobuf timestamp."""
    for path in _STAMPS:
        try:
            st = resolve(msg, tuple(("key", p) for p in path))
        except _LOOKUP:
            continue
        for s, n in (("sec", "nanosec"), ("seconds", "nanos"), ("sec", "nsec")):
            try:
                sec, nsec = resolve(st, (("key", s),)), resolve(st, (("key", n),))
            except _LOOKUP:
                continue
            if is_number(sec) and is_number(nsec):
                return sec, nsec
    raise KeyError("header.stamp")
