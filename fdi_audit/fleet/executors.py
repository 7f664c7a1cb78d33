"""Where an audit's tasks run: in this process, one after another (no scheduler), or on a
Dask cluster (``--scheduler ADDRESS``; ``local`` starts a ``distributed.LocalCluster``).
Both give ``map(fn, items, **common)`` (the futures of ``fn(item, **common)``, in order) and
``as_completed(futures)``: (future, its result or the exception it raised) as each
finishes."""

from __future__ import annotations

import functools
import logging
import os
from contextlib import contextmanager
from typing import Iterator

from fdi_audit.errors import SchedulerError

#: times Dask runs a task again after it raised (a worker fault, not a bad log)
RETRIES = 2
#: seconds to wait for a remote scheduler
CONNECT_TIMEOUT = 10


class InProcess:
    """No scheduler: each task is a call made in this process when its turn comes, in order."""

    workers = 1

    def map(self, fn, items, **common) -> list[functools.partial]:
        return [functools.partial(fn, item, **common) for item in items]

    def as_completed(self, calls) -> Iterator[tuple[functools.partial, object]]:
        for call in list(calls):
            try:
                yield call, call()
            except Exception as e:  # noqa: BLE001 - handed to the caller, as Dask hands it
                yield call, e


class OnDask:
    """A Dask ``distributed.Client`` on the scheduler at ``address``, or on a new
    LocalCluster of ``workers`` single-threaded worker processes (default: one a core)."""

    def __init__(self, address: str, workers: int | None = None):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise SchedulerError("--scheduler needs Dask distributed; install it with "
                                 "pip install 'fdi-audit[fleet]'") from None
        self.cluster = None
        try:
            if address == "local":
                self.cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                            processes=True, dashboard_address=None, silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
            else:
                self.client = Client(address, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as e:
            self.close()
            raise SchedulerError(f"cannot reach the Dask scheduler at {address} ({e}); start one "
                                 f"(dask scheduler) and pass its address, e.g. --scheduler "
                                 f"tcp://host:8786, or pass --scheduler local") from None
        self.workers = len(self.client.scheduler_info().get("workers", {})) or workers or 1
        self.check_same_code()

    def check_same_code(self) -> None:
        """Refuse workers that run another fdi-audit than this client: their results would
        not be this version's (and the registry not what a sequential analyze gives)."""
        from fdi_audit.fleet.tasks import code_digest

        mine = code_digest()
        try:
            theirs = self.client.run(code_digest)
        except Exception as e:  # noqa: BLE001 - e.g. fdi_audit not importable on a worker
            self.close()
            raise SchedulerError(f"the Dask workers cannot run fdi-audit ({type(e).__name__}: {e}); install "
                                 f"this fdi-audit in the workers' environment") from None
        other = sorted(w for w, d in theirs.items() if d != mine)
        if other:
            self.close()
            raise SchedulerError(f"{len(other)} Dask worker(s) run another fdi-audit than this client (e.g. "
                                 f"{other[0]}); install the same version on the workers and here")

    def map(self, fn, items, **common):
        """One graph for all ``items`` (a submit each cost the scheduler, which shares the
        client's cores on a LocalCluster, as much again). ``common`` goes with each task
        rather than scattered once: scattered data has no recipe, so the results lost with
        a dead worker could not be computed again."""
        return self.client.map(fn, list(items), pure=False, retries=RETRIES, **common)

    def as_completed(self, futures):
        """The results fetched in batches as they finish (one request each cost the
        client's event loop a round trip a log)."""
        from distributed import as_completed

        for future, result in as_completed(futures, with_results=True, raise_errors=False):
            yield future, result[1] if future.status == "error" else result  # (type, exception, traceback)

    def close(self) -> None:
        for part in (getattr(self, "client", None), self.cluster):
            if part is not None:
                part.close()


@contextmanager
def executor(scheduler: str | None = None, workers: int | None = None):
    """``InProcess`` without ``scheduler``, else ``OnDask``; closed on leaving."""
    if scheduler is None:
        if workers not in (None, 1):
            raise SchedulerError(f"--workers {workers} needs a cluster; add --scheduler local "
                                 f"(or the address of yours)")
        yield InProcess()
        return
    ex = OnDask(scheduler, workers)
    try:
        yield ex
    finally:
        ex.close()
