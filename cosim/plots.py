"""Figures. Each function takes its data and an optional ``ax`` and returns ``(fig, ax)``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # headless: figures are written to files, never shown

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from cosim.graph import LinkGraph


def plot_network(
    graph: LinkGraph,
    *,
    values: np.ndarray | None = None,
    label: str = "speed limit (m/s)",
    cmap: str = "viridis",
    title: str = "",
    ax: Axes | None = None,
) -> tuple[Figure, Axes]:
    """Map of the links coloured by `values` (default: speed limit), width by lanes."""
    if ax is None:
        fig, ax = plt.subplots(figsize=(9, 9))
    else:
        fig = ax.figure  # type: ignore[assignment]
    colour = graph.speed_limit_mps if values is None else np.asarray(values)
    segments = [shape for shape in graph.shapes if len(shape) >= 2]
    keep = [i for i, shape in enumerate(graph.shapes) if len(shape) >= 2]
    lines = LineCollection(
        segments, array=colour[keep], cmap=cmap, linewidths=0.4 + 0.5 * graph.lanes[keep]
    )
    ax.add_collection(lines)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title)
    fig.colorbar(lines, ax=ax, label=label, shrink=0.7)
    return fig, ax
