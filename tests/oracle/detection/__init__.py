"""Moving-window residual tests and the transition-zone state machine."""

from oracle.detection.window import MovingWindow
from oracle.detection.zones import ZoneDetector

__all__ = ["MovingWindow", "ZoneDetector"]
