"""fdi-audit: fault detection and isolation in recorded input/output logs.

Implements and extends Srinivasan & Batur (1994): recursive ARX identification,
moving-window transition-zone detection and decision-directed clustering.
"""

__version__ = "0.1.0"
