"""The report's figures, from plain arrays (no warehouse, no lake): matplotlib, Agg backend.

- :func:`plot_transition_states`: transition states in tool-tip (x, y, z), one 3D panel per arm
  (the paper's Figs. 6-9 a): kept ones coloured by cluster, pruned ones as grey crosses,
  compacted ones as hollow grey circles.
- :func:`plot_clusters`: each transition cluster's 75 % confidence ellipsoid over its kept
  transition states (Figs. 7-9 b-c).
- :func:`plot_timeline`: every procedure's segments, one row each, coloured by the cluster of
  the transition that opens the segment, optionally with the annotated gestures beneath.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: reports are built by cron jobs and tests, never shown

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from scipy.stats import chi2  # noqa: E402

from reports.colors import NO_CLUSTER_HEX, cluster_hex  # noqa: E402
from tsc.types import COMPACTED, KEPT, PRUNED  # noqa: E402

CONFIDENCE = 0.75  # the paper's ellipsoids are 75 % confidence regions
FIRST_SEGMENT_HEX = "#e6e6e6"
_DPI = 110


@dataclass(frozen=True)
class Ellipsoid:
    """A cluster's region in (x, y, z) of one arm: mean (3,), covariance (3, 3), metres."""

    cluster_id: int
    mean: np.ndarray
    cov: np.ndarray


@dataclass
class TimelineRow:
    """One procedure on the timeline: segments ``(start_s, end_s, cluster_id or None)``."""

    label: str
    segments: Sequence[tuple[float, float, int | None]]
    gestures: Sequence[tuple[float, float, str]] = field(default_factory=list)


def confidence_radius(prob: float = CONFIDENCE, dof: int = 3) -> float:
    """Mahalanobis radius of the ``prob`` confidence region of a ``dof``-d Gaussian."""
    if not 0.0 < prob < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {prob}")
    return float(np.sqrt(chi2.ppf(prob, dof)))


def ellipsoid_surface(
    mean: np.ndarray, cov: np.ndarray, prob: float = CONFIDENCE, n: int = 24
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid ``(X, Y, Z)``, each ``(n, n)``, of the ``prob`` confidence ellipsoid's surface.

    Every surface point ``p`` satisfies ``(p-mean)^T cov^-1 (p-mean) = chi2_3.ppf(prob)``.
    A singular covariance gives a flat (degenerate) ellipsoid rather than an error.
    """
    mean = np.asarray(mean, dtype=float).reshape(3)
    cov = np.asarray(cov, dtype=float).reshape(3, 3)
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise ValueError("ellipsoid mean and covariance must be finite")
    vals, vecs = np.linalg.eigh((cov + cov.T) / 2.0)
    axes = np.sqrt(np.clip(vals, 0.0, None)) * confidence_radius(prob)
    u = np.linspace(0.0, 2.0 * np.pi, n)
    v = np.linspace(0.0, np.pi, n)
    sphere = np.stack([
        np.outer(np.cos(u), np.sin(v)),
        np.outer(np.sin(u), np.sin(v)),
        np.outer(np.ones_like(u), np.cos(v)),
    ])  # (3, n, n) unit sphere
    pts = np.einsum("ij,jkl->ikl", vecs * axes, sphere) + mean[:, None, None]
    return pts[0], pts[1], pts[2]


def _arms_axes(fig: plt.Figure, arms: Sequence[str]) -> list:
    return [fig.add_subplot(1, len(arms), i + 1, projection="3d") for i in range(len(arms))]


def _style_3d(ax, arm: str) -> None:
    ax.set_title(arm)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.tick_params(labelsize=7)


def _check_points(points: Mapping[str, np.ndarray], n: int) -> None:
    for arm, p in points.items():
        if np.asarray(p).shape != (n, 3):
            raise ValueError(f"{arm}: positions must have shape ({n}, 3), got {np.shape(p)}")


def _scatter_states(ax, p: np.ndarray, status: np.ndarray, cluster: np.ndarray,
                    kept_alpha: float = 0.9) -> None:
    ok = np.all(np.isfinite(p), axis=1)
    pr = ok & (status == PRUNED)
    co = ok & (status == COMPACTED)
    ke = ok & (status == KEPT)
    if pr.any():
        ax.scatter(p[pr, 0], p[pr, 1], p[pr, 2], marker="x", s=18, c=NO_CLUSTER_HEX,
                   linewidths=0.8, depthshade=False)
    if co.any():
        ax.scatter(p[co, 0], p[co, 1], p[co, 2], marker="o", s=22, facecolors="none",
                   edgecolors=NO_CLUSTER_HEX, linewidths=0.8, depthshade=False)
    if ke.any():
        colors = [cluster_hex(int(c)) for c in cluster[ke]]
        ax.scatter(p[ke, 0], p[ke, 1], p[ke, 2], marker="o", s=20, c=colors,
                   edgecolors="black", linewidths=0.3, alpha=kept_alpha, depthshade=False)


def _legend(fig: plt.Figure, clusters: Sequence[int], with_status: bool) -> None:
    handles = [Patch(color=cluster_hex(c), label=f"cluster {c}") for c in clusters]
    if with_status:
        handles += [
            Line2D([], [], marker="x", ls="", color=NO_CLUSTER_HEX, label="pruned"),
            Line2D([], [], marker="o", ls="", mfc="none", mec=NO_CLUSTER_HEX, label="compacted"),
        ]
    if handles:
        fig.legend(handles=handles, loc="lower center", ncol=min(8, len(handles)),
                   fontsize=8, frameon=False)


def _save(fig: plt.Figure, out: str | os.PathLike[str]) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=_DPI)
    plt.close(fig)
    return out


def plot_transition_states(
    points: Mapping[str, np.ndarray],
    status: Sequence[str],
    cluster: Sequence[int | None],
    out: str | os.PathLike[str],
    title: str = "",
) -> Path:
    """Scatter the transition states per arm and save a PNG at ``out``.

    ``points[arm]`` is ``(n, 3)`` tool-tip positions at the n transitions' frames (NaN rows are
    skipped); ``status[i]`` is kept|pruned|compacted; ``cluster[i]`` the kept ones' cluster.
    """
    status_a = np.asarray(status, dtype=object)
    cluster_a = np.array([-1 if c is None else int(c) for c in cluster], dtype=int)
    if len(status_a) != len(cluster_a):
        raise ValueError("status and cluster must have one entry per transition")
    _check_points(points, len(status_a))
    arms = list(points)
    fig = plt.figure(figsize=(5.2 * max(1, len(arms)), 5.0))
    for ax, arm in zip(_arms_axes(fig, arms), arms, strict=True):
        _scatter_states(ax, np.asarray(points[arm], dtype=float), status_a, cluster_a)
        _style_3d(ax, arm)
    kept_ids = sorted({int(c) for c, s in zip(cluster_a, status_a, strict=True)
                       if s == KEPT and c >= 0})
    _legend(fig, kept_ids, with_status=True)
    fig.suptitle(title or "Transition states")
    fig.subplots_adjust(left=0.02, right=0.98, top=0.9, bottom=0.12, wspace=0.05)
    return _save(fig, out)


def plot_clusters(
    points: Mapping[str, np.ndarray],
    status: Sequence[str],
    cluster: Sequence[int | None],
    ellipsoids: Mapping[str, Sequence[Ellipsoid]],
    out: str | os.PathLike[str],
    title: str = "",
    prob: float = CONFIDENCE,
) -> Path:
    """Each cluster's ``prob`` confidence ellipsoid per arm over its kept transition states."""
    status_a = np.asarray(status, dtype=object)
    cluster_a = np.array([-1 if c is None else int(c) for c in cluster], dtype=int)
    _check_points(points, len(status_a))
    arms = list(points)
    fig = plt.figure(figsize=(5.2 * max(1, len(arms)), 5.0))
    shown: set[int] = set()
    for ax, arm in zip(_arms_axes(fig, arms), arms, strict=True):
        p = np.asarray(points[arm], dtype=float)
        kept = status_a == KEPT
        _scatter_states(ax, p[kept], status_a[kept], cluster_a[kept], kept_alpha=0.6)
        for e in ellipsoids.get(arm, ()):
            try:
                X, Y, Z = ellipsoid_surface(e.mean, e.cov, prob)
            except ValueError:
                continue  # no finite position for this arm in this cluster
            color = cluster_hex(e.cluster_id)
            ax.plot_wireframe(X, Y, Z, color=color, linewidth=0.5, alpha=0.55,
                              rstride=2, cstride=2)
            ax.text(*np.asarray(e.mean, dtype=float), str(e.cluster_id), color="black",
                    fontsize=8, fontweight="bold")
            shown.add(e.cluster_id)
        _style_3d(ax, arm)
    _legend(fig, sorted(shown), with_status=False)
    fig.suptitle(title or f"Transition clusters ({prob:.0%} confidence ellipsoids)")
    fig.subplots_adjust(left=0.02, right=0.98, top=0.9, bottom=0.12, wspace=0.05)
    return _save(fig, out)


def _gesture_colors(rows: Sequence[TimelineRow]) -> dict[str, str]:
    labels = sorted({g for r in rows for _, _, g in r.gestures if g},
                    key=lambda s: (len(s), s))  # G2 before G10
    # A sequential map (not a qualitative one) so gestures never share a colour with the
    # tab20 cluster colours of the segments above them; alternate ends for contrast.
    cmap = plt.get_cmap("cividis")
    n = max(1, len(labels) - 1)
    pos = [(i / n) for i in range(len(labels))]
    order = pos[0::2] + pos[1::2][::-1]
    return {g: matplotlib.colors.to_hex(cmap(0.15 + 0.8 * order[i]))
            for i, g in enumerate(labels)}


def plot_timeline(
    rows: Sequence[TimelineRow],
    out: str | os.PathLike[str],
    title: str = "",
) -> Path:
    """One row per procedure (top to bottom in the given order), segments as coloured bars."""
    if not rows:
        raise ValueError("timeline needs at least one procedure")
    has_gestures = any(r.gestures for r in rows)
    gcolors = _gesture_colors(rows)
    height = 0.8 if not has_gestures else 0.55
    fig, ax = plt.subplots(figsize=(11, 1.2 + 0.42 * len(rows)))
    clusters: set[int] = set()
    for i, row in enumerate(rows):
        y = len(rows) - 1 - i
        bars = [(s, e - s) for s, e, _ in row.segments]
        colors = [FIRST_SEGMENT_HEX if c is None else cluster_hex(c) for _, _, c in row.segments]
        clusters.update(c for _, _, c in row.segments if c is not None)
        ax.broken_barh(bars, (y - height / 2, height), facecolors=colors,
                       edgecolors="white", linewidth=0.6)
        if row.gestures:
            ax.broken_barh([(s, e - s) for s, e, _ in row.gestures],
                           (y - 0.4, 0.4 - height / 2 - 0.02),
                           facecolors=[gcolors.get(g, "white") for _, _, g in row.gestures],
                           edgecolors="none")
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([r.label for r in reversed(rows)], fontsize=8)
    ax.set_xlabel("time from procedure start (s)")
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.grid(axis="x", alpha=0.3)
    handles = [Patch(color=FIRST_SEGMENT_HEX, label="first segment")]
    handles += [Patch(color=cluster_hex(c), label=f"after cluster {c}") for c in sorted(clusters)]
    if has_gestures:
        handles += [Patch(color=c, label=g) for g, c in gcolors.items()]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7,
              frameon=False, title="segments" + (" / gestures (thin bar)" if has_gestures else ""),
              title_fontsize=8)
    ax.set_title(title or "Segments per procedure")
    fig.tight_layout()
    return _save(fig, out)
