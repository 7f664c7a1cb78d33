"""Stage 2 in a thread beside stage 1: the settled stretches of a log go to a
``stage2.Classifier`` through a queue, so clustering runs while the log is still read and
tracked.

Stage 2 holds the GIL nearly all the time, and stage 1's Python parts (alignment, step
statistics, the excitation check) release and retake it at every larger numpy call, waiting
up to a switch interval each time: measured, stage 1 and 2 in two free-running threads took
as long as one after the other. So stage 2 runs only while stage 1 is inside its kernel
(``beside``), which releases the GIL and takes longer than stage 2 needs; it stops at the
next few patterns when the kernel returns, and runs freely once stage 1 is done."""

from __future__ import annotations

import queue
import sys
import threading
from contextlib import contextmanager
from typing import Callable

from fdi_audit.stage2 import Classifier


#: patterns per step of stage 2: how long stage 1 may wait for it when its kernel returns
STEP = 64


class Stage2Thread:
    """A target for ``settling.Settler`` (``patterns``, ``stretch``) that applies the calls
    to the classifier ``start()`` returns in its own thread, in order, while inside
    ``beside()``; ``start`` may block (the starting clusters may not be known yet) while the
    calls queue up. ``join()`` lets it run to the end and returns the classifier (or
    re-raises what it or ``start`` raised); ``cancel()`` drops the rest (a stream pass that
    did not hold)."""

    def __init__(self, start: Callable[[], Classifier]):
        self.start = start
        self.classifier: Classifier | None = None
        self.calls: queue.SimpleQueue = queue.SimpleQueue()
        self.error: BaseException | None = None
        self.cancelled = self.finished = False
        self.go = threading.Event()
        self.thread = threading.Thread(target=self.run, name="fdi-audit stage 2", daemon=True)
        self.thread.start()

    @contextmanager
    def beside(self):
        """Let stage 2 run while inside (stage 1 in its GIL-free kernel)."""
        self.go.set()
        try:
            yield
        finally:
            if not self.finished:
                self.go.clear()

    def patterns(self, patterns: list) -> None:  # equal to one call (``Classifier.patterns``)
        for i in range(0, len(patterns), STEP):
            self.calls.put((Classifier.patterns, patterns[i:i + STEP]))

    def stretch(self, stretch) -> None:
        self.calls.put((Classifier.stretch, stretch))

    def run(self) -> None:
        try:
            self.classifier = self.start()
        except BaseException as e:  # noqa: BLE001 - re-raised by join
            self.error = e
        while (call := self.calls.get()) is not None:
            self.go.wait()
            if self.error is None and not self.cancelled:
                try:
                    call[0](self.classifier, call[1])
                except BaseException as e:  # noqa: BLE001 - re-raised by join
                    self.error = e

    def cancel(self) -> None:
        self.cancelled = True
        self.finish()

    def finish(self) -> None:
        """No more calls: run the queued ones freely."""
        self.finished = True
        self.go.set()
        self.calls.put(None)

    def join(self) -> Classifier:
        self.finish()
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
