"""Offline, two-sided segmentation: what a recorded log allows that an online monitor
cannot. Stage 1 keeps the samples around its transition zones (``keep``); once stage 2 has
classified the stretches on either side, each change is located by maximum likelihood
between the two neighbours' models, with a bootstrap confidence interval (``split``), and
the zone shrinks to the samples that cannot be attributed (``refine``). No I/O."""

from fdi_audit.offline.keep import ZoneKeeper, ZoneSamples
from fdi_audit.offline.refine import two_sided
from fdi_audit.offline.split import ChangePoint, locate_change, locate_onset

__all__ = ["ChangePoint", "ZoneKeeper", "ZoneSamples", "locate_change", "locate_onset", "two_sided"]
