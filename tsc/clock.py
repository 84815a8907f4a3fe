"""Where in its demo a transition falls: the fraction axis on which step 7 splits repeated
visits, the slots are ordered and ``segment`` tests a cluster's time window.

``repeat_clock="duration"``: a time as the fraction of its demo's duration on the
compaction-shifted clock, so a demo twice as slow makes the same transition at the same
fraction. ``repeat_clock="aligned"`` (beyond the paper; the pipeline's): that fraction carried
onto one reference demo by dynamic time warping of the two demos' features, so an operator
who is slow in one phase and quick in the next still makes a transition at the reference's
moment of it (README, "Choices worth knowing"). The reference is the fit's medoid demo (the
one of least summed DTW distance to the others: the most typical, and one that another
night's added procedure rarely changes), resampled to :data:`CLOCK_POINTS` frames and stored
with the model (``segment`` aligns a new demo onto it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tsc.dtw import dtw_distance, dtw_path, resample_index
from tsc.parallel import ordered_map
from tsc.types import TransitionState

#: Frames each demo is resampled to for the alignment: the DTW costs CLOCK_POINTS^2 per demo.
#: On JIGSAWS 200, 400 and 800 gave TSC-Surgeme within 0.6 points of each other.
CLOCK_POINTS = 400
#: Demos the medoid is sought among at most (n (n - 1) / 2 DTW distances): all of them up to
#: this many, else this many evenly spaced in the order of their lengths.
REFERENCE_CANDIDATES = 32


@dataclass(frozen=True)
class DemoClock:
    """One demo's clock: ``start`` and ``length`` of its span on the shifted clock, and its
    ``warp`` onto the reference (the reference's fraction at each of ``warp.size`` evenly
    spaced fractions of this demo), or None for the fraction of the duration itself."""

    start: float
    length: float
    warp: np.ndarray | None = None

    def fraction(self, shifted_time: float | np.ndarray) -> np.ndarray:
        """The fraction axis at ``shifted_time`` (seconds on the shifted clock)."""
        linear = (np.asarray(shifted_time, dtype=np.float64) - self.start) / self.length
        if self.warp is None:
            return linear
        return np.interp(linear, np.linspace(0.0, 1.0, self.warp.size), self.warp)

    def unit(self, period: float) -> float:
        """One frame period (seconds) on the fraction axis, to the first order."""
        return float(period) / self.length


def shifted_spans(states: Sequence[TransitionState],
                  taus: Sequence[np.ndarray]) -> list[tuple[float, float]]:
    """(start, duration) of every demo on the compaction-shifted clock: the recorded
    duration minus the time its compacted loops removed."""
    removed = [0.0] * len(taus)
    for st in states:
        removed[st.demo] = max(removed[st.demo], st.time - st.shifted_time)
    return [
        (float(t[0]), max(float(t[-1] - t[0]) - r, 1e-12))
        for t, r in zip(taus, removed, strict=True)
    ]


def demo_clocks(states: Sequence[TransitionState], taus: Sequence[np.ndarray],
                warps: Sequence[np.ndarray | None]) -> list[DemoClock]:
    """Every demo's clock, from its transitions (the time compaction removed), its time stamps
    and its warp (:func:`warp_onto`, or None)."""
    return [DemoClock(start, length, warp)
            for (start, length), warp in zip(shifted_spans(states, taus), warps, strict=True)]


def fractions(shifted_time: np.ndarray, demo: np.ndarray,
              clocks: Sequence[DemoClock]) -> np.ndarray:
    """Each of ``shifted_time`` on the fraction axis of its ``demo``'s clock: one sort into
    demos, not a scan of every time per demo (a fleet's fit has ~10^5 of each)."""
    shifted_time = np.asarray(shifted_time, dtype=np.float64)
    demo = np.asarray(demo)
    out = np.empty_like(shifted_time)
    order = np.argsort(demo, kind="stable")
    cuts = np.flatnonzero(np.diff(demo[order]) != 0) + 1
    for mine in np.split(order, cuts):
        if mine.size:
            out[mine] = clocks[int(demo[mine[0]])].fraction(shifted_time[mine])
    return out


def profile(x: np.ndarray) -> np.ndarray:
    """``x (T, d)`` as the alignment compares it: :data:`CLOCK_POINTS` evenly spaced frames,
    each column standardised over them (a constant column stays 0), so neither a set-up's
    offset nor its scale decides the warp."""
    z = np.asarray(x, dtype=np.float64)[resample_index(x.shape[0], CLOCK_POINTS)]
    sd = z.std(axis=0)
    return (z - z.mean(axis=0)) / np.where(sd > 1e-12, sd, 1.0)


def reference_demo(xs: Sequence[np.ndarray]) -> int:
    """The index of the demo every demo is warped onto: the candidates' medoid, the one of
    least summed DTW distance (:func:`tsc.dtw.dtw_distance`) between :func:`profile` s to the
    other candidates (the first such on a tie). Candidates: every demo, or
    :data:`REFERENCE_CANDIDATES` of them evenly spaced in the order of length (shortest to
    longest, ties in the given order). The reference is its :func:`profile`."""
    order = np.argsort([x.shape[0] for x in xs], kind="stable")
    k = min(len(xs), REFERENCE_CANDIDATES)
    picked = order[np.linspace(0, len(xs) - 1, k).round().astype(int)]
    candidates = [profile(xs[i]) for i in picked]
    pairs = [(i, j) for i in range(k) for j in range(i + 1, k)]

    def between(pair: tuple[int, int]) -> float:
        return dtw_distance(candidates[pair[0]], candidates[pair[1]])

    distance = np.zeros((k, k))
    for (i, j), d in zip(pairs, ordered_map(between, pairs), strict=True):
        distance[i, j] = distance[j, i] = d
    return int(picked[int(np.argmin(distance.sum(axis=1)))])


def warp_onto(x: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``x``'s warp onto ``reference`` (the :func:`profile` of the :func:`reference_demo`):
    for each frame of ``x``'s profile, the mean of the reference frames DTW aligns it to, as
    a fraction of the reference (non-decreasing, from 0 to 1)."""
    a = profile(x)
    path = dtw_path(a, reference)
    n = a.shape[0]
    mean_frame = (np.bincount(path[:, 0], weights=path[:, 1], minlength=n)
                  / np.bincount(path[:, 0], minlength=n))
    return mean_frame / max(reference.shape[0] - 1, 1)
