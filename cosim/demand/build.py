"""The scenario's demand: requests and background traffic, from the configuration."""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cosim._io import atomic_path, ensure_output_dir, write_json_atomic
from cosim.config import Config
from cosim.demand.locations import Cluster, build_clusters, read_locations
from cosim.demand.requests import ReadReport, Requests, read_requests, write_requests_csv
from cosim.demand.synthetic import Trips, generate_trips
from cosim.errors import ConfigError, DemandError, NetworkError
from cosim.graph import LinkGraph, load_link_graph
from cosim.network.importer import largest_component


@dataclass
class Demand:
    config: Config
    net_path: Path
    graph: LinkGraph
    clusters: list[Cluster]
    trips: Trips  # synthetic trips; their MoD share is replaced by a request file if given
    requests: Requests
    report: ReadReport | None  # what reading a request file skipped


def network_file(config: Config) -> Path:
    """The .net.xml(.gz) of `network.path` (a folder holding network.net.xml.gz, or a file)."""
    path = config.resolve(config.network.path)
    if path.is_dir():
        path = path / "network.net.xml.gz"
    if not path.exists():
        raise ConfigError(f"network.path: {path} does not exist (import one with cosim import-net)")
    return path


def locations_file(config: Config, net_path: Path) -> Path | None:
    if config.network.locations:
        path = config.resolve(config.network.locations)
        if not path.exists():
            raise ConfigError(f"network.locations: {path} does not exist")
        return path
    beside = net_path.parent / "locations.csv"
    return beside if beside.exists() else None


def load_network(net_path: Path) -> LinkGraph:
    """The link graph of a network to simulate or partition on.

    It must have passenger links, and every link must reach every other (as
    `cosim import-net` leaves a network): a request between two links with no
    route could never be served, and the partition's distances would be infinite.
    """
    graph = load_link_graph(net_path)
    if graph.n_links < 2:
        what = "no link" if graph.n_links == 0 else "a single link"
        raise NetworkError(f"{net_path}: {what} that allows passenger cars (need at least 2)")
    keep = largest_component(graph)
    if keep.size < graph.n_links:
        raise NetworkError(
            f"{net_path}: not strongly connected (only {keep.size} of {graph.n_links} passenger "
            "links reach each other); cosim import-net keeps the largest such component"
        )
    return graph


def build_demand(
    config: Config, *, window_s: tuple[float, float] | None = None,
    check_network: Callable[[LinkGraph, Path], None] | None = None,
) -> Demand:  # fmt: skip
    """Synthetic trips (and the requests among them, or those of a request file). With
    `window_s` (a run's simulated window), a request file none of whose requests
    falls in it is an error; `check_network(graph, path)` may refuse the network
    before any work is done."""
    net_path = network_file(config)
    graph = load_network(net_path)
    if check_network is not None:
        check_network(graph, net_path)
    locations = locations_file(config, net_path)
    if locations is None:
        clusters: list[Cluster] = []
    else:
        clusters = build_clusters(graph, read_locations(locations, graph))
    trips = generate_trips(graph, clusters, config.demand)
    d = config.demand
    report = None
    if d.source == "synthetic":
        mod = trips.subset(trips.is_mod)
        requests = Requests(
            [f"r{k}" for k in range(len(mod))], mod.t_s, mod.origin, mod.destination
        )
    else:
        requests, report = read_requests(
            config.resolve(d.source), graph, begin_s=d.begin_s, end_s=d.end_s,
            snap_max_m=d.snap_max_m, strict=d.strict,
        )  # fmt: skip
        if window_s is not None and not np.any(
            (requests.t_s >= window_s[0]) & (requests.t_s < window_s[1])
        ):
            raise DemandError(
                f"{d.source}: none of its {len(requests.ids)} requests falls in the simulated "
                f"window [{window_s[0]:g}, {window_s[1]:g}) s (sim.begin_s, sim.duration_s)"
            )
    if locations is None:
        # Only once the demand is known to be good: a bad input gets one line on stderr.
        print(f"cosim: note: no locations file beside {net_path}: trip ends are diffuse",
              file=sys.stderr)  # fmt: skip
    return Demand(config, net_path, graph, clusters, trips, requests, report)


def requests_per_epoch(
    requests: Requests, *, begin_s: float, end_s: float, epoch_s: float
) -> np.ndarray:
    """Number of requests in each epoch of [begin_s, end_s)."""
    n = int(np.ceil((end_s - begin_s) / epoch_s))
    k = ((requests.t_s - begin_s) // epoch_s).astype(np.int64)
    return np.bincount(k[(k >= 0) & (k < n)], minlength=n)


def write_demand(demand: Demand, out_dir: str | Path, *, progress: bool = False) -> dict[str, Any]:
    """requests.csv, background.rou.xml.gz, demand.png and demand.json in `out_dir`."""
    from tqdm import tqdm

    from cosim.plots import plot_demand
    from cosim.traffic.background import count_vehicles, routed_background, user_background

    out = ensure_output_dir(out_dir)
    config = demand.config
    with tqdm(total=3, desc="demand", unit="step", disable=not progress) as bar:
        write_requests_csv(out / "requests.csv", demand.requests, demand.graph)
        bar.update()
        bar.set_description("routing background")
        if config.traffic.route_files:  # the user's own: named in demand.json, not copied
            sim = config.sim
            files = user_background(config.traffic.route_files, demand.net_path, window_s=(
                sim.begin_s - config.traffic.warmup_s, sim.begin_s + sim.duration_s + sim.drain_s))
            cached = False
        else:
            routes, cached = routed_background(demand.trips, demand.graph, demand.net_path)
            with atomic_path(out / "background.rou.xml.gz") as tmp:
                shutil.copyfile(routes, tmp)
            files = [routes]
        bar.update()
        bar.set_description("heat map")
        fig, _ = plot_demand(demand.graph, demand.trips)
        with atomic_path(out / "demand.png") as tmp:
            fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
        bar.update()
    d = config.demand
    per_epoch = requests_per_epoch(
        demand.requests, begin_s=d.begin_s, end_s=d.end_s, epoch_s=config.dispatch.epoch_s
    )
    n_background = 0 if config.traffic.route_files else int((~demand.trips.is_mod).sum())
    routed = sum(count_vehicles(f) for f in files)
    summary = {
        "trips": n_background + len(demand.requests),
        "requests": len(demand.requests),
        "requests_per_epoch_mean": round(float(per_epoch.mean()), 3),
        "requests_per_epoch_min": int(per_epoch.min()),
        "requests_per_epoch_max": int(per_epoch.max()),
        "epoch_s": config.dispatch.epoch_s,
        # What SUMO simulates: the routed vehicles at traffic.background_scale.
        "background_vehicles": round(routed * config.traffic.background_scale),
        "background_routed": routed,
        "background_scale": config.traffic.background_scale,
        "source": d.source,
        "seed": d.seed,
        "window_s": [d.begin_s, d.end_s],
        "network": str(demand.net_path),
        "routes_from_cache": cached,
        "background_files": [str(f) for f in files],
    }
    if demand.report is not None:
        summary["request_rows"] = demand.report.rows
        summary["requests_skipped"] = demand.report.skipped
        summary["skipped_rows"] = [
            {"line": line, "reason": why} for line, why in demand.report.problems
        ]
    write_json_atomic(out / "demand.json", summary)
    return summary
