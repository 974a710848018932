"""The default co-simulation against SUMO's greedyShared dispatcher; one JSON line per run.

Runs, each as `cosim run` in a fresh process: the default scenario (DESIGN.md
section 3: dpgmm policy, the default travel-time mode, 30 simulated minutes and
the drain; a predictive run's training run is cached and, if absent, runs first
and counts in `process_wall_s` only), then ours
and SUMO's greedyShared on the same scenario over a shorter horizon
(`--peer-duration-s`, default 600 s), since SUMO's dispatchers are slow at
this scale (DESIGN.md 4b). The peer line carries the wall-time ratio against
ours over the same horizon.

After the default run, its floor (issue 14): SUMO meso on the same traffic
with no dispatching, in a fresh process. The same background routes, scale
and seed from the same start (the warm-up included) to the run's end, and each
taxi as a plain car under its name in the run, on a fixed route, the links the
run's taxi drove (traversals.csv.gz), from the moment it left its first link
(`fleet_routes`): identical runs have identical floors. The link states
are read every epoch, as the co-simulation reads them. Its line carries the
default run's wall time over the floor's. With `--repeat N` the default run and
its floor run N times, each pair one after the other, and a last line carries
the N ratios and their median: this machine's speed drifts (the floor alone has
taken 8.7 to 23.4 s), and a pair run close together shares most of a drift. It
also carries the fastest default run over the fastest floor (`min_over_min`):
a slow spell only adds time, so each minimum is the run least slowed, and slow
spells have slowed the floor, SUMO alone, more than the default run.

Each default line also carries the run's time inside SUMO's own calls (start,
steps, link-state readings: `sumo_wall_s`, from its `ended` event) and its wall
time over that (`wall_over_own_sumo`). Both are timed in the same moments, so
the machine's drift moves that share little (within 7% in each batch of five,
where the ratio to the floor spanned a factor of 1.6 or more). It is not the
ratio to the floor: SUMO's steps in the run carry the fleet as well. Each floor line carries
the floor over the run's SUMO time (`floor_over_run_sumo`): where it moves from
pair to pair, the two runs met the machine at different speeds.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import cosim_cli_run, run_fresh

from cosim.events import Ended, read_events

KEYS = ["wall_time_s", "sim_time_s", "dispatch_time_p50_s", "dispatch_time_p95_s",
        "service_rate", "ontime_rate", "wait_mean_s", "distance_per_served_km",
        "requests_total", "requests_served", "requests_unfinished"]  # fmt: skip


def run(label: str, out: Path, sets: list[str]) -> dict[str, Any]:
    done, process_s = cosim_cli_run(out, sets)
    if done.returncode != 0:
        raise SystemExit(f"{label}: cosim run failed ({done.returncode}): {done.stderr[-500:]}")
    summary = json.loads((out / "summary.json").read_text())
    line = {"run": label, "policy": summary["policy"], "travel_times": summary["travel_times"]}
    line |= {k: summary.get(k) for k in KEYS}
    line["real_time_factor"] = round(summary["sim_time_s"] / summary["wall_time_s"], 2)
    # The whole command, interpreter start-up and the supervised child included.
    line["process_wall_s"] = round(process_s, 2)
    line["process_real_time_factor"] = round(summary["sim_time_s"] / process_s, 2)
    ended = next((e for e in read_events(out / "events.jsonl") if isinstance(e, Ended)), None)
    sumo_s = ended.sumo_wall_s if ended is not None else float("nan")
    # Timed in the same moments as the rest of the run, so a drift of the machine's speed
    # moves the share little (it moves the ratio to the floor, a run of its own, more).
    line["sumo_wall_s"] = round(sumo_s, 2)
    line["wall_over_own_sumo"] = round(summary["wall_time_s"] / sumo_s, 2)
    return line


def fleet_routes(out: Path, config: Any, link_ids: list[str]) -> list[tuple[str, list[str], float]]:
    """Each taxi of the run in `out` as the floor adds it: its name in the run, the links
    it drove (traversals.csv.gz) and the time it left its first link, by taxi number.

    Each taxi keeps its name and number in the run (`fleet_ids`). Numbered as first met
    in the file, whose row order varies between runs with the same rows, the taxis were
    named anew each time, and SUMO then inserted the vehicles that depart in one step
    in another order: floors of identical runs inserted 17,535 to 17,600 vehicles."""
    from cosim.simulation import fleet_ids
    from cosim.traffic.traversals import BACKGROUND, read_traversals

    taxi_ids = fleet_ids(config.fleet.size)
    trav = read_traversals(out / "traversals.csv.gz", {lid: i for i, lid in enumerate(link_ids)},
                           {name: i for i, name in enumerate(taxi_ids)})  # fmt: skip
    fleet = trav.vehicle != BACKGROUND
    by_taxi: dict[int, list[tuple[float, int, int]]] = {}
    for link, t_in, vehicle, nxt in zip(trav.link[fleet], trav.t_in_s[fleet], trav.vehicle[fleet],
                                        trav.next_link[fleet], strict=True):  # fmt: skip
        by_taxi.setdefault(int(vehicle), []).append((float(t_in), int(link), int(nxt)))
    out_routes = []
    for taxi, rows in sorted(by_taxi.items()):
        rows.sort()
        edges = [link_ids[link] for _, link, _ in rows]
        if rows[-1][2] >= 0:
            edges.append(link_ids[rows[-1][2]])
        out_routes.append((taxi_ids[taxi], edges, max(rows[0][0], config.sim.begin_s)))
    return out_routes


def floor(run_dir: str, queue: Any) -> None:
    """The default run's traffic in SUMO alone (see the module docstring), timed."""
    from cosim.config import load_config
    from cosim.demand.build import build_demand
    from cosim.traffic.background import routed_background
    from cosim.traffic.sumo import SumoKernel

    out = Path(run_dir)
    config = load_config(out / "config.toml")
    demand = build_demand(config)
    graph = demand.graph
    ids = graph.link_ids
    routes, _ = routed_background(demand.trips, graph, demand.net_path)
    summary = json.loads((out / "summary.json").read_text())
    sim, traffic = config.sim, config.traffic
    begin = sim.begin_s - traffic.warmup_s
    end = sim.begin_s + summary["sim_time_s"]
    taxis = fleet_routes(out, config, ids)
    kernel = SumoKernel(
        demand.net_path, ids, route_files=[routes], begin_s=begin, end_s=end + 1,
        scale=traffic.background_scale, seed=sim.seed,
        extra_options=["--time-to-teleport", repr(traffic.teleport_after_s or -1.0)],
    )  # fmt: skip
    started = time.perf_counter()
    with kernel:
        for name, edges, depart_s in taxis:
            kernel.add_vehicle(name, edges, depart_s)
        t = begin
        while t < end:
            t = min(t + config.dispatch.epoch_s, end)
            kernel.step_to(t)
            kernel.link_states()
    queue.put({"run": "floor", "wall_time_s": round(time.perf_counter() - started, 2),
               "sim_time_s": end - begin, "taxis_on_fixed_routes": len(taxis),
               "vehicles_inserted": kernel.stats.inserted, "teleports": kernel.stats.teleports,
               "sumo_wall_s": round(kernel.stats.sumo_wall_s, 2)})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peer-duration-s", type=float, default=600.0)
    parser.add_argument("--skip-default", action="store_true", help="only the short runs")
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="run the default and its floor N times, one after the other, "
                             "and print the median of the N ratios")  # fmt: skip
    parser.add_argument("--skip-peer", action="store_true",
                        help="only the default run (no SUMO dispatcher, which is slow)")
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    with tempfile.TemporaryDirectory(prefix="bench-cosim-") as tmp:
        base = Path(tmp)
        ratios, shares, walls, floors = [], [], [], []
        for k in range(0 if args.skip_default else args.repeat):
            line = run("default", base / f"default{k}", []) | {"target_wall_s": 300}
            print(json.dumps(line), flush=True)
            shares.append(line["wall_over_own_sumo"])
            bottom = run_fresh(floor, str(base / f"default{k}"))
            walls.append(line["wall_time_s"])
            floors.append(bottom["wall_time_s"])
            ratios.append(round(line["wall_time_s"] / bottom["wall_time_s"], 2))
            bottom["default_over_floor"] = ratios[-1]
            bottom["target_ratio"] = 3.0
            # Steady if the two runs met the machine at one speed: SUMO in the run also
            # carries the fleet (taxi devices, parked taxis, persons), which the floor lacks.
            bottom["floor_over_run_sumo"] = round(bottom["wall_time_s"] / line["sumo_wall_s"], 2)
            print(json.dumps(bottom), flush=True)
        if len(ratios) > 1:  # this machine's speed drifts: the pairs' median, each pair's own
            print(json.dumps({"run": "floor_pairs", "default_over_floor": ratios,
                              "median": float(np.median(ratios)), "target_ratio": 3.0,
                              "min_over_min": round(min(walls) / min(floors), 2),
                              "wall_over_own_sumo": shares,
                              "wall_over_own_sumo_median": float(np.median(shares))}),
                  flush=True)  # fmt: skip
        if args.skip_peer:
            return
        short = [f"sim.duration_s={args.peer_duration_s}"]
        ours = run("ours_short", base / "ours", short)
        print(json.dumps(ours), flush=True)
        peer = run("sumo_greedyShared_short", base / "peer",
                   [*short, "dispatch.policy=sumo:greedyShared"])  # fmt: skip
        peer["wall_ratio_vs_ours"] = round(peer["wall_time_s"] / ours["wall_time_s"], 2)
        print(json.dumps(peer), flush=True)


if __name__ == "__main__":
    main()
