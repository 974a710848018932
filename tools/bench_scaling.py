"""How the dispatch epoch grows with the fleet on the Ann Arbor city network; a JSON line per size.

Imports ../shared/data/annarbor/annarbor_city.osm.xml.gz (or --input) into a
temporary folder, draws the default demand on it (the default network's
locations, `networks/annarbor/locations.csv`), then:

1. **Epochs.** For each fleet size (default 250, 500, 1000, 2000, 4000, 8000),
   with new requests in proportion (40 per 900 vehicles), `--snapshots`
   synthetic snapshots (`cosim.dispatch.snapshots`, as in bench_dispatch.py)
   dispatched by the `reactive` policy (the KL term adds one cost per trip and
   needs a partition), each size in a fresh process so that its peak memory is
   its own. A line per size: median and p95 seconds, stage medians, trips,
   assigned requests, peak RSS, and the real-time factor of a 30 s epoch
   (30 s / median). Then one line with the growth exponent (least squares of
   log median on log fleet) and the largest fleet whose median epoch stays
   under 30 s (measured, and by the fit).
2. **Runs.** `cosim run`s of `--run-minutes` simulated minutes (no drain) at
   `--run-sizes` (default 500, 1000, 2000) on the same network with the
   default background traffic, the requests scaled with the fleet and the
   background kept as it is. They use dynamic travel times (a predictive run
   would first need a training run of its own). A line per run: wall time,
   real-time factor, dispatch p50 / p95, on time, served, peak RSS.

The log-log figure goes to --figures (default results/bench_scaling/).

Usage: python tools/bench_scaling.py [--sizes 250,500] [--run-sizes 500] [--skip-runs]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import cosim_cli_run, run_fresh

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_INPUT = ROOT.parent / "shared" / "data" / "annarbor" / "annarbor_city.osm.xml.gz"
LOCATIONS = ROOT / "networks" / "annarbor" / "locations.csv"
STAGES = ["searches_s", "rv_s", "rr_s", "trips_s", "ilp_s", "rebalance_s"]
EPOCH_S = 30.0
REQUESTS_PER_VEHICLE = 40 / 900  # new requests per epoch and vehicle (DESIGN.md section 5)


def demand_sets(n_vehicles: int) -> list[str]:
    """Config overrides giving `n_vehicles` taxis their share of requests while the
    background (the trips that are not requests) stays that of the default demand."""
    from cosim.config import DemandConfig, DispatchConfig

    d = DemandConfig()
    background_per_h = d.trips_per_hour * (1 - d.mod_share)
    requests_per_h = REQUESTS_PER_VEHICLE * n_vehicles * 3600 / DispatchConfig().epoch_s
    total = background_per_h + requests_per_h
    return [f"demand.trips_per_hour={total!r}", f"demand.mod_share={requests_per_h / total!r}",
            f"fleet.size={n_vehicles}"]  # fmt: skip


def epochs(net: str, n_vehicles: int, n_snapshots: int, queue: Any) -> None:
    """`n_snapshots` timed epochs (after one untimed, which compiles) at one size."""
    from _bench import peak_rss_mb

    from cosim.config import load_config
    from cosim.demand.build import build_demand
    from cosim.dispatch.policies import make_policy
    from cosim.dispatch.snapshots import synthetic_snapshot
    from cosim.paths import TravelTimeOracle

    config = load_config(None, [f"network.path={net}", f"network.locations={LOCATIONS}"])
    demand = build_demand(config)
    oracle = TravelTimeOracle(demand.graph)
    policy = make_policy("reactive", oracle, config.dispatch)
    n_new = max(1, round(REQUESTS_PER_VEHICLE * n_vehicles))
    records = []
    for seed in range(n_snapshots + 1):
        snap = synthetic_snapshot(oracle, demand.trips.origin, demand.trips.destination,
                                  n_vehicles=n_vehicles, n_new=n_new, seed=seed)  # fmt: skip
        started = time.perf_counter()
        result = policy(snap)
        wall = time.perf_counter() - started
        if seed > 0:
            records.append((wall, result.record))
    walls = np.array([w for w, _ in records])
    median = float(np.median(walls))
    queue.put({
        "part": "epoch", "vehicles": n_vehicles, "new_requests": n_new,
        "links": demand.graph.n_links, "snapshots": len(records),
        "pool_mean": float(np.mean([r.n_pool for _, r in records])),
        "median_s": round(median, 3), "p95_s": round(float(np.percentile(walls, 95)), 3),
        "stage_median_s": {s: round(float(np.median([getattr(r, s) for _, r in records])), 3)
                           for s in STAGES},
        "trips_mean": float(np.mean([r.n_trips for _, r in records])),
        "assigned_mean": float(np.mean([r.n_assigned for _, r in records])),
        "objective_mean": round(float(np.mean([r.objective for _, r in records])), 3),
        "ilp_gap_max": max(r.ilp_gap for _, r in records),
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "real_time_factor": round(EPOCH_S / median, 2),
    })  # fmt: skip


def growth(lines: list[dict[str, Any]]) -> dict[str, Any]:
    """The exponent b of median = a * vehicles^b, and the largest fleet under 30 s."""
    n = np.array([x["vehicles"] for x in lines], dtype=float)
    t = np.array([x["median_s"] for x in lines], dtype=float)
    b, log_a = np.polyfit(np.log(n), np.log(t), 1)
    under = [int(v) for v, s in zip(n, t, strict=True) if s < EPOCH_S]
    return {
        "part": "growth", "exponent": round(float(b), 3), "coefficient_s": float(np.exp(log_a)),
        "largest_measured_under_30s": max(under) if under else None,
        "fit_fleet_at_30s": int(np.exp((np.log(EPOCH_S) - log_a) / b)) if b > 0 else None,
    }  # fmt: skip


def cosim_run(net: str, n_vehicles: int, minutes: float, out: str, queue: Any) -> None:
    """One `cosim run`, from a fresh process so that the peak memory read after it is
    the run's own (its largest process: the command or its simulation child)."""
    sets = [f"network.path={net}", f"network.locations={LOCATIONS}",
            f"sim.duration_s={60.0 * minutes!r}",
            "sim.drain_s=0", "dispatch.travel_times=dynamic", *demand_sets(n_vehicles)]  # fmt: skip
    done, process_s = cosim_cli_run(out, sets)
    if done.returncode != 0:
        queue.put({"part": "run", "vehicles": n_vehicles, "error":
                   f"cosim run failed ({done.returncode}): {done.stderr[-500:]}"})  # fmt: skip
        return
    s = json.loads((Path(out) / "summary.json").read_text())
    queue.put({
        "part": "run", "vehicles": n_vehicles, "minutes": minutes,
        "requests_total": s["requests_total"], "wall_time_s": s["wall_time_s"],
        "sim_time_s": s["sim_time_s"],
        "real_time_factor": round(s["sim_time_s"] / s["wall_time_s"], 2),
        "dispatch_time_p50_s": s["dispatch_time_p50_s"],
        "dispatch_time_p95_s": s["dispatch_time_p95_s"],
        "service_rate": s["service_rate"], "ontime_rate": s["ontime_rate"],
        "process_wall_s": round(process_s, 2),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0, 1),
    })  # fmt: skip


def figure(lines: list[dict[str, Any]], fit: dict[str, Any], path: Path) -> None:
    """Epoch seconds against fleet size, log-log, by stage, with the fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    from cosim._io import atomic_path, ensure_output_dir

    n = np.array([x["vehicles"] for x in lines], dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    ax.plot(n, [x["median_s"] for x in lines], "o-", color="black", label="epoch, median")
    ax.plot(n, [x["p95_s"] for x in lines], "o:", color="grey", label="epoch, p95")
    for stage in STAGES:
        ax.plot(n, [max(x["stage_median_s"][stage], 1e-3) for x in lines], ".--", lw=0.8,
                label=stage.removesuffix("_s"))  # fmt: skip
    grid = np.geomspace(n.min(), n.max(), 50)
    ax.plot(grid, fit["coefficient_s"] * grid ** fit["exponent"], color="tab:red", lw=0.8,
            label=f"fit: vehicles^{fit['exponent']:.2f}")  # fmt: skip
    ax.axhline(EPOCH_S, color="tab:red", ls=":", lw=0.8)
    ax.set(xscale="log", yscale="log", xlabel="vehicles (new requests: 40 per 900)",
           ylabel="seconds", title="dispatch epoch, Ann Arbor city network")  # fmt: skip
    ax.set_xticks(n, [f"{int(v):,}" for v in n])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.legend(fontsize=7, ncol=2)
    ensure_output_dir(path.parent)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--input", type=Path, default=DEFAULT_INPUT)
    parser.add_argument("--sizes", default="250,500,1000,2000,4000,8000")
    parser.add_argument("--snapshots", type=int, default=5)
    parser.add_argument("--run-sizes", default="500,1000,2000")
    parser.add_argument("--run-minutes", type=float, default=10.0)
    parser.add_argument("--skip-runs", action="store_true")
    parser.add_argument("--figures", type=Path, default=ROOT / "results" / "bench_scaling")
    args = parser.parse_args()
    if not args.input.is_file():
        print(f"bench_scaling: error: {args.input}: no such file", file=sys.stderr)
        return 2
    from cosim.network import import_network

    with tempfile.TemporaryDirectory(prefix="bench-scaling-") as tmp:
        import_network(args.input, Path(tmp))
        net = str(Path(tmp) / "network.net.xml.gz")
        lines = []
        for size in (int(x) for x in args.sizes.split(",")):
            line = run_fresh(epochs, net, size, args.snapshots)
            print(json.dumps(line), flush=True)
            lines.append(line)
        if len(lines) >= 2:
            fit = growth(lines)
            print(json.dumps(fit), flush=True)
            figure(lines, fit, args.figures / "epoch_vs_fleet.png")
        if not args.skip_runs:
            for size in (int(x) for x in args.run_sizes.split(",")):
                line = run_fresh(cosim_run, net, size, args.run_minutes,
                                 str(Path(tmp) / f"run-{size}"))  # fmt: skip
                print(json.dumps(line), flush=True)
                if "error" in line:
                    print(f"bench_scaling: error: {line['error']}", file=sys.stderr)
                    return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
