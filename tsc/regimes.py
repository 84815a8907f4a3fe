"""Regime-level helpers of TSC: n(t) windows, run-length smoothing, pruned-regime absorption,
and the merge of regime components that share one linear dynamics."""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from tsc.labels import concatenated_ranges, fill_forward, runs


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


def window_moments(xs: list[np.ndarray], window: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Per column of the stacked n(t) of ``xs``: the mean and the (biased) standard deviation,
    and the largest absolute value, without building n(t) (column block ``j`` of a demo's
    n(t) is ``x[w - j : T - j]``). Two passes (mean, then squares about it) as
    ``stacked_window_vectors(xs, window).std(axis=0)`` would compute it."""
    d = xs[0].shape[1]
    blocks = [(j, window - j) for j in range(window + 1)]  # (column block, first frame)
    total = np.zeros(d * (window + 1))
    n_rows = sum(x.shape[0] - window for x in xs)
    magnitude = 0.0
    for x in xs:
        t = x.shape[0] - window
        magnitude = max(magnitude, float(np.abs(x).max()))
        for j, k in blocks:
            total[j * d : (j + 1) * d] += x[k : k + t].sum(axis=0)
    mean = total / n_rows
    sq = np.zeros_like(total)
    for x in xs:
        t = x.shape[0] - window
        for j, k in blocks:
            c = x[k : k + t] - mean[j * d : (j + 1) * d]
            sq[j * d : (j + 1) * d] += np.einsum("ij,ij->j", c, c)
    return mean, np.sqrt(sq / n_rows), magnitude


def gather_window_rows(xs: list[np.ndarray], idx: np.ndarray, window: int) -> np.ndarray:
    """Rows ``idx`` (sorted, numbered over the demos' stacked n(t)) of
    ``stacked_window_vectors(xs, window)``, built without the rest of it."""
    offsets = np.r_[0, np.cumsum([x.shape[0] - window for x in xs])]
    d = xs[0].shape[1]
    out = np.empty((idx.size, d * (window + 1)), dtype=np.float64)
    demo = np.searchsorted(offsets, idx, side="right") - 1
    cut = np.r_[0, np.flatnonzero(np.diff(demo)) + 1, idx.size]
    for s, e in zip(cut[:-1].tolist(), cut[1:].tolist(), strict=True):
        x, r = xs[int(demo[s])], idx[s:e] - offsets[demo[s]]
        for j, k in enumerate(range(window, -1, -1)):
            out[s:e, j * d : (j + 1) * d] = x[r + k]
    return out


def demo_chunks(lengths: list[int], max_rows: int) -> list[tuple[int, int]]:
    """Consecutive ranges ``[a, b)`` of demos of at most ``max_rows`` rows together (a longer
    demo is a range of its own)."""
    out: list[tuple[int, int]] = []
    start, rows = 0, 0
    for i, n in enumerate(lengths):
        if i > start and rows + n > max_rows:
            out.append((start, i))
            start, rows = i, 0
        rows += n
    if lengths:
        out.append((start, len(lengths)))
    return out


def label_dtype(n_labels: int) -> type[np.signedinteger]:
    """The smallest signed integer type for labels ``-1 .. n_labels - 1`` (per-frame labels
    of a fleet are tens of millions of values)."""
    for t in (np.int8, np.int16, np.int32):
        if n_labels <= np.iinfo(t).max:
            return t
    return np.int64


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
        # The whitening as one matrix: a product for all rows at once (the factor is
        # floored above, so its inverse is well conditioned).
        self.white = solve_triangular(self.chol, np.eye(n_next), lower=True).T
        self.log_det_half = float(np.log(np.diag(self.chol)).sum())
        self.mean, self.n_next = mean, n_next

    def log_likelihood(self, rows: np.ndarray) -> np.ndarray:
        """Per row, up to the constant shared by every component."""
        k = self.n_next
        pred = self.mean[:k] + (rows[:, k:] - self.mean[k:]) @ self.gain.T
        u = (rows[:, :k] - pred) @ self.white
        return -0.5 * np.einsum("ij,ij->i", u, u) - self.log_det_half


def boundary_context(labels: np.ndarray, context: int) -> dict[str, np.ndarray]:
    """The boundaries of one label sequence and the rows either side that
    :func:`merge_same_dynamics` compares: per boundary the labels ``a`` (before) and ``b``
    (after), and per compared row its index ``row``, its boundary ``owner`` and ``side``
    (0: the ``context`` rows of ``a``'s run before the boundary, 1: those of ``b``'s after)."""
    vals, starts, lens = runs(np.asarray(labels))
    f = starts[1:]
    before, own_b = concatenated_ranges(np.maximum(f - context, starts[:-1]), f)
    after, own_a = concatenated_ranges(f, np.minimum(f + context, f + lens[1:]))
    return {"a": vals[:-1].astype(np.int64), "b": vals[1:].astype(np.int64),
            "row": np.r_[before, after], "owner": np.r_[own_b, own_a],
            "side": np.r_[np.zeros(before.size, np.int8), np.ones(after.size, np.int8)]}


class DynamicsMerge:
    """:func:`merge_same_dynamics` fed in chunks of demos (the fit labels n(t) a chunk of
    procedures at a time and never holds all of it): :meth:`add` scores the boundaries of a
    chunk, :meth:`result` decides the merges from every boundary seen."""

    def __init__(self, means: np.ndarray, covariances: np.ndarray, n_next: int,
                 context: int) -> None:
        if context < 1:
            raise ValueError(f"context must be >= 1, got {context}")
        self._means, self._covs, self._n_next = means, covariances, n_next
        self._conditionals: dict[int, _Conditional] = {}  # built for the labels that occur
        self.context = context
        self._pairs: list[np.ndarray] = []  # (lo label, hi label) per boundary
        self._losses: list[np.ndarray] = []  # (loss of lo, loss of hi) per boundary
        self._seen: set[int] = set()

    def add(self, rows: list[np.ndarray], labels: list[np.ndarray]) -> None:
        """Score the boundaries of these demos (``rows``: each one's n(t) rows in the space of
        the components, ``labels``: its per-row component labels)."""
        self.record(self.score(rows, labels))

    def score(self, rows: list[np.ndarray], labels: list[np.ndarray]) -> tuple:
        """What :meth:`add` records for these demos, without recording it: the labels seen,
        and per boundary its (lo label, hi label) and the losses of each. Changes nothing
        but a cache of the components' conditionals, so chunks may be scored by several
        threads at once and recorded in order (:meth:`record`)."""
        seen: set[int] = set()
        parts, a_all, b_all, own_all, side_all = [], [], [], [], []
        n_bound = 0
        for z, lab in zip(rows, labels, strict=True):
            seen.update(np.unique(lab).tolist())
            ctx = boundary_context(lab, self.context)
            if ctx["a"].size == 0:
                continue
            parts.append(z[ctx["row"]])
            a_all.append(ctx["a"])
            b_all.append(ctx["b"])
            own_all.append(ctx["owner"] + n_bound)
            side_all.append(ctx["side"])
            n_bound += ctx["a"].size
        if not n_bound:
            return seen, None, None
        x, owner, side = np.vstack(parts), np.concatenate(own_all), np.concatenate(side_all)
        a, b = np.concatenate(a_all), np.concatenate(b_all)
        # Mean log-likelihood of each (boundary, side) window under a's and under b's
        # conditional: one batched evaluation per component, not one per boundary.
        key = 2 * owner + side
        count = np.bincount(key, minlength=2 * n_bound)
        mean = {}
        for which, comp in (("a", a[owner]), ("b", b[owner])):
            ll = np.empty(x.shape[0])
            for c in np.unique(comp).tolist():
                sel = comp == c
                ll[sel] = self._conditional(c).log_likelihood(x[sel])
            mean[which] = (np.bincount(key, ll, minlength=2 * n_bound) / count).reshape(-1, 2)
        loss_a = mean["a"][:, 0] - mean["b"][:, 0]  # a's frames under b's dynamics
        loss_b = mean["b"][:, 1] - mean["a"][:, 1]
        swap = a > b
        pairs = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)
        losses = np.stack([np.where(swap, loss_b, loss_a), np.where(swap, loss_a, loss_b)],
                          axis=1)
        return seen, pairs, losses

    def record(self, scored: tuple) -> None:
        """Record what :meth:`score` returned for a chunk (chunks in the order of the demos)."""
        seen, pairs, losses = scored
        self._seen.update(seen)
        if pairs is not None:
            self._pairs.append(pairs)
            self._losses.append(losses)

    def _conditional(self, c: int) -> _Conditional:
        """Component ``c``'s conditional, built on first use (a deterministic function of the
        component: two threads building it at once build the same)."""
        cond = self._conditionals.get(c)
        if cond is None:
            cond = _Conditional(self._means[c], self._covs[c], self._n_next)
            self._conditionals[c] = cond
        return cond

    def result(self, tol: float) -> dict[int, int]:
        """``{label: representative}`` for every label seen (see :func:`merge_same_dynamics`)."""
        rep = {c: c for c in sorted(self._seen)}
        if not self._pairs:
            return rep
        pairs, losses = np.vstack(self._pairs), np.vstack(self._losses)
        uniq, first, inv = np.unique(pairs, axis=0, return_index=True, return_inverse=True)
        inv = inv.ravel()
        # The pairs in order of first appearance, so that equal scores merge in the old order.
        order = np.argsort(first, kind="stable")
        score = [float(np.median(losses[inv == u], axis=0).max()) for u in order.tolist()]

        def find(c: int) -> int:
            while rep[c] != c:
                c = rep[c]
            return c

        for u, s in sorted(zip(order.tolist(), score, strict=True), key=lambda kv: kv[1]):
            if s <= tol:
                ra, rb = find(int(uniq[u, 0])), find(int(uniq[u, 1]))
                if ra != rb:
                    rep[max(ra, rb)] = min(ra, rb)
        return {c: find(c) for c in rep}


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
    per-row component labels. The work is a few batched solves per component whatever the
    number of boundaries (:class:`DynamicsMerge`, which also takes the demos in chunks).
    """
    merge = DynamicsMerge(means, covariances, n_next, context)
    merge.add(rows, labels)
    return merge.result(tol)
