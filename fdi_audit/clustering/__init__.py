"""Decision-directed clustering of converged parameter estimates."""

from fdi_audit.clustering.ddc import Decision, DecisionDirectedClusterer, apply_floor
from fdi_audit.clustering.state import ClusterState

__all__ = ["ClusterState", "Decision", "DecisionDirectedClusterer", "apply_floor"]
