"""Stage 2 in a thread beside stage 1: the settled stretches of a log go to a
``stage2.Classifier`` through a queue, so clustering runs while the log is still read and
tracked (stage 1's kernels and the CSV/MCAP parsers release the GIL)."""

from __future__ import annotations

import queue
import sys
import threading
from contextlib import contextmanager

from fdi_audit.stage2 import Classifier


class Stage2Thread:
    """A target for ``settling.Settler`` (``patterns``, ``stretch``) that applies the calls
    to ``classifier`` in its own thread, in order. ``join()`` waits for them and returns
    the classifier (or re-raises what it raised); ``cancel()`` drops the rest (a stream
    pass that did not hold)."""

    def __init__(self, classifier: Classifier):
        self.classifier = classifier
        self.calls: queue.SimpleQueue = queue.SimpleQueue()
        self.error: BaseException | None = None
        self.cancelled = False
        self.thread = threading.Thread(target=self.run, name="fdi-audit stage 2", daemon=True)
        self.thread.start()

    def patterns(self, patterns: list) -> None:
        self.calls.put((self.classifier.patterns, patterns))

    def stretch(self, stretch) -> None:
        self.calls.put((self.classifier.stretch, stretch))

    def run(self) -> None:
        while (call := self.calls.get()) is not None:
            if self.error is None and not self.cancelled:
                try:
                    call[0](call[1])
                except BaseException as e:  # noqa: BLE001 - re-raised by join
                    self.error = e

    def cancel(self) -> None:
        self.cancelled = True
        self.calls.put(None)

    def join(self) -> Classifier:
        self.calls.put(None)
        self.thread.join()
        if self.error is not None:
            raise self.error
        return self.classifier


@contextmanager
def quick_handover(seconds: float = 0.001):
    """Let threads hand the GIL over every ``seconds`` (Python's default is 5 ms): stage 1
    returns from its kernel hundreds of times per log and would wait for stage 2's thread
    that long each time."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(seconds)
    try:
        yield
    finally:
        sys.setswitchinterval(before)
