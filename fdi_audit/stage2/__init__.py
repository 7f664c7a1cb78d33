"""Stage 2, over the patterns of one or more logs in order: decision-directed clustering
(``ddc``, its d x d linear algebra in C, ``_ddc.c``), the learned clusters (``state``), and the
classifier that turns stretches into segments as stage 1 settles them (``classifier``)."""

from fdi_audit.stage2.classifier import (EXACT_FIT, Classifier, LogOutput, Segment, classify, decide_patterns,
                                         feed_stage2)
from fdi_audit.stage2.ddc import Decision, DecisionDirectedClusterer, apply_floor
from fdi_audit.stage2.state import ClusterState

__all__ = ["EXACT_FIT", "Classifier", "ClusterState", "Decision", "DecisionDirectedClusterer", "LogOutput", "Segment",
           "apply_floor", "classify", "decide_patterns", "feed_stage2"]
