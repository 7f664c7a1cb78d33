"""Stage 1 of the first log, begun before stage 2 can start.

Stage 2 starts from the registry's clusters, and opening the registry (importing sqlalchemy
and alembic, creating or checking the schema, reading the clusters, waiting for the logs'
sha256) takes about a second on one core. Meanwhile the first log is read and tracked on
the other (the stage-1 kernel releases the GIL), its settled stretches queued for stage 2,
which waits in its thread for the starting clusters (``join``). If the log is not to be
analysed this way after all (the registry has it, or stage 2 runs another way), ``cancel``
drops it. The results are those of starting it after the registry was read: only the order
in time differs."""

from __future__ import annotations

import threading
from concurrent.futures import Future

from fdi_audit.analysis import Abandoned, Selectors, log_together
from fdi_audit.config import Config
from fdi_audit.logs import LogData
from fdi_audit.stage2 import Classifier
from fdi_audit.stage2_thread import quick_handover


class HeadStart:
    """``log_together`` of ``path`` in a background thread from construction on, from the
    Classifier that ``join`` will give. ``sha256``: the file's, a Future of it, or None.
    Use it as a context manager: leaving it cancels what was not joined."""

    def __init__(self, path: str, sha256, selectors: Selectors, config: Config):
        self.path = path
        self.before: Future = Future()
        self.stop = threading.Event()
        self.result: tuple[LogData, Classifier] | None = None
        self.error: BaseException | None = None
        self.handover = quick_handover()  # see ``stage2_thread.quick_handover``
        self.handover.__enter__()
        self.thread = threading.Thread(target=self.run, args=(sha256, selectors, config),
                                       name="fdi-audit head start", daemon=True)
        self.thread.start()

    def run(self, sha256, selectors: Selectors, config: Config) -> None:
        try:
            self.result = log_together(self.path, sha256, selectors, config, self.before.result, self.stop)
        except BaseException as e:  # noqa: BLE001 - re-raised by join
            self.error = e

    def join(self, before: Classifier) -> tuple[LogData, Classifier]:
        """Give stage 2 its starting Classifier and wait for the log: (LogData, the
        Classifier after it), as ``log_together``; re-raises what the log raised."""
        self.before.set_result(before)
        self.thread.join()
        if self.error is not None:
            raise self.error
        return self.result

    def cancel(self) -> None:
        """Stop the log's stage 1 and 2 (at their next block) and wait for them to end."""
        self.stop.set()
        if not self.before.done():
            self.before.set_exception(Abandoned(self.path))
        self.thread.join()

    def __enter__(self) -> HeadStart:
        return self

    def __exit__(self, *exc) -> None:
        self.cancel()
        self.handover.__exit__(*exc)
