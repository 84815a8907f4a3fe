"""How much a score depends on which demonstrations were scored: percentile bootstrap over
demonstrations, the model held fixed.

A score over a few dozen procedures (JIGSAWS: 20-35 per task) moves by several points with
the procedures drawn; a difference to a published figure or to a baseline means something
only beside that spread. Every score here is a ratio of sums over demonstrations (boundary
F1 of matched / true / predicted counts, a mean of per-demo fractions over the demos where
it is defined), so one resample is the column sums of the demos drawn, and the whole
bootstrap is one matrix product (draw counts times the table).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tsc.metrics import f1_from_counts

N_RESAMPLES = 2000
LEVEL = 0.95


def resampled_sums(table: np.ndarray, n_resamples: int = N_RESAMPLES,
                   seed: int = 0) -> np.ndarray:
    """Column sums of ``table`` (one row per demonstration) over ``n_resamples`` draws of as
    many demonstrations with replacement: shape ``(n_resamples, n_columns)``."""
    t = np.asarray(table, dtype=float)
    if t.ndim != 2 or t.shape[0] == 0:
        raise ValueError(f"table must be (demonstrations, columns) with at least one "
                         f"demonstration, got shape {t.shape}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    n = t.shape[0]
    draws = np.random.default_rng(seed).integers(0, n, size=(n_resamples, n))
    counts = np.zeros((n_resamples, n))
    np.add.at(counts, (np.arange(n_resamples)[:, None], draws), 1.0)
    return counts @ t


def percentile_interval(table: np.ndarray, statistic: Callable[[np.ndarray], np.ndarray], *,
                        n_resamples: int = N_RESAMPLES, level: float = LEVEL,
                        seed: int = 0) -> tuple[float, float]:
    """The central ``level`` interval of ``statistic`` (column sums ``(B, k)`` -> ``(B,)``)
    over demonstration resamples of ``table``; resamples where it is undefined (NaN) are left
    out, and with none defined the interval is (NaN, NaN)."""
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    values = np.asarray(statistic(resampled_sums(table, n_resamples, seed)), dtype=float)
    values = values[~np.isnan(values)]
    if values.size == 0:
        return float("nan"), float("nan")
    tail = 100 * (1 - level) / 2
    lo, hi = np.percentile(values, [tail, 100 - tail])
    return float(lo), float(hi)


def f1_interval(counts: np.ndarray, *, n_resamples: int = N_RESAMPLES, level: float = LEVEL,
                seed: int = 0) -> tuple[float, float]:
    """Interval of boundary F1 from per-demo ``[matches, true, predicted]``
    (:func:`tsc.metrics.boundary_matches`)."""
    return percentile_interval(counts, f1_from_counts, n_resamples=n_resamples, level=level,
                               seed=seed)


def f1_difference_interval(counts_a: np.ndarray, counts_b: np.ndarray, *,
                           n_resamples: int = N_RESAMPLES, level: float = LEVEL,
                           seed: int = 0) -> tuple[float, float]:
    """Interval of F1(a) - F1(b) when the *same* demonstrations are drawn for both (paired):
    whether one method's lead over another holds whichever procedures are scored."""
    a, b = np.asarray(counts_a), np.asarray(counts_b)
    if a.shape != b.shape:
        raise ValueError(f"paired counts differ in shape: {a.shape} and {b.shape}")

    def lead(sums: np.ndarray) -> np.ndarray:
        return f1_from_counts(sums[:, :3]) - f1_from_counts(sums[:, 3:])

    return percentile_interval(np.hstack([a, b]), lead, n_resamples=n_resamples, level=level,
                               seed=seed)


def mean_interval(per_demo: np.ndarray, *, n_resamples: int = N_RESAMPLES,
                  level: float = LEVEL, seed: int = 0) -> tuple[float, float]:
    """Interval of the mean of per-demo values over the demos where they are defined (NaN:
    undefined there), as the paper averages TSC-Surgeme over demonstrations."""
    v = np.asarray(per_demo, dtype=float)
    defined = ~np.isnan(v)
    table = np.column_stack([np.where(defined, v, 0.0), defined.astype(float)])

    def mean(sums: np.ndarray) -> np.ndarray:
        n = sums[:, 1]
        return np.divide(sums[:, 0], n, out=np.full(n.shape, np.nan), where=n > 0)

    return percentile_interval(table, mean, n_resamples=n_resamples, level=level, seed=seed)
