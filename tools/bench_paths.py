"""All-pairs shortest travel times on the Ann Arbor city network; prints one JSON line.

Imports ../shared/data/annarbor/annarbor_city.osm.xml.gz (or --input), then in
two fresh processes times `TravelTimeOracle.all_pairs` (float32 chunks on a
process pool) and the peer, one plain single-process
`scipy.sparse.csgraph.dijkstra` over the same CSR matrix. Peak memory is the
largest resident set of the process and of its pool workers.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _bench import peak_rss_mb, run_fresh

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_INPUT = ROOT.parent / "shared" / "data" / "annarbor" / "annarbor_city.osm.xml.gz"
SAMPLE_STEP = 97  # every 97th row is compared between ours and the peer


def _ours(net: str, processes: int, queue: mp.Queue) -> None:
    from cosim.graph import load_link_graph
    from cosim.paths import TravelTimeOracle

    oracle = TravelTimeOracle(load_link_graph(net))
    start = time.perf_counter()
    matrix = oracle.all_pairs(processes=processes)
    seconds = time.perf_counter() - start
    sample = matrix[::SAMPLE_STEP]
    queue.put({"seconds": seconds, "peak_rss_mb": peak_rss_mb(), "sample": sample})


def _peer(net: str, queue: mp.Queue) -> None:
    from scipy.sparse.csgraph import dijkstra

    from cosim.graph import load_link_graph

    graph = load_link_graph(net)
    matrix = graph.csr(graph.travel_time_weights())
    start = time.perf_counter()
    full = dijkstra(matrix, directed=True)
    seconds = time.perf_counter() - start
    sample = full[::SAMPLE_STEP]
    queue.put({"seconds": seconds, "peak_rss_mb": peak_rss_mb(), "sample": sample})


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--input", type=Path, default=DEFAULT_INPUT)
    parser.add_argument("--processes", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    if not args.input.exists():
        print(f"bench_paths: error: {args.input}: no such file", file=sys.stderr)
        return 2

    from cosim.graph import load_link_graph
    from cosim.network import import_network

    with tempfile.TemporaryDirectory(prefix="bench-paths-") as tmp:
        start = time.perf_counter()
        summary = import_network(args.input, tmp)
        import_s = time.perf_counter() - start
        net = str(Path(tmp) / "network.net.xml.gz")
        graph = load_link_graph(net)
        ours = run_fresh(_ours, net, args.processes)
        peer = run_fresh(_peer, net)
    finite = np.isfinite(peer["sample"])
    agree = bool(np.array_equal(finite, np.isfinite(ours["sample"]))) and bool(
        np.allclose(ours["sample"][finite], peer["sample"][finite], rtol=1e-6)
    )
    print(
        json.dumps(
            {
                "bench": "paths",
                "network": str(args.input.name),
                "links": graph.n_links,
                "movements": graph.n_arcs,
                "import_s": round(import_s, 2),
                "import_links": summary["n_links"],
                "processes": args.processes,
                "seconds": round(ours["seconds"], 2),
                "peak_rss_mb": round(ours["peak_rss_mb"], 1),
                "result_dtype": "float32",
                "peer": "scipy.sparse.csgraph.dijkstra, 1 process, float64",
                "peer_seconds": round(peer["seconds"], 2),
                "peer_peak_rss_mb": round(peer["peak_rss_mb"], 1),
                "speedup_vs_peer": round(peer["seconds"] / ours["seconds"], 2),
                "memory_ratio_vs_peer": round(ours["peak_rss_mb"] / peer["peak_rss_mb"], 2),
                "agrees_with_peer": agree,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
