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

    ``frame`` is the first row of the new segment. Times are seconds when ``times`` were
    given to ``fit``/``segment``, else frame indices:

    * ``time``: the recorded time of ``frame`` (``times[demo][frame]``), as on the recording's
      clock;
    * ``shifted_time``: the same *after* loop compaction shifted later events back by the
      removed length (paper section 4.4); this is the time the algorithm clusters and that
      ``TransitionCluster.time_lo``/``time_hi`` are made of. Equal to ``time`` in a demo
      without compacted loops (and before the first one). ``None`` at construction means
      "no shift": it is set to ``time``.

    ``cluster`` is ``None`` unless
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
    shifted_time: float | None = None

    def __post_init__(self) -> None:
        if self.shifted_time is None:
            self.shifted_time = self.time


@dataclass
class TransitionCluster:
    """A transition state cluster: an ellipsoid in state space and a time interval.

    ``time_lo``, ``time_hi``: mean -+ ``time_sd_factor`` sd of the member transitions'
    ``shifted_time`` (loop-compaction-shifted, the algorithm's time axis, sections 4.4/4.6;
    ``segment`` tests new transitions against it). ``time_lo_recorded``, ``time_hi_recorded``:
    the same rule on the members' recorded ``time``, i.e. on the recordings' clock (seconds
    from each procedure's start when those were the ``times``), which is what a reader
    comparing the window with transition times should use. The two pairs are equal when no
    member comes after a compacted loop. ``None`` when constructed without them (then set to
    ``time_lo``/``time_hi``). ``fraction_lo``, ``fraction_hi``: the same rule on the members'
    time on the fraction axis (``repeat_clock``, ``tsc.clock``: the fraction of their demo's
    shifted duration, or of the reference demo it is aligned onto), the axis on which
    operators of different speeds make a transition at the same place; ``segment`` tests a new
    transition's time there. ``None`` in models fitted before they existed (``segment`` then
    tests the seconds). ``region``: with ``repeat_split="order"``, the time sub-cluster of
    which this is one slot (the slots of one region share it; ``segment`` assigns a new demo's
    transitions among them by their order); ``None`` otherwise.
    """

    cluster_id: int
    state_mean: np.ndarray
    state_cov: np.ndarray = field(repr=False)
    time_lo: float
    time_hi: float
    n_transitions: int
    n_demos: int
    pruned: bool
    time_lo_recorded: float | None = None
    time_hi_recorded: float | None = None
    fraction_lo: float | None = None
    fraction_hi: float | None = None
    region: int | None = None

    def __post_init__(self) -> None:
        if self.time_lo_recorded is None:
            self.time_lo_recorded = self.time_lo
        if self.time_hi_recorded is None:
            self.time_hi_recorded = self.time_hi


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
