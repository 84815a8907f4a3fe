"""One colour per transition cluster, shared by the report figures and the Foxglove export.

Kept in a module without matplotlib so that exporting a recording does not import a plotting
stack; the values are matplotlib's ``tab20`` (dark shades first) so figures and the 3D panel
of Foxglove agree.
"""

from __future__ import annotations

_TAB20_DARK_FIRST: tuple[str, ...] = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
    "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5",
    "#c49c94", "#f7b6d2", "#c7c7c7", "#dbdb8d", "#9edae5",
)
#: Colour of transitions without a cluster (pruned or compacted) and of unknown clusters.
NO_CLUSTER_HEX = "#9a9a9a"


def cluster_hex(cluster_id: int | None) -> str:
    """``#rrggbb`` of a cluster (cycles after 20 clusters); grey for None."""
    if cluster_id is None or cluster_id < 0:
        return NO_CLUSTER_HEX
    return _TAB20_DARK_FIRST[int(cluster_id) % len(_TAB20_DARK_FIRST)]


def cluster_rgba(cluster_id: int | None, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """The cluster's colour as floats in [0, 1] (Foxglove's ``Color``)."""
    h = cluster_hex(cluster_id).lstrip("#")
    r, g, b = (int(h[i : i + 2], 16) / 255.0 for i in (0, 2, 4))
    return (r, g, b, float(alpha))
