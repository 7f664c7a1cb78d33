"""Message decoders per MCAP channel: JSON, ROS 2 CDR (ros2msg schemas), protobuf.

``Decoders(source).decode(channel, schema, data)`` returns a dict (JSON) or a message object
(ROS 2 / protobuf) that ``fields.resolve`` walks; every failure is a LogReadError.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import re
import threading
import warnings

from fdi_audit.errors import LogReadError
from fdi_audit.logs.data import one_line

MAX_JSON = 4 * 2**20  #: largest JSON message accepted [bytes]
SUPPORTED = "json, cdr (ROS 2 ros2msg schemas), protobuf"


class Decoders:
    """Caches one decode function per channel id; ``None`` marks an unsupported channel."""

    def __init__(self, source: str):
        self.source = source
        self._fn: dict[int, object] = {}
        self._ros2 = self._proto = None

    def why_unsupported(self, channel, schema) -> str | None:
        """None if ``channel`` can be decoded, else the reason (for messages and inspect)."""
        enc = channel.message_encoding
        if enc == "json":
            return None
        if enc == "cdr":
            if schema is None or schema.encoding != "ros2msg":
                kind = schema.encoding if schema is not None else "no schema"
                return (f"CDR with {kind!r} schema (only ros2msg schemas can be decoded; "
                        f"re-record with ros2msg message definitions)")
            return None
        if enc == "protobuf":
            return None if schema is not None and schema.encoding == "protobuf" else \
                "protobuf without a protobuf schema"
        return f"message encoding {enc!r} (supported: {SUPPORTED})"

    def decode(self, channel, schema, data: bytes):
        fn = self._fn.get(channel.id)
        if fn is None:
            fn = self._fn[channel.id] = self._make(channel, schema)
        try:
            return fn(data)
        except LogReadError:
            raise
        except RecursionError:
            raise LogReadError(f"a message on {channel.topic} of {self.source} is nested too "
                               f"deeply to decode; the file is corrupt or hostile") from None
        except Exception as e:  # third-party decoders raise anything on damaged bytes
            raise LogReadError(f"cannot decode a {channel.message_encoding} message on "
                               f"{channel.topic} of {self.source} ({type(e).__name__}: "
                               f"{str(e)[:80]}); the file is damaged or its schema is wrong"
                               ) from None

    def _make(self, channel, schema):
        why = self.why_unsupported(channel, schema)
        if why:
            raise LogReadError(f"channel {channel.topic} of {self.source} cannot be decoded: "
                               f"{why}")
        enc = channel.message_encoding
        if enc == "json":
            return self._json
        said = io.StringIO()
        try:
            with quiet(said):
                fn = self._factory(enc).decoder_for(enc, schema)
        except Exception as e:
            raise LogReadError(f"the {schema.encoding} schema {schema.name!r} of {channel.topic} "
                               f"in {self.source} cannot be parsed{_culprit(said.getvalue())} "
                               f"({type(e).__name__}: {one_line(e, 120)}); re-record with a "
                               f"valid schema") from None
        if fn is None:
            raise LogReadError(f"no decoder for {channel.topic} of {self.source}")
        return fn

    def _factory(self, enc: str):
        if enc == "cdr":
            if self._ros2 is None:
                from mcap_ros2.decoder import DecoderFactory
                self._ros2 = DecoderFactory()
            return self._ros2
        if self._proto is None:
            from mcap_protobuf.decoder import DecoderFactory
            self._proto = DecoderFactory()
        return self._proto

    def _json(self, data: bytes):
        if len(data) > MAX_JSON:
            raise LogReadError(f"a JSON message of {len(data)} bytes in {self.source} exceeds "
                               f"the {MAX_JSON} byte limit; refusing it")
        try:
            return json.loads(data)
        except ValueError as e:
            raise LogReadError(f"a message in {self.source} is not valid JSON "
                               f"({str(e)[:60]}); fix the exporter") from None


_QUIET = threading.Lock()


@contextlib.contextmanager
def quiet(said: io.StringIO):
    """Catch what the decoder libraries print (mcap_ros2's schema parser prints the bad line
    to stderr before it raises), log or warn into ``said`` instead of the user's terminal.
    sys.stdout/stderr are process-wide: the lock keeps two threads from swapping them at once,
    and the window is one schema parse."""
    handler = logging.StreamHandler(said)
    root = logging.getLogger()
    with _QUIET, contextlib.redirect_stderr(said), contextlib.redirect_stdout(said), \
            warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        root.addHandler(handler)
        try:
            yield said
        finally:
            root.removeHandler(handler)
            for w in caught:
                said.write(f"{w.category.__name__}: {w.message}\n")


def _culprit(text: str) -> str:
    """The schema line a decoder library complained about, as " (line '...')", or ""."""
    m = re.search(r"Error processing '(.*?)' of '", text) or re.search(
        r"Error with: \S+ \S+ (.*)", text)
    return f" (line {one_line(m.group(1), 80)!r})" if m else ""
