"""Regime-level helpers of TSC: n(t) windows, run-length smoothing, pruned-regime absorption,
and the merge of regime components that share one linear dynamics."""

from __future__ import annotations

import numpy as np

from tsc.labels import fill_forward, runs


def window_vectors(x: np.ndarray, window: int) -> np.ndarray:
    """The paper's n(t) = [x(t+w); ...; x(t+1); x(t)] for t = 0 .. T-w-1, shape (T-w, d(w+1)).

    With ``window=1`` this is exactly ``[x(t+1); x(t)]`` (Algorithm 1, line 2).
    """
    return stacked_window_vectors([x], window)


def stacked_window_vectors(xs: list[np.ndarray], window: int) -> np.ndarray:
    """:func:`window_vectors` of every demo, stacked, written straight into one array (no
    per-demo copies alive beside the result: at fleet scale this is the fit's largest array)."""
    lengths = [x.shape[0] - window for x in xs]
    for x, t in zip(xs, lengths, strict=True):
        if t < 1:
            raise ValueError(
                f"a demo of {x.shape[0]} frames is shorter than window + 1 = {window + 1}"
            )
    d = xs[0].shape[1]
    out = np.empty((sum(lengths), d * (window + 1)), dtype=np.float64)
    row = 0
    for x, t in zip(xs, lengths, strict=True):
        for j, k in enumerate(range(window, -1, -1)):
            out[row : row + t, j * d : (j + 1) * d] = x[k : k + t]
        row += t
    return out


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
    return fill_forward(labels, ~is_pruned)


class _Conditional:
    """The conditional x(t + w) | the rest of n(t) of one Gaussian over n(t)."""

    def __init__(self, mean: np.ndarray, cov: np.ndarray, n_next: int) -> None:
        s11, s12, s22 = cov[:n_next, :n_next], cov[:n_next, n_next:], cov[n_next:, n_next:]
        self.gain = np.linalg.solve(s22, s12.T).T
        cond = s11 - self.gain @ s12.T
        floor = max(1e-9 * float(np.trace(s11)) / n_next, 1e-12)  # never singular
        cond = 0.5 * (cond + cond.T) + floor * np.eye(n_next)
        self.chol = np.linalg.cholesky(cond)
        self.log_det_half = float(np.log(np.diag(self.chol)).sum())
        self.mean, self.n_next = mean, n_next

    def log_likelihood(self, rows: np.ndarray) -> np.ndarray:
        """Per row, up to the constant shared by every component."""
        k = self.n_next
        pred = self.mean[:k] + (rows[:, k:] - self.mean[k:]) @ self.gain.T
        u = np.linalg.solve(self.chol, (rows[:, :k] - pred).T)
        return -0.5 * (u**2).sum(axis=0) - self.log_det_half


def merge_same_dynamics(
    rows: list[np.ndarray],
    labels: list[np.ndarray],
    means: np.ndarray,
    covariances: np.ndarray,
    n_next: int,
    tol: float,
    context: int,
) -> dict[int, int]:
    """Which regime components are one linear dynamical regime: ``{label: representative}``.

    The paper models a regime as one linear system x(t+1) = A x(t) + W (section 3). A Gaussian
    component over n(t) = [x(t+1); x(t)] is such a system (its conditional of x(t+1) given
    x(t)) *and* a model of where the states lie, so a stable regime, whose states pile up near
    its fixed point, can be covered by a "moving" and a "settling" component that appear in
    every demo, which rho-pruning cannot remove. Here two components that follow each other
    are one regime when, at their boundaries, each one's conditional predicts the other's
    frames about as well as the other's own: over the ``context`` frames on each side of every
    boundary between them, the mean log-likelihood lost by the swap (nats per frame; median
    over boundaries, the worse side) is at most ``tol``. A true switch of dynamics loses
    several nats per frame there even under heavy noise; a split of one regime a fraction
    of a nat. Passing pairs are merged transitively.

    ``rows`` are each demo's n(t) rows in the space of ``means``/``covariances`` (per
    component), whose first ``n_next`` columns are the predicted x(t + w); ``labels`` the
    per-row component labels.
    """
    if context < 1:
        raise ValueError(f"context must be >= 1, got {context}")
    lost: dict[tuple[int, int], list[tuple[float, float]]] = {}
    conditionals: dict[int, _Conditional] = {}

    def conditional(c: int) -> _Conditional:
        if c not in conditionals:
            conditionals[c] = _Conditional(means[c], covariances[c], n_next)
        return conditionals[c]

    for z, lab in zip(rows, labels, strict=True):
        vals, starts, lens = runs(lab)
        for i in range(1, vals.size):
            a, b, f = int(vals[i - 1]), int(vals[i]), int(starts[i])
            before = z[max(f - context, int(starts[i - 1])) : f]
            after = z[f : min(f + context, f + int(lens[i]))]
            ll = {
                (c, side): conditional(c).log_likelihood(x).mean()
                for c in (a, b)
                for side, x in (("before", before), ("after", after))
            }
            loss_a = ll[a, "before"] - ll[b, "before"]  # a's frames under b's dynamics
            loss_b = ll[b, "after"] - ll[a, "after"]
            key = (min(a, b), max(a, b))
            lost.setdefault(key, []).append((loss_a, loss_b) if a < b else (loss_b, loss_a))
    rep = {int(v): int(v) for lab in labels for v in np.unique(lab).tolist()}

    def find(c: int) -> int:
        while rep[c] != c:
            c = rep[c]
        return c

    score = {k: float(np.median(np.asarray(v), axis=0).max()) for k, v in lost.items()}
    for (a, b), s in sorted(score.items(), key=lambda kv: kv[1]):
        if s <= tol:
            ra, rb = find(a), find(b)
            if ra != rb:
                rep[max(ra, rb)] = min(ra, rb)
    return {c: find(c) for c in rep}
