"""Background traffic alone on the Ann Arbor-style network in SUMO meso; one JSON line.

Simulates the default scenario's background traffic from the warm-up start
(17:00) to the end of the dispatch window (17:45) at the configured
`traffic.background_scale`, sampling link speeds every `traffic.speed_sample_s`.
Reports the 30-minute dispatch window (17:15-17:45): mean network speed as a
fraction of free flow (vehicle-weighted), teleports, vehicles inserted, and
wall time / real-time factor. Writes the speed map at 17:30 and the speed time
series to --figures (default results/bench_traffic/).

Usage: python tools/bench_traffic.py [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--figures", type=Path, default=ROOT / "results" / "bench_traffic")
    args = parser.parse_args()

    from cosim._io import atomic_path, ensure_output_dir
    from cosim.config import load_config
    from cosim.demand.build import build_demand
    from cosim.errors import CosimError
    from cosim.plots import plot_speed_map, plot_speed_series
    from cosim.traffic.background import routed_background
    from cosim.traffic.run import run_background

    try:
        config = load_config(None, args.set)
        demand = build_demand(config)
        started = time.perf_counter()
        routes, cached = routed_background(demand.trips, demand.graph, demand.net_path)
        routing_s = time.perf_counter() - started
        window_begin = config.sim.begin_s
        window_end = window_begin + config.sim.duration_s
        begin = window_begin - config.traffic.warmup_s
        snapshot = 17.5 * 3600
        run = run_background(
            config, demand.graph, demand.net_path, routes,
            begin_s=begin, end_s=window_end, snapshot_s=snapshot, progress=True,
        )  # fmt: skip
        out = ensure_output_dir(args.figures)
    except CosimError as exc:
        print(f"bench_traffic: error: {exc}", file=sys.stderr)
        return 2
    fig, _ = plot_speed_map(demand.graph, run.snapshot_ratio, title="speed / free flow at 17:30")
    with atomic_path(out / "speed_map_1730.png") as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
    fig, _ = plot_speed_series(run.sampler.history)
    with atomic_path(out / "speed_series.png") as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
    inserted = run.stats.inserted
    print(
        json.dumps(
            {
                "bench": "traffic",
                "network": str(demand.net_path),
                "background_scale": config.traffic.background_scale,
                "simulated": f"{begin:.0f}-{window_end:.0f} s",
                "sim_s": run.sim_s,
                "wall_s": round(run.wall_s, 2),
                "real_time_factor": round(run.sim_s / run.wall_s, 1),
                "routing_s": round(routing_s, 2),
                "routes_from_cache": cached,
                "vehicles_inserted": inserted,
                "teleports": run.stats.teleports,
                "teleport_share": round(run.stats.teleports / inserted, 5) if inserted else 0.0,
                "speed_ratio_window": round(run.window_speed_ratio(window_begin, window_end), 3),
                "speed_ratio_1730": round(
                    run.window_speed_ratio(snapshot - 300, snapshot + 300), 3
                ),
                "vehicles_running_end": run.sampler.history[-1].vehicles,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
