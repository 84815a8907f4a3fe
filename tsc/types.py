"""Fitted structures of Transition State Clustering (DESIGN.md "tsc fitted structures")."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Status values of a candidate transition state.
KEPT = "kept"
PRUNED = "pruned"
COMPACTED = "compacted"
STATUSES = (KEPT, PRUNED, COMPACTED)


@dataclass
class TransitionState:
    """One candidate transition: the regime label changes at ``frame`` of demo ``demo``.

    ``frame`` is the first row of the new segment; ``time`` is seconds when ``times`` were
    given to ``fit``/``segment``, else the frame index, in both cases *after* loop compaction
    shifted later events back by the removed length. ``cluster`` is ``None`` unless
    ``status == "kept"``. ``state`` is the state vector ``x(frame)`` (the paper's
    ``x(t+1)`` of the last pre-transition window).
    """

    demo: int
    frame: int
    time: float
    regime_from: int
    regime_to: int
    status: str
    cluster: int | None
    state: np.ndarray = field(repr=False)


@dataclass
class TransitionCluster:
    """A transition state cluster: an ellipsoid in state space and a time interval."""

    cluster_id: int
    state_mean: np.ndarray
    state_cov: np.ndarray = field(repr=False)
    time_lo: float
    time_hi: float
    n_transitions: int
    n_demos: int
    pruned: bool


@dataclass(frozen=True)
class Segment:
    """Half-open frame range ``[start, end)``; clusters of the transitions bounding it."""

    start: int
    end: int
    start_cluster: int | None
    end_cluster: int | None


@dataclass
class Segmentation:
    """Result of ``TransitionStateClustering.segment`` on one new demonstration."""

    transition_states: list[TransitionState]
    transitions: np.ndarray
    segments: list[Segment]
