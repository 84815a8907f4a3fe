"""Per-frame label sequences: where they change, their runs, and filling the frames a mask
leaves out; the indices of concatenated ranges (runs' frames, segments' rows). One home for
what the metrics, the baselines, the regimes and the reports all need.
"""

from __future__ import annotations

import numpy as np


def label_changes(labels: np.ndarray) -> np.ndarray:
    """Frames where the label changes (the first frame of each new segment), int64."""
    labels = np.asarray(labels)
    return (np.flatnonzero(labels[1:] != labels[:-1]) + 1).astype(np.int64)


def runs(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run-length encoding: (values, starts, lengths)."""
    labels = np.asarray(labels)
    if labels.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return labels[:0], empty, empty
    starts = np.r_[0, label_changes(labels)]
    lengths = np.diff(np.r_[starts, labels.size])
    return labels[starts], starts, lengths


def fill_forward(values: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``values`` where ``keep``, elsewhere the value of the last kept frame before (before
    the first kept frame, the first kept value). ``keep`` must hold at least one True."""
    keep = np.asarray(keep, dtype=bool)
    idx = np.where(keep, np.arange(keep.size), -1)
    np.maximum.accumulate(idx, out=idx)  # index of the last kept frame so far
    idx[idx < 0] = int(np.flatnonzero(keep)[0])
    return np.asarray(values)[idx]


def filled_gestures(gestures: np.ndarray) -> np.ndarray | None:
    """Annotated gesture per frame, unlabelled frames (None or "") given the preceding label
    (leading ones the first label), so that gaps in the annotation are not counted as
    switches. None when the procedure has no label at all."""
    g = np.array(["" if v is None else str(v) for v in gestures], dtype=object)
    labelled = g != ""
    if not labelled.any():
        return None
    return fill_forward(g, labelled)


def concatenated_ranges(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The integers of every half-open range [lo_i, hi_i), concatenated, and each one's i."""
    n = hi - lo
    owner = np.repeat(np.arange(n.size), n)
    first = np.cumsum(n) - n
    return np.repeat(lo, n) + np.arange(int(n.sum())) - np.repeat(first, n), owner
