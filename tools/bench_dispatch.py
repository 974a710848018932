"""One dispatch epoch on synthetic snapshots of the Ann Arbor-style network; one JSON line per size.

Snapshots (`cosim.dispatch.snapshots`): vehicles on links drawn from the
default demand's trip origins, 40% of them carrying 1-3 passengers, the new
requests plus half as many carried over from earlier epochs, capacity 4, max
wait 120 s, max delay 240 s. Sizes: 900 vehicles / 40 new requests and 3000 /
400 (DESIGN.md section 5). A first, untimed epoch compiles the numba kernels.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from cosim.config import load_config
from cosim.demand.locations import build_clusters, read_locations
from cosim.demand.synthetic import generate_trips
from cosim.dispatch.policies import make_policy
from cosim.dispatch.snapshots import synthetic_snapshot
from cosim.graph import load_link_graph
from cosim.paths import TravelTimeOracle

ROOT = Path(__file__).resolve().parents[1]
NET = ROOT / "networks" / "annarbor"
SIZES = [(900, 40), (3000, 400)]
STAGES = ["searches_s", "rv_s", "rr_s", "trips_s", "ilp_s", "rebalance_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--snapshots", type=int, default=10)
    parser.add_argument("--sizes", default=",".join(f"{v}/{r}" for v, r in SIZES),
                        help="vehicles/new requests, comma-separated")  # fmt: skip
    args = parser.parse_args()
    config = load_config()
    graph = load_link_graph(NET / "network.net.xml.gz")
    oracle = TravelTimeOracle(graph)
    clusters = build_clusters(graph, read_locations(NET / "locations.csv", graph))
    trips = generate_trips(graph, clusters, config.demand)
    policy = make_policy("reactive", oracle, config.dispatch)
    for size in args.sizes.split(","):
        n_veh, n_new = (int(x) for x in size.split("/"))
        records = []
        for seed in range(args.snapshots + 1):
            snap = synthetic_snapshot(oracle, trips.origin, trips.destination,
                                      n_vehicles=n_veh, n_new=n_new, seed=seed)  # fmt: skip
            start = time.perf_counter()
            result = policy(snap)
            wall = time.perf_counter() - start
            if seed > 0:  # seed 0 warms up the compiled kernels
                records.append((wall, result.record))
        walls = np.array([w for w, _ in records])
        line = {
            "vehicles": n_veh, "new_requests": n_new, "snapshots": len(records),
            "pool_mean": float(np.mean([r.n_pool for _, r in records])),
            "median_s": round(float(np.median(walls)), 3),
            "p95_s": round(float(np.percentile(walls, 95)), 3),
            "stage_median_s": {s: round(float(np.median([getattr(r, s) for _, r in records])), 3)
                               for s in STAGES},
            "searches_mean": float(np.mean([r.n_searches for _, r in records])),
            "rv_edges_mean": float(np.mean([r.n_rv_edges for _, r in records])),
            "trips_mean": float(np.mean([r.n_trips for _, r in records])),
            "assigned_mean": float(np.mean([r.n_assigned for _, r in records])),
            # The ILP's objective per snapshot: a faster epoch must find the same optimum.
            "objective_mean": round(float(np.mean([r.objective for _, r in records])), 3),
            "rebalanced_mean": float(np.mean([r.n_rebalanced for _, r in records])),
            "ilp_gap_max": max(r.ilp_gap for _, r in records),
            # DESIGN.md section 5.
            "target_median_s": 0.4 if n_veh <= 900 else 3.0,
            "target_p95_s": 1.0 if n_veh <= 900 else 5.0,
        }  # fmt: skip
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
