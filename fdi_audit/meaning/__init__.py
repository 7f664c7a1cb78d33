"""What a cluster means: its ARX mean as a continuous-time model with intervals
(``continuous``, ``figures``, ``uncertainty``), changes against a reference cluster, and a
diagnosis hint for known physical structures (``plants``, ``hint``); ``assemble`` puts them
together for a system's clusters, ``curves`` gives step and Bode curves for plots, ``text``
formats for the terminal. No I/O."""

from fdi_audit.meaning.assemble import meaning_of, reference_of
from fdi_audit.meaning.continuous import Continuous, NoZohEquivalent, Structure, to_continuous
from fdi_audit.meaning.hint import Hint, Mean, suggest
from fdi_audit.meaning.plants import KnownPlant, known_plant
from fdi_audit.meaning.uncertainty import Description, compare, describe

__all__ = ["Continuous", "Description", "Hint", "KnownPlant", "Mean", "NoZohEquivalent", "Structure", "compare",
           "describe", "known_plant", "meaning_of", "reference_of", "suggest", "to_continuous"]
