"""One colour per transition cluster, shared by the report figures and the Foxglove export.

Kept in a module without matplotlib so that exporting a recording does not import a plotting
stack; the first 20 are matplotlib's ``tab20`` (dark shades first), so figures and the 3D
panel of Foxglove agree.
"""

from __future__ import annotations

import colorsys

_TAB20_DARK_FIRST: tuple[str, ...] = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
    "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5",
    "#c49c94", "#f7b6d2", "#c7c7c7", "#dbdb8d", "#9edae5",
)
#: Colour of transitions without a cluster (pruned or compacted) and of unknown clusters.
NO_CLUSTER_HEX = "#9a9a9a"


def cluster_hex(cluster_id: int | None) -> str:
    """``#rrggbb`` of a cluster: ``tab20``'s for the first 20 ids, then one hue per id on the
    golden-ratio sequence (a model keeps clusters with ids up to ~30 on JIGSAWS: ids 0 and
    20 must not share a colour); grey for None."""
    if cluster_id is None or cluster_id < 0:
        return NO_CLUSTER_HEX
    i = int(cluster_id)
    if i < len(_TAB20_DARK_FIRST):
        return _TAB20_DARK_FIRST[i]
    hue = (i * 0.618033988749895) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.85 if i % 2 else 0.55, 0.75 if (i // 2) % 2 else 0.95)
    return "#" + "".join(f"{round(255 * c):02x}" for c in (r, g, b))


def cluster_rgba(cluster_id: int | None, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """The cluster's colour as floats in [0, 1] (Foxglove's ``Color``)."""
    h = cluster_hex(cluster_id).lstrip("#")
    r, g, b = (int(h[i : i + 2], 16) / 255.0 for i in (0, 2, 4))
    return (r, g, b, float(alpha))
