"""Stage 1 of one gap-free piece over whole arrays, and the pieces every caller shares:
the shortest log it works on and the input's excitation check beside the tracker."""

from __future__ import annotations

import numpy as np

from fdi_audit.config import Config
from fdi_audit.errors import LogDataError
from fdi_audit.stage1.excitation import ExcitationMonitor
from fdi_audit.stage1.stretches import Stretch
from fdi_audit.stage1.trace import Trace
from fdi_audit.stage1.tracker import ZoneTracker
from fdi_audit.stage1.unexcited import mark_unexcited


def min_samples(config: Config) -> int:
    """The fewest samples the detector works on: two windows and the regressor's lags."""
    return 2 * config.detection.window + max(config.model.na, config.model.nk + config.model.nb)


def check_samples(n: int, config: Config) -> None:
    """Raise unless ``n`` samples are enough for the detector (``min_samples``)."""
    need = min_samples(config)
    if n < need:
        raise LogDataError(
            f"the log has {n} samples but the detector needs at least {need} "
            f"(two windows of N = {config.detection.window}); record longer or pass a smaller --window")


def excitation_monitor(config: Config) -> ExcitationMonitor:
    """The input's excitation check for ``config``: order na + nb, the detector's window."""
    return ExcitationMonitor(config.model.dim, config.detection.window)


def unexcited_reach(config: Config) -> int:
    """The longest detector window [samples]: how far back a test looks (``mark_unexcited``)."""
    return max(config.detection.parameter_scales) * config.detection.window


def finish_stage1(tracker: ZoneTracker, monitor: ExcitationMonitor, config: Config) -> list[Stretch]:
    """Close the tracker's stretches and mark the monitor's unexcited spans in them. Stage 1
    of one gap-free piece, streaming: feed both the same blocks (``tracker.feed(u, y)``,
    ``monitor.feed(u)``), then call this."""
    return mark_unexcited(tracker.finish(), monitor.spans(), unexcited_reach(config))


def traced_stage1(u: np.ndarray, y: np.ndarray, config: Config,
                  trace_every: int = 0) -> tuple[list[Stretch], Trace | None]:
    """Stage 1 over whole arrays u, y (shape (n,)), unexcited input marked, keeping the
    per-sample ``Trace`` every ``trace_every`` samples (0 = none): (stretches, trace or
    None). Refuses logs shorter than two windows."""
    check_samples(len(y), config)
    tracker = ZoneTracker(config, trace_every).feed(u, y)
    return finish_stage1(tracker, excitation_monitor(config).feed(u), config), tracker.trace


def run_stage1(u: np.ndarray, y: np.ndarray, config: Config) -> list[Stretch]:
    """``traced_stage1`` without a trace: the stretches."""
    return traced_stage1(u, y, config)[0]
