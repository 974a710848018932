"""Partition of the Ann Arbor city network; prints one JSON line.

Imports ../shared/data/annarbor/annarbor_city.osm.xml.gz (or --input), draws
the default demand on it (locations of interest by lon/lat from
networks/annarbor/locations.csv) and, each in a fresh process so that peak
memory is its own, runs:
- ours: all-pairs on the eq. 5 graph, MDS at partition.dims, DPGMM on the
  trip ends (no caches);
- scikit-learn's metric SMACOF on the same distances, same dims, from the
  same classical start;
- scikit-learn's BayesianGaussianMixture with a Dirichlet-process prior on
  the same points (n_components = twice our K, as a truncation).

Usage: python tools/bench_partition.py [--input OSM] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _bench import peak_rss_mb, run_fresh

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_INPUT = ROOT.parent / "shared" / "data" / "annarbor" / "annarbor_city.osm.xml.gz"
LOCATIONS = ROOT / "networks" / "annarbor" / "locations.csv"


def _setup(net: str, overrides: list[str]) -> tuple[Any, Any, Any]:
    import numpy as np

    from cosim.config import load_config
    from cosim.graph import load_link_graph
    from cosim.partition.pipeline import _trip_ends
    from cosim.paths import TravelTimeOracle

    config = load_config(None, [f"network.locations={LOCATIONS}", *overrides])
    graph = load_link_graph(net)
    points, _ = _trip_ends(config, graph)
    return config, TravelTimeOracle(graph, weighting="capacity"), np.asarray(points)


def _ours(net: str, overrides: list[str], queue: mp.Queue) -> None:
    from cosim.partition.mds import MDS, mape, symmetrize
    from cosim.partition.pipeline import _fit_dpgmm, region_components

    config, oracle, points = _setup(net, overrides)
    part = config.partition
    seconds = {}
    t = time.perf_counter()
    distances = symmetrize(oracle.all_pairs(processes=None))
    seconds["shortest_paths"] = time.perf_counter() - t
    t = time.perf_counter()
    mds = MDS(part.dims, p=part.p).fit(distances)
    seconds["mds"] = time.perf_counter() - t
    t = time.perf_counter()
    model = _fit_dpgmm(part, mds.embedding_[points])  # as `cosim partition` fits it
    seconds["dpgmm"] = time.perf_counter() - t
    queue.put({
        "seconds": seconds, "peak_rss_mb": peak_rss_mb(),
        "mape": mape(distances, mds.embedding_)[0], "dims": part.dims,
        "likelihood_power": model.likelihood_power,
        # K as `cosim partition` counts regions: components with enough trip ends, less
        # a broad one (before a region may still lose its links to the link rule).
        "k": int(region_components(model, mds.embedding_[points], part).sum()),
        "components": model.n_clusters_,
        "fitted_points": mds.embedding_[points],
    })  # fmt: skip


def _smacof(net: str, overrides: list[str], queue: mp.Queue) -> None:
    from sklearn.manifold import smacof

    from cosim.partition.mds import classical_mds, mape, symmetrize

    config, oracle, _ = _setup(net, overrides)
    distances = symmetrize(oracle.all_pairs(processes=None)).astype("float64")
    start = classical_mds(distances, config.partition.dims)
    t = time.perf_counter()
    embedding, _ = smacof(distances, metric=True, n_components=config.partition.dims, init=start,
                          n_init=1, random_state=0)  # fmt: skip
    queue.put({"seconds": time.perf_counter() - t, "peak_rss_mb": peak_rss_mb(),
               "mape": mape(distances, embedding)[0]})  # fmt: skip


def _bgm(points: Any, k: int, queue: mp.Queue) -> None:
    import numpy as np
    from sklearn.mixture import BayesianGaussianMixture

    t = time.perf_counter()
    model = BayesianGaussianMixture(
        n_components=2 * k, weight_concentration_prior_type="dirichlet_process", random_state=0
    ).fit(points)
    used = int(np.unique(model.predict(points)).size)
    queue.put({"seconds": time.perf_counter() - t, "peak_rss_mb": peak_rss_mb(), "k": used})


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--input", type=Path, default=DEFAULT_INPUT)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    if not args.input.exists():
        print(f"bench_partition: error: {args.input}: no such file", file=sys.stderr)
        return 2
    from cosim.network import import_network

    with tempfile.TemporaryDirectory(prefix="bench-partition-") as tmp:
        summary = import_network(args.input, tmp)
        net = str(Path(tmp) / "network.net.xml.gz")
        ours = run_fresh(_ours, net, args.set)
        peer_mds = run_fresh(_smacof, net, args.set)
        # The mixture peer gets the points our DPGMM was fitted on, in our embedding.
        peer_mix = run_fresh(_bgm, ours["fitted_points"], ours["k"])
    total = sum(ours["seconds"].values())
    print(json.dumps({
        "bench": "partition", "network": args.input.name, "links": summary["n_links"],
        "seconds": {k: round(v, 2) for k, v in ours["seconds"].items()}, "total_s": round(total, 2),
        "peak_rss_mb": round(ours["peak_rss_mb"], 1), "dims": ours["dims"],
        "mape": round(ours["mape"], 4), "k": ours["k"], "components": ours["components"],
        "likelihood_power": round(ours["likelihood_power"], 4),
        "peer_smacof_s": round(peer_mds["seconds"], 2),
        "peer_smacof_mape": round(peer_mds["mape"], 4),
        "peer_smacof_peak_rss_mb": round(peer_mds["peak_rss_mb"], 1),
        "mds_speedup_vs_smacof": round(peer_mds["seconds"] / ours["seconds"]["mds"], 2),
        "peer_bgm_s": round(peer_mix["seconds"], 2), "peer_bgm_k": peer_mix["k"],
        "dpgmm_speedup_vs_bgm": round(peer_mix["seconds"] / ours["seconds"]["dpgmm"], 2),
    }))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
