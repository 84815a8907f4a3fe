"""TSC: Transition State Clustering (Krishnan et al.), arrays in, arrays out."""

from tsc.dpgmm import DPGMM
from tsc.estimator import TransitionStateClustering
from tsc.types import Segment, Segmentation, TransitionCluster, TransitionState

__all__ = [
    "DPGMM",
    "Segment",
    "Segmentation",
    "TransitionCluster",
    "TransitionState",
    "TransitionStateClustering",
]
