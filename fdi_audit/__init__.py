"""fdi-audit: fault detection and isolation in recorded input/output logs.

Implements and extends Srinivasan & Batur (1994): recursive ARX identification,
moving-window transition-zone detection and decision-directed clustering.
"""

__version__ = "0.1.0"

from fdi_audit.kernel import prepare_numba_cache as _prepare_numba_cache

_prepare_numba_cache()  # before any module of ours imports numba (issue 14, defect 12)
