"""Moving-window residual tests and the transition-zone state machine."""

from fdi_audit.detection.window import MovingWindow
from fdi_audit.detection.zones import ZoneDetector

__all__ = ["MovingWindow", "ZoneDetector"]
