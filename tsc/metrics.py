"""Segmentation metrics: the paper's (section 5.1, 5.6) and the usual action-segmentation ones.

Label inputs (``true``, ``pred``) are either one per-frame int array or a list of them (one per
demonstration); lists are pooled frame by frame where a metric is defined on observations
(segment precision/recall, NMI) and scored demo by demo where it is defined on sequences
(edit score, segmental F1, boundaries). All scores are fractions in ``[0, 1]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from sklearn.metrics import normalized_mutual_info_score

from tsc.labels import label_changes, runs

LabelsLike = np.ndarray | Sequence[np.ndarray] | Sequence[int]


@dataclass(frozen=True)
class PRF:
    """Precision, recall and F1 (their harmonic mean; 0 when both are 0)."""

    precision: float
    recall: float
    f1: float


def _f1(p: float, r: float) -> float:
    return 0.0 if p + r == 0 else 2.0 * p * r / (p + r)


def _as_list(x: LabelsLike, what: str) -> list[np.ndarray]:
    """A list of 1-D arrays, one per demo (a single 1-D array is one demo)."""
    if isinstance(x, np.ndarray):
        if x.ndim != 1:
            raise ValueError(f"{what} must be a 1-D per-frame array or a list of them, "
                             f"got shape {x.shape}")
        return [x]
    seq = list(x)
    if seq and all(np.ndim(v) == 0 for v in seq):
        return [np.asarray(seq)]
    out = [np.asarray(v) for v in seq]
    for i, v in enumerate(out):
        if v.ndim != 1:
            raise ValueError(f"{what}[{i}] must be 1-D, got shape {v.shape}")
    return out


def _paired(true: LabelsLike, pred: LabelsLike) -> tuple[list[np.ndarray], list[np.ndarray]]:
    t, p = _as_list(true, "true"), _as_list(pred, "pred")
    if len(t) != len(p):
        raise ValueError(f"true has {len(t)} demos but pred has {len(p)}")
    for i, (a, b) in enumerate(zip(t, p, strict=True)):
        if a.shape != b.shape:
            raise ValueError(f"demo {i}: true has {a.shape[0]} frames but pred has {b.shape[0]}")
    return t, p


def _contingency(true: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """counts[i, j] = frames with predicted label i and true label j."""
    _, ti = np.unique(true, return_inverse=True)
    _, pi = np.unique(pred, return_inverse=True)
    c = np.zeros((pi.max() + 1, ti.max() + 1), dtype=np.int64)
    np.add.at(c, (pi, ti), 1)
    return c


def segment_scores(true: LabelsLike, pred: LabelsLike) -> PRF:
    """The paper's segment precision, recall and F1 (section 5.1), over pooled frames.

    A predicted segment is the set of frames (in all demos) carrying one predicted label; a
    true regime is the set carrying one true label. With ``n_ij`` frames of predicted label
    ``i`` and true label ``j``:

    * precision = mean over predicted labels ``i`` of ``max_j n_ij / sum_j n_ij`` (the fraction
      of the segment's observations from its majority regime);
    * recall = mean over true labels ``j`` of ``max_i n_ij / sum_i n_ij`` (the fraction of the
      regime's observations segmented together, in the predicted label holding most of it);
    * F1 = harmonic mean.

    Unweighted means, so a tiny spurious segment counts as much as a big one. One predicted
    segment for two equal regimes gives precision 0.5, recall 1, F1 2/3.
    """
    t, p = _paired(true, pred)
    tt, pp = np.concatenate(t), np.concatenate(p)
    if tt.size == 0:
        raise ValueError("no frames to score")
    c = _contingency(tt, pp)
    precision = float(np.mean(c.max(axis=1) / c.sum(axis=1)))
    recall = float(np.mean(c.max(axis=0) / c.sum(axis=0)))
    return PRF(precision, recall, _f1(precision, recall))


def nmi(true: LabelsLike, pred: LabelsLike) -> float:
    """Normalised mutual information of pooled frames (``average_method='geometric'``)."""
    t, p = _paired(true, pred)
    return float(normalized_mutual_info_score(np.concatenate(t), np.concatenate(p),
                                              average_method="geometric"))


def matched_boundaries(true_b: np.ndarray, pred_b: np.ndarray, tolerance: float) -> np.ndarray:
    """Which of ``true_b`` the optimal one-to-one matching pairs with one of ``pred_b``
    (``|t - p| <= tolerance``; the most pairs, then the least total distance): a boolean mask
    over ``true_b``, whose sum is :func:`boundary_matches`' count of matches."""
    true_b = np.asarray(true_b, dtype=float)
    pred_b = np.asarray(pred_b, dtype=float)
    found = np.zeros(true_b.size, dtype=bool)
    if true_b.size == 0 or pred_b.size == 0:
        return found
    d = np.abs(true_b[:, None] - pred_b[None, :])
    ok = d <= tolerance
    if not ok.any():
        return found
    # An infeasible pair costs more than all feasible pairs together, so minimising the
    # total cost first maximises the number of feasible pairs, then minimises distance.
    big = float(d[ok].sum()) + 1.0 + tolerance * min(d.shape)
    cost = np.where(ok, d, big)
    rows, cols = linear_sum_assignment(cost)
    found[rows[ok[rows, cols]]] = True
    return found


def boundary_matches(true_boundaries: LabelsLike, pred_boundaries: LabelsLike,
                     tolerance: float) -> np.ndarray:
    """Per demo, ``[matches, true boundaries, predicted boundaries]`` (int64, shape
    ``(n_demos, 3)``): what :func:`boundary_scores` sums, kept per demo so that the demos can
    be resampled (:mod:`tsc.intervals`). Matching as in :func:`boundary_scores`."""
    if tolerance < 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    t = [np.asarray(v, dtype=float) for v in _as_list(true_boundaries, "true_boundaries")]
    p = [np.asarray(v, dtype=float) for v in _as_list(pred_boundaries, "pred_boundaries")]
    if len(t) != len(p):
        raise ValueError(f"true_boundaries has {len(t)} demos but pred_boundaries has {len(p)}")
    return np.array([[int(matched_boundaries(a, b, tolerance).sum()), a.size, b.size]
                     for a, b in zip(t, p, strict=True)], dtype=np.int64).reshape(len(t), 3)


def f1_from_counts(counts: np.ndarray) -> np.ndarray:
    """Boundary F1 from summed ``[matches, true, predicted]`` (last axis), as
    :func:`boundary_scores` defines it: ``2 m / (true + predicted)``, the harmonic mean of
    precision and recall; 0 when only one side is empty; 1 when both are."""
    c = np.asarray(counts, dtype=float)
    total = c[..., 1] + c[..., 2]
    return np.where(total == 0, 1.0, 2.0 * c[..., 0] / np.where(total == 0, 1.0, total))


def boundary_scores(true_boundaries: LabelsLike, pred_boundaries: LabelsLike,
                    tolerance: float) -> PRF:
    """Boundary precision/recall/F1 with a tolerance and optimal one-to-one matching.

    Inputs are boundary positions (frames or seconds, ``tolerance`` in the same unit), one
    array per demo. In each demo, true and predicted boundaries are paired one-to-one, a pair
    only if ``|t - p| <= tolerance``, by an optimal assignment
    (``scipy.optimize.linear_sum_assignment``: the most pairs, then the least total distance).
    Matches are summed over demos (micro average): precision = matches / predicted, recall =
    matches / true. With no predictions precision is undefined (NaN, never a perfect 1: a
    model that predicted nothing is not precise) and F1 is 0; with no true boundaries recall
    is NaN and F1 0; both empty: NaN, NaN and F1 1 (nothing claimed, nothing there).
    """
    return scores_from_counts(boundary_matches(true_boundaries, pred_boundaries, tolerance))


def scores_from_counts(counts: np.ndarray) -> PRF:
    """:func:`boundary_scores` from per-demo :func:`boundary_matches` counts."""
    total = np.asarray(counts, dtype=np.int64).reshape(-1, 3).sum(axis=0)
    matches, n_true, n_pred = (int(v) for v in total)
    precision = math.nan if n_pred == 0 else matches / n_pred
    recall = math.nan if n_true == 0 else matches / n_true
    return PRF(float(precision), float(recall), float(f1_from_counts(total)))


#: Frames where the label changes (the first frame of each new segment).
boundaries_from_labels = label_changes


def labels_from_boundaries(boundaries: np.ndarray, n_frames: int) -> np.ndarray:
    """Per-frame segment index (0, 1, ...) from sorted boundary frames in ``(0, n_frames)``."""
    b = np.asarray(boundaries, dtype=np.int64)
    if b.size and (np.any(np.diff(b) <= 0) or b[0] <= 0 or b[-1] >= n_frames):
        raise ValueError(f"boundaries must be strictly increasing inside (0, {n_frames}), "
                         f"got {b.tolist()}")
    out = np.zeros(n_frames, dtype=np.int64)
    out[b] = 1
    return np.cumsum(out)


def _segments(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(label, start, end) of each run of equal labels, end exclusive."""
    values, starts, lengths = runs(labels)
    return values, starts, starts + lengths


def _levenshtein(a: Sequence, b: Sequence) -> int:
    prev = list(range(len(b) + 1))
    for i, x in enumerate(a, 1):
        cur = [i]
        for j, y in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (x != y)))
        prev = cur
    return prev[-1]


def edit_score(true: LabelsLike, pred: LabelsLike) -> float:
    """Segmental edit score (Lea et al. 2016), averaged over demos, in ``[0, 1]``.

    Per demo: ``1 - levenshtein(S_pred, S_true) / max(|S_pred|, |S_true|)`` where ``S`` is the
    sequence of segment labels (consecutive duplicates collapsed). Lea et al. and MS-TCN report
    it times 100. Labels must share a vocabulary: map unsupervised labels first
    (:func:`match_labels`).
    """
    t, p = _paired(true, pred)
    scores = []
    for a, b in zip(t, p, strict=True):
        sa, sb = _segments(a)[0].tolist(), _segments(b)[0].tolist()
        n = max(len(sa), len(sb))
        scores.append(1.0 if n == 0 else 1.0 - _levenshtein(sb, sa) / n)
    return float(np.mean(scores))


def segmental_f1(true: LabelsLike, pred: LabelsLike, overlap: float) -> float:
    """Segmental F1@overlap (Lea et al. 2017; the MS-TCN ``f_score``), pooled over demos.

    Each predicted segment is a true positive if its IoU with the best-overlapping true segment
    of the same label is ``>= overlap`` and that true segment is not already matched; else a
    false positive. Unmatched true segments are false negatives. TP/FP/FN are summed over demos,
    then F1 = 2PR / (P + R). ``overlap`` is a fraction (0.1, 0.25, 0.5 for F1@{10,25,50}).
    """
    if not 0.0 <= overlap <= 1.0:
        raise ValueError(f"overlap must be in [0, 1], got {overlap}")
    t, p = _paired(true, pred)
    tp = fp = fn = 0
    for a, b in zip(t, p, strict=True):
        tl, ts, te = _segments(a)
        pl, ps, pe = _segments(b)
        hit = np.zeros(tl.size, dtype=bool)
        for lab, s, e in zip(pl, ps, pe, strict=True):
            inter = np.clip(np.minimum(te, e) - np.maximum(ts, s), 0, None)
            union = np.maximum(te, e) - np.minimum(ts, s)
            iou = np.where(tl == lab, inter / union, 0.0)
            j = int(np.argmax(iou)) if iou.size else -1
            if j >= 0 and iou[j] >= overlap and not hit[j]:
                tp += 1
                hit[j] = True
            else:
                fp += 1
        fn += int((~hit).sum())
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    return _f1(precision, recall)


def segmental_f1_scores(true: LabelsLike, pred: LabelsLike,
                        overlaps: Sequence[float] = (0.10, 0.25, 0.50)) -> dict[str, float]:
    """``{"F1@10": ..., "F1@25": ..., "F1@50": ...}``."""
    return {f"F1@{round(o * 100)}": segmental_f1(true, pred, o) for o in overlaps}


def match_labels(true: LabelsLike, pred: LabelsLike) -> list[np.ndarray]:
    """Rename predicted labels to true ones by the best one-to-one matching (Hungarian on the
    pooled frame counts). Predicted labels left without a partner keep distinct new labels
    (above every true label), so they can never count as correct."""
    t, p = _paired(true, pred)
    tt, pp = np.concatenate(t), np.concatenate(p)
    tu, pu = np.unique(tt), np.unique(pp)
    c = _contingency(tt, pp)
    rows, cols = linear_sum_assignment(-c)
    mapping = {pu[r]: tu[c_] for r, c_ in zip(rows, cols, strict=True)}
    spare = (int(tu.max()) + 1) if np.issubdtype(tu.dtype, np.integer) else None
    for lab in pu:
        if lab not in mapping:
            if spare is None:
                mapping[lab] = f"unmatched_{lab}"
            else:
                mapping[lab] = spare
                spare += 1
    return [np.array([mapping[v] for v in b]) if b.size else b.copy() for b in p]


def switch_times(labels: np.ndarray, times: np.ndarray | None = None) -> np.ndarray:
    """Times (or frames) where a per-frame label sequence (e.g. gestures) switches."""
    b = boundaries_from_labels(np.asarray(labels))
    if times is None:
        return b.astype(float)
    return np.asarray(times, dtype=float)[b]


@dataclass(frozen=True)
class SurgemeAgreement:
    """The paper's Table 1 fractions (section 5.6)."""

    tsc_surgeme: float  # fraction of TSC clusters holding exactly one surgeme switch
    surgeme_tsc: float  # fraction of surgeme switches inside exactly one TSC cluster


def surgeme_agreement(
    cluster_windows: Mapping[int, tuple[float, float]],
    gesture_switches: Sequence[np.ndarray],
    demo_clusters: Sequence[Sequence[int]] | None = None,
) -> SurgemeAgreement:
    """TSC-Surgeme and Surgeme-TSC (paper section 5.6), averaged over demonstrations.

    Inputs:

    * ``cluster_windows``: TSC cluster id -> ``(time_lo, time_hi)`` (the cluster's time
      interval, closed, seconds from the procedure start);
    * ``gesture_switches``: per demo, the times where the annotated gesture (surgeme) changes
      (see :func:`switch_times`; collapse repeated gestures first to mimic the paper's
      surgeme compaction);
    * ``demo_clusters``: per demo, the cluster ids of its kept TSC transitions; only those
      clusters count for that demo. ``None``: every cluster counts in every demo.

    Per demo, TSC-Surgeme = fraction of the demo's clusters whose window holds exactly one of
    its gesture switches; Surgeme-TSC = fraction of its gesture switches inside exactly one of
    its clusters' windows. Each is the mean over the demos where it is defined (a demo with no
    clusters, resp. no switches, is left out); 0 when defined nowhere.
    """
    if demo_clusters is not None and len(demo_clusters) != len(gesture_switches):
        raise ValueError(f"demo_clusters has {len(demo_clusters)} demos but gesture_switches "
                         f"has {len(gesture_switches)}")
    for cid, (lo, hi) in cluster_windows.items():
        if hi < lo:
            raise ValueError(f"cluster {cid}: time_hi {hi} is before time_lo {lo}")
    ts_scores: list[float] = []
    st_scores: list[float] = []
    for i, sw in enumerate(gesture_switches):
        sw = np.asarray(sw, dtype=float)
        ids = sorted(set(cluster_windows) if demo_clusters is None else set(demo_clusters[i]))
        unknown = [c for c in ids if c not in cluster_windows]
        if unknown:
            raise ValueError(f"demo {i}: cluster ids {unknown} have no time window")
        if not ids:
            if sw.size:
                st_scores.append(0.0)
            continue
        lo = np.array([cluster_windows[c][0] for c in ids])
        hi = np.array([cluster_windows[c][1] for c in ids])
        inside = (sw[None, :] >= lo[:, None]) & (sw[None, :] <= hi[:, None])  # (clusters, sw)
        ts_scores.append(float(np.mean(inside.sum(axis=1) == 1)))
        if sw.size:
            st_scores.append(float(np.mean(inside.sum(axis=0) == 1)))
    return SurgemeAgreement(float(np.mean(ts_scores)) if ts_scores else 0.0,
                            float(np.mean(st_scores)) if st_scores else 0.0)


def changepoint_nmi(true_boundaries: Sequence[np.ndarray], pred_boundaries: Sequence[np.ndarray],
                    n_frames: Sequence[int]) -> float:
    """The change-point NMI of TSC-DL (Murali et al., ICRA 2016), averaged over demos.

    Per demo, every frame is labelled by the index of the segment holding it (segment ``i``
    runs from boundary ``i`` to boundary ``i + 1``; :func:`labels_from_boundaries`), once from
    the true boundaries and once from the predicted ones, and the two labellings are compared
    by NMI (``average_method='geometric'``, scikit-learn's default when TSC-DL was written).
    Unlike :func:`nmi`, which pools frames over demos and compares *what* the segments are
    (shared labels), this only asks *where* the boundaries are: segment 3 of one demo has
    nothing to do with segment 3 of another. The score is the mean over demos; a demo where
    only one side has a boundary scores 0, one with none on either side 1.

    Inputs: per demo, sorted boundary frames in ``(0, n_frames)`` (frame ``t`` starts a new
    segment) and the demo's number of frames.
    """
    t = [np.asarray(v, dtype=np.int64) for v in true_boundaries]
    p = [np.asarray(v, dtype=np.int64) for v in pred_boundaries]
    n = [int(v) for v in n_frames]
    if not (len(t) == len(p) == len(n)):
        raise ValueError(f"true_boundaries, pred_boundaries and n_frames have {len(t)}, "
                         f"{len(p)} and {len(n)} demos")
    if not t:
        raise ValueError("no demos to score")
    scores = [normalized_mutual_info_score(labels_from_boundaries(a, k),
                                           labels_from_boundaries(b, k),
                                           average_method="geometric")
              for a, b, k in zip(t, p, n, strict=True)]
    return float(np.mean(scores))
