"""`cosim partition`: shortest paths, MDS, DPGMM, regions and the comparison, in that order."""

from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from cosim._io import (
    atomic_path,
    cache_dir,
    ensure_output_dir,
    file_digest,
    write_csv_atomic,
    write_json_atomic,
)
from cosim.config import Config
from cosim.demand.build import load_network, locations_file, network_file
from cosim.demand.locations import build_clusters, read_locations
from cosim.demand.synthetic import DIFFUSE, generate_trips
from cosim.errors import ConfigError, CosimError, NetworkError
from cosim.graph import LinkGraph
from cosim.partition.baselines import fit_baseline
from cosim.partition.dpgmm import DPGMM, repeat_ess_power
from cosim.partition.evaluate import centre_links, construct_regions, score_partition
from cosim.partition.mds import MDS, SweepPoint, dims_sweep, mape, pick_dims, symmetrize
from cosim.paths import TravelTimeOracle

SWEEP_DIMS = [2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 24, 30]
COMPARISON_K = [5, 10, 15, 20, 25, 30, 35, 40, 50]
MAPE_PAIRS = 1_000_000
# Part of every cache key: bump it when a change to the shortest paths, the dims sweep,
# the MDS or the sampler would change what they compute, so that stale caches are not
# read back. 2: eq. 1 at p = 2 evaluated in float64 by its expansion; 3: the sampler's
# kernels round differently (log-determinant by rank-one ratios), so a chain may differ.
CACHE_VERSION = 3


@dataclass
class PartitionResult:
    graph: LinkGraph
    summary: dict[str, Any]
    link_region: NDArray[np.int64]
    centres: NDArray[np.int64]
    sweep: list[dict[str, float]]
    comparison: list[dict[str, Any]]
    per_cluster: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


def _digest(*parts: object) -> str:
    h = hashlib.sha256(f"cosim-partition-{CACHE_VERSION}".encode())
    for part in parts:
        h.update(repr(part).encode())
    return h.hexdigest()[:20]


def _cached(path: Path, compute: Any) -> NDArray[Any]:
    """np.load(path) if it exists, else compute() and save it atomically."""
    if path.exists():
        return np.load(path)
    value = compute()
    with atomic_path(path) as tmp, open(tmp, "wb") as stream:
        np.save(stream, value)
    return value


def run_partition(
    config: Config,
    *,
    network: Path | None = None,
    progress: bool = False,
    comparison_k: Sequence[int] = COMPARISON_K,
    chains: int = 1,
) -> PartitionResult:
    """The whole partition pipeline; it writes only its caches (see `write_partition`).

    The baselines are fitted for every k of `comparison_k` below a tenth of the
    points, and always at the DPGMM's K. With `chains` > 1, that many chains from
    different seeds are run on the same trip ends (the extra ones in other
    processes, beside the first) and reported under "chains"; the regions are
    always the first chain's, the one `partition.seed` runs.
    """
    if chains < 1:
        raise ConfigError(f"chains = {chains}: need at least one chain")
    seconds: dict[str, float] = {}
    net_path = network or network_file(config)
    graph = load_network(net_path)
    part = config.partition
    check_partition_input(config, graph, net_path)
    # Drawn before the progress bar starts, so that a demand that cannot be drawn is one
    # clear line on stderr (the sample has its own random stream: the order is free).
    point_links, labels_true = _trip_ends(config, graph)
    cache = cache_dir() / "partition"
    net_key = file_digest(net_path)
    stages = ["shortest paths", "dims sweep", "MDS", "DPGMM", "regions", "comparison"]
    bar = tqdm(total=len(stages), desc="partition", unit="stage", disable=not progress)

    def stage(name: str) -> float:
        bar.set_description(name)
        return time.perf_counter()

    t = stage("shortest paths")
    distances = _distances(graph, net_path, net_key, cache)
    seconds["shortest_paths"] = time.perf_counter() - t
    bar.update()

    t = stage("dims sweep")
    sweep_n = min(part.sweep_links, graph.n_links)
    sweep_dims = [m for m in SWEEP_DIMS if m < sweep_n - 1]
    sweep_key = _digest(net_key, part.p, sweep_n, sweep_dims, part.seed)
    sweep_arr = _cached(
        cache / f"{sweep_key}.sweep.npy",
        lambda: np.array([[pt.dims, pt.mape] for pt in dims_sweep(
            distances, sweep_dims, p=part.p, sample_links=sweep_n, random_state=part.seed)]),
    )  # fmt: skip
    sweep = [{"dims": int(d), "mape": float(m)} for d, m in sweep_arr]
    seconds["dims_sweep"] = time.perf_counter() - t
    bar.update()

    t = stage("MDS")
    embedding = _embedding(distances, net_key, cache, part)
    mds_mape, pairs = mape(distances, embedding, max_pairs=MAPE_PAIRS, random_state=part.seed)
    seconds["mds"] = time.perf_counter() - t
    bar.update()

    t = stage("DPGMM")
    model, chain_reports = _fit_chains(part, embedding[point_links], chains)
    seconds["dpgmm"] = time.perf_counter() - t
    bar.update()

    t = stage("regions")
    travel = TravelTimeOracle(graph)
    link_region, used, centres = _regions(model, embedding, part, travel, point_links)
    seconds["regions"] = time.perf_counter() - t
    bar.update()

    t = stage("comparison")
    dp_score = score_partition(travel, point_links, link_region, centres)
    k_dp = int(used.size)
    comparison: list[dict[str, Any]] = [
        {"method": "dpgmm", "space": "mds", "k": k_dp, "status": "ok",
         "mean_tt_to_center_s": dp_score.mean_tt_to_center_s,
         "std_cluster_tt_s": dp_score.std_cluster_tt_s}
    ]  # fmt: skip
    per_cluster = {"dpgmm/mds": dp_score.per_cluster_s}
    cartesian = graph.midpoints_m
    spaces = {"mds": embedding, "cartesian": cartesian}
    ks = sorted({k for k in comparison_k if k < point_links.size // 10} | {k_dp})
    # One BLAS thread for the baselines, as for the DPGMM: on a busy machine one EM fit
    # at k = 38 on 8,000 x 18 points took 8-32 s on OpenBLAS's two threads, 0.6 s on one.
    with threadpool_limits(limits=1, user_api="blas"):
        rows, baseline_clusters, same_construction = _baselines(
            part, travel, point_links, spaces, ks, k_dp=k_dp)
    comparison += rows
    per_cluster |= baseline_clusters
    seconds["comparison"] = time.perf_counter() - t
    bar.update()
    bar.close()

    located = labels_true != DIFFUSE
    summary = {
        "n_links": graph.n_links,
        "network": str(net_path),
        "points": int(point_links.size),
        "mds": {
            "p": part.p, "dims": part.dims, "mape": mds_mape, "mape_pairs": pairs,
            "per_dims": sweep, "sweep_links": min(part.sweep_links, graph.n_links),
            "dims_where_mape_stops_improving": pick_dims(
                [SweepPoint(int(row["dims"]), row["mape"], 0.0) for row in sweep]
            ),
        },
        "dpgmm": {
            "n_clusters": k_dp, "components": model.n_clusters_, "sweeps": part.sweeps,
            "split_merge": part.split_merge,
            "seconds": round(seconds["dpgmm"], 2), "alpha": part.alpha,
            "cov_shrink": part.cov_shrink, "min_region_points": part.min_region_points,
            "coarsening": part.coarsening, "likelihood_power": model.likelihood_power,
            "learn_hyper": part.learn_hyper, "link_rule": part.link_rule, "centre": part.centre,
            "repeats": part.repeats, "background": part.background,
            # Components of at least min_region_points trip ends that made no region,
            # being broader than the whole sample.
            "background_components": int(np.count_nonzero(
                (model.counts_ >= part.min_region_points)
                & ~region_components(model, embedding[point_links], part))),
            "posterior_k": posterior_k(model.trace_),
            "chains": chain_reports,
            "split_merge_accepted": model.split_merge_accepted_,
            "trace": model.trace_,
            # Agreement with the locations the trip ends were drawn from (diffuse ends left
            # out; None without two named locations to tell apart).
            "ari_vs_locations": _ari(labels_true[located], model.labels_[located]),
            # The same for the regions the trip ends' links fall in (the link rule's work).
            "ari_regions_vs_locations": _ari(labels_true[located],
                                             link_region[point_links][located]),
        },
        "comparison": comparison,
        # The baselines at K under the DPGMM's centre and link rule (empty when those
        # are the baselines' own: centres nearest the mean, each method's own links).
        "comparison_same_construction": same_construction,
        "seconds": {k: round(v, 2) for k, v in seconds.items()},
    }  # fmt: skip
    return PartitionResult(
        graph, summary, link_region, centres, sweep, comparison, per_cluster, seconds
    )


def _baselines(
    part: Any, travel: TravelTimeOracle, point_links: NDArray[np.int64],
    spaces: dict[str, NDArray[np.float64]], ks: Sequence[int], *, k_dp: int,
) -> tuple[list[dict[str, Any]], dict[str, NDArray[np.float64]], list[dict[str, Any]]]:
    """The baselines' comparison rows at each k, their per-cluster times at the DPGMM's
    K, and their rows at K under the DPGMM's centre and link rule (`_paper_table`)."""
    # A construction beyond the baselines' own (medoid centres, the travel-time rule) is
    # also given to them at the DPGMM's K, so that the margin it earns is not the mixture's.
    constructed = part.centre != "mean" or part.link_rule != "predictive"
    rows: list[dict[str, Any]] = []
    per_cluster: dict[str, NDArray[np.float64]] = {}
    same_construction: list[dict[str, Any]] = []
    for k in ks:
        for method, space in (("gmm", "mds"), ("kmeans", "cartesian"), ("gmm", "cartesian")):
            coords = spaces[space]
            fit = fit_baseline(method, coords[point_links], coords, k, random_state=part.seed)
            row: dict[str, Any] = {"method": method, "space": space, "k": k, "status": fit.status,
                                   "mean_tt_to_center_s": None, "std_cluster_tt_s": None}
            rows.append(row)
            if fit.status != "ok":
                continue
            score = score_partition(travel, point_links, fit.link_region, fit.centres)
            row |= {"mean_tt_to_center_s": score.mean_tt_to_center_s,
                    "std_cluster_tt_s": score.std_cluster_tt_s}  # fmt: skip
            if k != k_dp:
                continue
            per_cluster[f"{method}/{space}"] = score.per_cluster_s
            if constructed and (method, space) != ("gmm", "cartesian"):
                regions_k, centres_k = construct_regions(
                    travel, point_links, fit.link_region, fit.centres,
                    centre=part.centre, link_rule=part.link_rule)  # fmt: skip
                built = score_partition(travel, point_links, regions_k, centres_k)
                same_construction.append(
                    {"method": method, "space": space, "k": k, "status": "ok",
                     "mean_tt_to_center_s": built.mean_tt_to_center_s,
                     "std_cluster_tt_s": built.std_cluster_tt_s})  # fmt: skip
    return rows, per_cluster, same_construction


def check_partition_input(config: Config, graph: LinkGraph, net_path: Path) -> None:
    """ConfigError for partition settings the network cannot carry (before any work)."""
    part = config.partition
    if graph.n_links <= part.dims:
        raise ConfigError(
            f"partition.dims = {part.dims} needs a network of more than {part.dims} links; "
            f"{net_path} has {graph.n_links}"
        )
    least = SWEEP_DIMS[0] + 2  # the sweep embeds in dims < its links - 1
    if part.sweep_links < least:
        raise ConfigError(
            f"partition.sweep_links = {part.sweep_links}: the dims sweep needs at least {least}"
        )
    if graph.n_links < least:
        raise NetworkError(
            f"{net_path}: {graph.n_links} links are too few to partition (at least {least})"
        )


def _ari(truth: NDArray[Any], labels: NDArray[Any]) -> float | None:
    """Adjusted Rand index of `labels` against `truth`; None where `truth` holds fewer
    than two locations (the index is then 1 or 0 whatever the labels, so it says nothing)."""
    from sklearn.metrics import adjusted_rand_score

    if np.unique(truth).size < 2:
        return None
    return float(adjusted_rand_score(truth, labels))


def _distances(graph: LinkGraph, net_path: Path, net_key: str, cache: Path) -> NDArray[Any]:
    """Symmetrized shortest paths on the eq. 5 graph (cached)."""
    oracle_eq5 = TravelTimeOracle(graph, weighting="capacity")
    raw = _cached(
        cache / f"{_digest(net_key, 'eq5')}.apsp.npy", lambda: oracle_eq5.all_pairs(processes=None)
    )
    try:
        return symmetrize(raw)
    except ValueError as exc:
        raise NetworkError(f"{net_path}: {exc}") from exc


def _embedding(distances: NDArray[Any], net_key: str, cache: Path, part: Any) -> NDArray[Any]:
    return _cached(
        cache / f"{_digest(net_key, part.dims, part.p)}.mds.npy",
        lambda: MDS(part.dims, p=part.p).fit(distances).embedding_,
    )


def _fit_dpgmm(part: Any, points: NDArray[np.float64], *, seed: int | None = None) -> DPGMM:
    """The DPGMM of `partition` settings on the trip ends' coordinates (the chain from
    `seed`, by default `partition.seed`)."""
    zeta = repeat_ess_power(points) if part.coarsening == "ess" else 1.0
    return DPGMM(
        alpha=part.alpha, cov_shrink=part.cov_shrink, n_sweeps=part.sweeps,
        split_merge=part.split_merge, random_state=part.seed if seed is None else seed,
        sample_alpha=part.learn_hyper,
        sample_scale=part.learn_hyper, likelihood_power=zeta, init=part.init,
        group_repeats=part.repeats == "together",
    ).fit(points)  # fmt: skip


def chain_seeds(seed: int, chains: int) -> list[int]:
    """The chains' seeds: `seed` first (the chain a single run makes), then seeds drawn
    from (seed, j), so that no two partition seeds share a chain."""
    return [seed] + [int(np.random.SeedSequence([seed, j]).generate_state(1)[0])
                     for j in range(1, chains)]  # fmt: skip


def _chain_report(model: DPGMM, seed: int, min_region_points: int) -> dict[str, Any]:
    """What one chain says of K: its components at the last sweep, and those of them
    large enough to be regions (`_regions` may still drop one without links), its log
    joint density there, and its posterior over the components."""
    return {
        "seed": seed, "components": model.n_clusters_,
        "large_components": int(np.count_nonzero(model.counts_ >= min_region_points)),
        "log_joint": float(model.trace_[-1]["log_joint"]),
        "posterior_k": posterior_k(model.trace_),
    }  # fmt: skip


def _other_chain(part: Any, points: NDArray[np.float64], seed: int) -> dict[str, Any]:
    """`_chain_report` of the chain from `seed` (in a worker process)."""
    return _chain_report(_fit_dpgmm(part, points, seed=seed), seed, part.min_region_points)


def _fit_chains(part: Any, points: NDArray[np.float64], chains: int
                ) -> tuple[DPGMM, list[dict[str, Any]]]:  # fmt: skip
    """The first chain's model, and every chain's report: the other chains run in
    worker processes while this one runs the first (each chain is one core's work)."""
    seeds = chain_seeds(part.seed, chains)
    if chains == 1:
        model = _fit_dpgmm(part, points)
        return model, [_chain_report(model, part.seed, part.min_region_points)]
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    workers = min(chains - 1, max(1, (os.cpu_count() or 1) - 1))
    # spawn, not fork: the parent may hold numba's and BLAS's threads.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        others = [pool.submit(_other_chain, part, points, s) for s in seeds[1:]]
        model = _fit_dpgmm(part, points)
        reports = [_chain_report(model, part.seed, part.min_region_points)]
        reports += [f.result() for f in others]
    return model, reports


def posterior_k(trace: Sequence[dict[str, float]]) -> dict[str, float]:
    """The share of the chain's second half at each number of components."""
    tail = [int(row["K"]) for row in trace[len(trace) // 2:]]
    values, counts = np.unique(tail, return_counts=True)
    return {str(int(v)): round(float(c) / len(tail), 4) for v, c in zip(values, counts,
                                                                         strict=True)}


def _regions(
    model: DPGMM, embedding: NDArray[Any], part: Any, travel: TravelTimeOracle,
    point_links: NDArray[np.int64],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Every link's region (0..K-1), the components that became regions, and each
    region's centre link (`point_links`: the trip ends' links, for the medoid)."""
    log_pred = model.log_predictive(embedding)
    big = region_components(model, embedding[point_links], part)
    link_region = np.argmax(np.where(big, log_pred, -np.inf), axis=1)
    used = np.unique(link_region)
    link_region = np.searchsorted(used, link_region)  # regions without links are dropped
    centres = centre_links(embedding, model.means_[used], link_region)
    # The centres stand for their regions' trip ends: the medoid is where they meet
    # soonest, and the travel-time rule gives each link the centre it reaches soonest.
    link_region, centres = construct_regions(travel, point_links, link_region, centres,
                                             centre=part.centre, link_rule=part.link_rule)
    return link_region, used, centres


def region_components(model: DPGMM, points: NDArray[np.float64], part: Any) -> NDArray[np.bool_]:
    """Which components become regions: those of at least `partition.min_region_points`
    trip ends, less the broad ones (`broad_components`) where `partition.background` is
    "drop" and some other component is left; at least the largest one."""
    # A component holding a handful of outlying trip ends would claim links as a region of
    # its own and count towards K; such components take no part in the region assignment.
    big = model.counts_ >= part.min_region_points
    if part.background == "drop":
        placed = big & ~broad_components(points, model.labels_, model.n_clusters_)
        big = placed if placed.any() else big
    if not big.any():
        big = model.counts_ == model.counts_.max()
    return big


def broad_components(points: NDArray[np.float64], labels: NDArray[np.int64],
                     n_components: int) -> NDArray[np.bool_]:  # fmt: skip
    """Components whose points spread wider than all the points together: the
    determinant of their sample covariance is at least that of the whole sample.
    Such a component holds the diffuse trip ends, and its centre is nowhere in
    particular (on the default network at partition.seed 0: 862 trip ends, 65% diffuse)."""
    d = points.shape[1]
    broad = np.zeros(n_components, dtype=bool)
    whole_sign, whole = np.linalg.slogdet(np.cov(points, rowvar=False))
    # In a subspace (or a determinant rounded below 0) no part can be wider than the whole.
    if points.shape[0] <= d or whole_sign <= 0:
        return broad
    for k in range(n_components):
        members = points[labels == k]
        if members.shape[0] > d:  # fewer points than d + 1 have a singular covariance
            sign, logdet = np.linalg.slogdet(np.cov(members, rowvar=False))
            broad[k] = sign > 0 and logdet >= whole
    return broad


def link_regions(
    config: Config, net_path: Path, graph: LinkGraph, *, progress: bool = False
) -> NDArray[np.int64]:
    """The DPGMM regions of every link, as `cosim partition` makes them (cached)."""
    cache = cache_dir() / "partition"
    net_key = file_digest(net_path)
    part = config.partition
    hashed = config.hashed_dict()  # a key added at its old value leaves the cache key as it was
    key = _digest(net_key, hashed["partition"], hashed["demand"], "regions")
    path = cache / f"{key}.regions.npy"
    if path.exists():
        return np.load(path)
    check_partition_input(config, graph, net_path)
    bar = tqdm(total=3, desc="regions: shortest paths", unit="stage", disable=not progress)
    distances = _distances(graph, net_path, net_key, cache)
    bar.update()
    bar.set_description("regions: MDS")
    embedding = _embedding(distances, net_key, cache, part)
    bar.update()
    bar.set_description("regions: DPGMM")
    point_links, _ = _trip_ends(config, graph)
    model = _fit_dpgmm(part, embedding[point_links])
    regions, _, _ = _regions(model, embedding, part, TravelTimeOracle(graph), point_links)
    bar.update()
    bar.close()
    return _cached(path, lambda: regions.astype(np.int64))


def _trip_ends(config: Config, graph: LinkGraph) -> tuple[NDArray[np.int64], NDArray[np.str_]]:
    """A random sample of `partition.points` trip ends of the scenario's demand, with labels."""
    locations = locations_file(config, Path(graph.source))
    clusters = [] if locations is None else build_clusters(graph, read_locations(locations, graph))
    trips = generate_trips(graph, clusters, config.demand)
    links = np.concatenate([trips.origin, trips.destination])
    labels = np.concatenate([trips.origin_label, trips.destination_label])
    if links.size < 2:
        raise CosimError("the demand has no trip ends to partition")
    rng = np.random.default_rng(config.partition.seed)
    pick = rng.choice(links.size, size=min(config.partition.points, links.size), replace=False)
    return links[pick], labels[pick]


def write_partition(result: PartitionResult, out_dir: str | Path) -> None:
    """partition.json, regions.csv and the figures into `out_dir`."""
    from cosim import plots

    out = ensure_output_dir(out_dir)
    write_csv_atomic(
        out / "regions.csv", ["link_id", "region"],
        ([lid, int(region)] for lid, region in zip(result.graph.link_ids, result.link_region,
                                                    strict=True)),
    )  # fmt: skip
    write_json_atomic(out / "partition.json", result.summary)
    figures = ensure_output_dir(out / "figures")
    drawings = {
        "mape_vs_dims.png": plots.plot_mape_dims(result.sweep, chosen=result.summary["mds"]["dims"],
                                                 mape_full=result.summary["mds"]["mape"]),
        "partition_map.png": plots.plot_partition(result.graph, result.link_region, result.centres),
        "tt_to_centre_vs_k.png": plots.plot_tt_vs_k(result.comparison),
        "cluster_tt_hist.png": plots.plot_cluster_tt_hist(result.per_cluster),
    }  # fmt: skip
    for name, (fig, _) in drawings.items():
        with atomic_path(figures / name) as tmp:
            fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
