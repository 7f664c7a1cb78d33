"""Stage 1, per log and streaming: recursive ARX estimation, the moving-window tests and the
transition zones (``tracker``, its per-sample loop in C), the input's excitation check
(``excitation``, ``unexcited``), and the hand-over of settled stretches to stage 2
(``settling``)."""

from fdi_audit.stage1.run import (check_samples, excitation_monitor, finish_stage1, min_samples, run_stage1,
                                  traced_stage1, unexcited_reach)
from fdi_audit.stage1.stretches import Pattern, Stretch
from fdi_audit.stage1.trace import MAX_POINTS, Trace, default_every
from fdi_audit.stage1.tracker import ZoneTracker

__all__ = ["MAX_POINTS", "Pattern", "Stretch", "Trace", "ZoneTracker", "check_samples", "default_every",
           "excitation_monitor", "finish_stage1", "min_samples", "run_stage1", "traced_stage1", "unexcited_reach"]
