"""Regime-level helpers of TSC: n(t) windows, run-length smoothing, pruned-regime absorption."""

from __future__ import annotations

import numpy as np


def window_vectors(x: np.ndarray, window: int) -> np.ndarray:
    """The paper's n(t) = [x(t+w); ...; x(t+1); x(t)] for t = 0 .. T-w-1, shape (T-w, d(w+1)).

    With ``window=1`` this is exactly ``[x(t+1); x(t)]`` (Algorithm 1, line 2).
    """
    t = x.shape[0] - window
    if t < 1:
        raise ValueError(f"a demo of {x.shape[0]} frames is shorter than window + 1 = {window + 1}")
    return np.hstack([x[k : k + t] for k in range(window, -1, -1)])


def runs(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run-length encoding: (values, starts, lengths)."""
    labels = np.asarray(labels)
    if labels.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return labels[:0], empty, empty
    starts = np.r_[0, np.flatnonzero(labels[1:] != labels[:-1]) + 1]
    lengths = np.diff(np.r_[starts, labels.size])
    return labels[starts], starts, lengths


def smooth_labels(labels: np.ndarray, min_run: int) -> np.ndarray:
    """Remove one-frame (and any < ``min_run``) blips from a regime label sequence.

    Runs shorter than ``min_run`` are absorbed by the preceding long run (or, before the
    first long run, by the following one), so a short flicker A A B A A becomes A A A A A and a
    chattering boundary A B A B B B B moves to the start of the first long B run. When no run
    reaches ``min_run`` the whole sequence takes its most frequent label.
    """
    labels = np.asarray(labels)
    if min_run <= 1 or labels.size == 0:
        return labels.copy()
    vals, _, lens = runs(labels)
    out_vals: list[int] = []
    out_lens: list[int] = []
    pending = 0
    for v, n in zip(vals.tolist(), lens.tolist(), strict=True):
        if n < min_run:
            if out_vals:
                out_lens[-1] += n
            else:
                pending += n
            continue
        if out_vals and out_vals[-1] == v:
            out_lens[-1] += n
        else:
            out_vals.append(v)
            out_lens.append(n + pending)
            pending = 0
    if not out_vals:
        uniq, counts = np.unique(labels, return_counts=True)
        return np.full_like(labels, uniq[np.argmax(counts)])
    return np.repeat(np.asarray(out_vals, dtype=labels.dtype), out_lens)


def absorb_pruned(labels: np.ndarray, pruned: np.ndarray) -> np.ndarray:
    """Effective labels once pruned regimes are removed (Algorithm 1, line 5).

    Frames of a pruned regime take the label of the preceding non-pruned run (or of the next
    one at the start of a demo). So A X A has no effective transition, and A X B has one,
    where X ends. A demo made only of pruned regimes gets the constant label -1.
    """
    labels = np.asarray(labels)
    is_pruned = np.isin(labels, pruned)
    if not is_pruned.any():
        return labels.copy()
    if is_pruned.all():
        return np.full_like(labels, -1)
    idx = np.where(~is_pruned, np.arange(labels.size), -1)
    np.maximum.accumulate(idx, out=idx)  # index of the last non-pruned frame so far
    first = int(np.flatnonzero(~is_pruned)[0])
    idx[idx < 0] = first
    return labels[idx]

