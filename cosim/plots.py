"""Figures. Each function takes its data and an optional ``ax`` and returns ``(fig, ax)``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # headless: figures are written to files, never shown

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.ticker import FuncFormatter

if TYPE_CHECKING:
    from collections.abc import Collection, Mapping, Sequence
    from typing import Any

    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from cosim.demand.synthetic import Trips
    from cosim.graph import LinkGraph
    from cosim.report import Estimate, Series
    from cosim.traffic.speeds import SpeedSample


def _figure(ax: Axes | None, size: tuple[float, float]) -> tuple[Figure, Axes]:
    """The given axes and their figure, or a new figure of `size` inches."""
    if ax is None:
        return plt.subplots(figsize=size)
    return ax.figure, ax  # type: ignore[return-value]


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
    fig, ax = _figure(ax, (9, 9))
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


def _network_backdrop(graph: LinkGraph, ax: Axes) -> None:
    lines = LineCollection([s for s in graph.shapes if len(s) >= 2], colors="0.8", linewidths=0.5)
    ax.add_collection(lines)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def plot_demand(graph: LinkGraph, trips: Trips, *, gridsize: int = 45) -> tuple[Figure, Axes]:
    """Heat maps of trip origins and destinations over the network (paper Fig. 4a)."""
    fig, axes = plt.subplots(1, 2, figsize=(14, 7))
    mid = graph.midpoints_m
    for ax, links, title in (
        (axes[0], trips.origin, "origins"),
        (axes[1], trips.destination, "destinations"),
    ):
        _network_backdrop(graph, ax)
        hb = ax.hexbin(mid[links, 0], mid[links, 1], gridsize=gridsize, mincnt=1, bins="log",
                       cmap="inferno_r", alpha=0.8)  # fmt: skip
        ax.set_title(f"trip {title} ({len(trips)} trips)")
        fig.colorbar(hb, ax=ax, shrink=0.7, label="trips per cell")
    fig.tight_layout()
    return fig, axes[0]


def plot_speed_map(
    graph: LinkGraph, ratio: np.ndarray, *, title: str = "", ax: Axes | None = None
) -> tuple[Figure, Axes]:
    """Links coloured by speed / free-flow speed."""
    fig, ax = plot_network(graph, values=np.clip(ratio, 0.0, 1.0), cmap="RdYlGn",
                           label="speed / free-flow speed", title=title, ax=ax)  # fmt: skip
    return fig, ax


def plot_speed_series(
    samples: Sequence[SpeedSample], *, ax: Axes | None = None
) -> tuple[Figure, Axes]:
    """Network mean speed ratio and vehicles in the network over time."""
    fig, ax = _figure(ax, (9, 4))
    t_h = np.array([s.t_s for s in samples]) / 3600.0
    ax.plot(t_h, [s.speed_ratio for s in samples], color="tab:blue")
    ax.xaxis.set_major_formatter(FuncFormatter(_clock))
    ax.set_xlabel("time of day")
    ax.set_ylabel("mean speed / free flow (vehicle-weighted)", color="tab:blue")
    ax.set_ylim(0, 1.05)
    twin = ax.twinx()
    twin.plot(t_h, [s.vehicles for s in samples], color="tab:gray", lw=1)
    twin.set_ylabel("vehicles in the network", color="tab:gray")
    fig.tight_layout()
    return fig, ax


def _clock(hours: float, _pos: object = None) -> str:
    """Hours after midnight as HH:MM."""
    minutes = round(hours * 60)
    return f"{minutes // 60:02d}:{minutes % 60:02d}"


def plot_mape_dims(
    sweep: Sequence[dict[str, float]], *, chosen: int, mape_full: float, ax: Axes | None = None
) -> tuple[Figure, Axes]:
    """MAPE of the embedded distances against the projection dimension (paper Fig. 2-3)."""
    fig, ax = _figure(ax, (7, 4))
    dims = [s["dims"] for s in sweep]
    ax.plot(dims, [100 * s["mape"] for s in sweep], "o-", label="dims sweep (link subset)")
    ax.plot([chosen], [100 * mape_full], "r*", ms=14, label=f"{chosen} dims, all links")
    ax.axhline(5.0, color="0.6", ls="--", lw=1, label="paper: 5% at 18 dims")
    ax.set_xlabel("projection dimension")
    ax.set_ylabel("MAPE of pairwise distances (%)")
    ax.legend()
    fig.tight_layout()
    return fig, ax


def plot_partition(
    graph: LinkGraph, link_region: np.ndarray, centres: np.ndarray, *, ax: Axes | None = None
) -> tuple[Figure, Axes]:
    """Links coloured by region, region centres marked (paper Fig. 4b)."""
    fig, ax = _figure(ax, (9, 9))
    palette = [plt.get_cmap(name)(i) for name in ("tab20", "tab20b", "tab20c") for i in range(20)]
    keep = [i for i, s in enumerate(graph.shapes) if len(s) >= 2]
    colours = [palette[int(link_region[i]) % len(palette)] for i in keep]
    ax.add_collection(
        LineCollection([graph.shapes[i] for i in keep], colors=colours, linewidths=1.2)
    )
    mid = graph.midpoints_m[centres]
    ax.scatter(mid[:, 0], mid[:, 1], c="k", s=25, marker="x", zorder=5, label="region centres")
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_title(f"network partition: {len(centres)} regions")
    ax.legend(loc="lower left")
    return fig, ax


def plot_tt_vs_k(
    comparison: Sequence[dict[str, Any]], *, ax: Axes | None = None
) -> tuple[Figure, Axes]:
    """Mean travel time to the region centre against the number of clusters (paper Fig. 5)."""
    fig, ax = _figure(ax, (8, 5))
    series: dict[str, list[tuple[int, float]]] = {}
    failed: dict[str, list[int]] = {}
    for row in comparison:
        name = f"{row['method']} ({row['space']})"
        if row["mean_tt_to_center_s"] is None:
            failed.setdefault(name, []).append(row["k"])
        else:
            series.setdefault(name, []).append((row["k"], row["mean_tt_to_center_s"]))
    for name, points in series.items():
        points.sort()
        style = "r*" if name.startswith("dpgmm") else "o-"
        ax.plot(
            [k for k, _ in points],
            [v for _, v in points],
            style,
            ms=12 if style == "r*" else 5,
            label=name,
        )
    for name, ks in failed.items():
        ax.plot(ks, [ax.get_ylim()[0]] * len(ks), "kx", label=f"{name}: fit failed")
    ax.set_xlabel("number of clusters k")
    ax.set_ylabel("mean travel time to region centre (s)")
    ax.legend()
    fig.tight_layout()
    return fig, ax


def plot_cluster_tt_hist(
    per_cluster: dict[str, np.ndarray], *, ax: Axes | None = None
) -> tuple[Figure, Axes]:
    """Histogram of per-cluster mean travel time to centre at the DPGMM's K (paper Fig. 6)."""
    fig, ax = _figure(ax, (8, 5))
    values = [v for v in per_cluster.values() if len(v)]
    bins = list(np.linspace(min(v.min() for v in values), max(v.max() for v in values), 20))
    for name, v in per_cluster.items():
        ax.hist(v, bins=bins, alpha=0.5, label=f"{name}: std {np.std(v):.1f} s")
    ax.set_xlabel("mean travel time to region centre, per cluster (s)")
    ax.set_ylabel("clusters")
    ax.legend()
    fig.tight_layout()
    return fig, ax


def run_figures(
    outcomes: Sequence[Any],
    log: Mapping[str, Sequence[Any]],
    times_s: Sequence[float],
    occupancy: Sequence[float],
    *,
    max_wait_s: float,
    max_delay_s: float,
) -> dict[str, tuple[Figure, Axes]]:
    """The run's figures (paper Fig. 7): planned customers per vehicle over time, distance
    per served customer over time, and the wait of customers served on time."""
    out = {}
    fig, ax = _figure(None, (8, 4))
    ax.plot(np.asarray(times_s) / 3600.0, occupancy, "b-")
    ax.set_xlabel("time of day (h)")
    ax.set_ylabel("planned customers per operating vehicle")
    fig.tight_layout()
    out["customers_per_vehicle.png"] = (fig, ax)

    fig, ax = _figure(None, (8, 4))
    readings = sorted(((r.t_s, r.odometer_m, vid) for vid, rs in log.items() for r in rs))
    last: dict[str, float] = {}
    total, xs, ys = 0.0, [], []
    drops = sorted(o.t_dropoff for o in outcomes if o.status == "served")
    k = 0
    for t, odo, vid in readings:
        total += odo - last.get(vid, 0.0)
        last[vid] = odo
        while k < len(drops) and drops[k] <= t:
            k += 1
        if k:
            xs.append(t / 3600.0)
            ys.append(total / 1000.0 / k)
    ax.plot(xs, ys, "g-")
    ax.set_xlabel("time of day (h)")
    ax.set_ylabel("fleet km per served customer (so far)")
    fig.tight_layout()
    out["distance_per_customer.png"] = (fig, ax)

    fig, ax = _figure(None, (8, 4))
    ontime = [
        o.wait_s
        for o in outcomes
        if o.status == "served" and o.wait_s <= max_wait_s and o.delay_s <= max_delay_s
    ]
    served = sum(o.status == "served" for o in outcomes)
    ax.hist(ontime, bins=list(np.linspace(0, max_wait_s, 25)), color="tab:blue")
    ax.set_xlabel("wait (s)")
    ax.set_ylabel("customers served on time")
    ax.set_title(
        f"{len(ontime)} of {served} served customers on time (of {len(outcomes)} requests)"
    )
    fig.tight_layout()
    out["wait_ontime_hist.png"] = (fig, ax)
    return out


COMPARISON_KEYS = [
    ("service_rate", "service rate"),
    ("ontime_rate", "on-time rate"),
    ("wait_mean_s", "mean wait (s)"),
    ("distance_per_served_km", "km per served customer"),
]


def plot_comparison(
    estimates: Sequence[Mapping[str, Estimate]], labels: Sequence[str]
) -> tuple[Figure, Any]:
    """Side by side service rate, on-time rate, mean wait and km per served customer:
    one bar per group of runs, with its 95% interval where it has several."""
    fig, axes = plt.subplots(1, len(COMPARISON_KEYS), figsize=(4 * len(COMPARISON_KEYS), 4))
    for ax, (key, title) in zip(axes, COMPARISON_KEYS, strict=True):
        values = [e[key].mean for e in estimates]
        errors = [e[key].half_width if e[key].n > 1 else 0.0 for e in estimates]
        ax.bar(range(len(values)), np.nan_to_num(values), yerr=errors, capsize=3,
               color="tab:blue")  # fmt: skip
        ax.set_xticks(range(len(values)), labels, rotation=30, ha="right")
        ax.set_title(title)
    fig.tight_layout()
    return fig, axes


def plot_sweep(
    x_key: str | None, panels: Sequence[tuple[str, Sequence[Series]]], *, columns: int = 3,
    shares: Collection[str] = (),
) -> tuple[Figure, Any]:
    """Each panel a metric against the sweep's x key: one line per policy, mode and other
    varied key, the mean over seeds with its 95% interval shaded. The intervals of the
    panels titled in `shares` (rates) are cut to [0, 1], where a share can lie."""
    rows = max(1, -(-len(panels) // columns))
    # One panel keeps its legend beside it, so it is drawn wider.
    width = 8.0 if len(panels) == 1 else 4.6 * columns
    fig, axes = plt.subplots(rows, columns, figsize=(width, 3.6 * rows), squeeze=False)
    most = max((len(lines) for _, lines in panels), default=0)
    palette = plt.get_cmap("tab20" if most > 10 else "tab10")
    colours = [palette(i) for i in range(palette.N)]
    categories = sorted({x for _, lines in panels for line in lines for x in line.x
                         if isinstance(x, str)})  # fmt: skip
    for ax, (title, lines) in zip(axes.flat, panels, strict=False):
        for i, line in enumerate(lines):
            xs = np.array([categories.index(x) if isinstance(x, str) else x for x in line.x],
                          dtype=float)  # fmt: skip
            mean = np.array([e.mean for e in line.y])
            half = np.array([e.half_width if e.n > 1 else 0.0 for e in line.y])
            (drawn,) = ax.plot(xs, mean, marker="o", ms=3, label=line.label,
                               color=colours[i % len(colours)])  # fmt: skip
            low, high = mean - half, mean + half
            if title in shares:
                low, high = np.clip(low, 0.0, 1.0), np.clip(high, 0.0, 1.0)
            ax.fill_between(xs, low, high, color=drawn.get_color(), alpha=0.15)
        if categories:
            ax.set_xticks(range(len(categories)), categories, rotation=30, ha="right")
        ax.set_title(title)
        ax.set_xlabel(x_key or "")
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    if panels and panels[0][1]:
        if len(panels) == 1:  # beside the plot: with many lines it would hide some
            axes.flat[0].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
        else:
            axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    return fig, axes


def plot_plan_adherence(
    planned_ride_s: Sequence[float], realized_ride_s: Sequence[float],
    planned_wait_s: Sequence[float], realized_wait_s: Sequence[float],
) -> tuple[Figure, Any]:  # fmt: skip
    """Planned against realized: the ride time of solo rides (in the last plan before
    the pickup), and every served customer's wait."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, (planned, realized, what) in zip(axes, (
        (planned_ride_s, realized_ride_s, "ride time of solo rides (s)"),
        (planned_wait_s, realized_wait_s, "wait (s)"),
    ), strict=True):  # fmt: skip
        plan, real = np.asarray(planned, float), np.asarray(realized, float)
        ax.scatter(plan, real, s=4, alpha=0.4, color="tab:blue")
        top = float(max(plan.max(initial=1.0), real.max(initial=1.0)))
        ax.plot([0, top], [0, top], "k-", lw=0.8, label="as planned")
        ax.set_xlabel(f"planned {what}")
        ax.set_ylabel(f"realized {what}")
        ax.legend(loc="upper left")
    fig.tight_layout()
    return fig, axes


def plot_time_lost(graph: LinkGraph, lost_h: np.ndarray) -> tuple[Figure, Axes]:
    """Map of the customer-hours lost on each link (ride time over free-flow time)."""
    fig, ax = _figure(None, (9, 9))
    _network_backdrop(graph, ax)
    keep = [i for i, shape in enumerate(graph.shapes) if len(shape) >= 2 and lost_h[i] > 0]
    if keep:
        lines = LineCollection([graph.shapes[i] for i in keep], array=lost_h[keep],
                               cmap="inferno_r", linewidths=1.0 + 3.0 * lost_h[keep]
                               / max(float(lost_h.max()), 1e-9))  # fmt: skip
        ax.add_collection(lines)
        fig.colorbar(lines, ax=ax, label="customer-hours over free flow", shrink=0.7)
    ax.set_title(f"where riders lost time: {lost_h.sum():.1f} customer-hours in all")
    return fig, ax
