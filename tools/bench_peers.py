"""SUMO's online DRT dispatcher (tools/drt/drtOnline.py) against ours on one scenario; one JSON
line per system, then one with the ratios of our best against drtOnline.

The scenario (every system runs it in SUMO meso, without background traffic): the
real Ann Arbor city network (imported once from ../shared/data/annarbor and kept in
OUT/networks/), 50 taxis of capacity 4, and 16 requests a minute for 10 minutes
(synthetic demand around the Ann Arbor locations, every trip an MoD request), then
the drain. Ours (`reactive`, `dpgmm`, and SUMO's `greedyShared` through our loop)
run as `cosim run`. drtOnline then gets the same scenario, taken from SUMO's own
records of our first run: the persons of its requests.csv as a route file of
`<person>`s with one `<ride lines="taxi">`, and a taxis file with each taxi's start
lane and speed factor from its tripinfo (with the 1 s start stop of
`cosim.traffic.sumo`). Its SUMO runs in meso from a .sumocfg holding our SUMO
options (`SumoKernel`, `fleet_run_options`) plus the vehicle-route output; its ILP
runs on PuLP's bundled CBC. Its time windows are our service limits: a pickup
within `dispatch.max_wait_s`, a dropoff within direct time + max wait + max delay
(`--drf 0 --drf-min` that sum).

Every system is scored by cosim's own code (`cosim.results.write_results`, the
code that scores SUMO's built-in dispatchers): drtOnline's personinfo output
becomes the events our loop would have written (a person it removed, with
`vehicle="NULL"`, is a rejected request) and its vehicle routes the taxis' link
traversals. `km_per_served` is the length of the links the taxis drove (their
traversals) per served request, the same for every system (as summary.json's
`distance_per_served_km`; SUMO's meso odometer overstates it). `wall_s` is the
whole command: `cosim run`, or drtOnline with its SUMO. drtOnline needs PuLP:
pip install -e '.[peers]'.

Usage: python tools/bench_peers.py [--network PATH] [--fleet N] [--minutes M] [--seed S]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench_cosim import run as run_cosim

ROOT = Path(__file__).resolve().parents[1]
CITY_OSM = ROOT.parent / "shared" / "data" / "annarbor" / "annarbor_city.osm.xml.gz"
CITY_LOCATIONS = ROOT / "networks" / "annarbor" / "locations.csv"
REQUESTS_PER_MINUTE = 16.0
OURS = ("reactive", "dpgmm")
RUNS = (*OURS, "sumo:greedyShared")  # as `cosim run`: ours, and SUMO's through our loop
PEER = "drtOnline"
REMOVED = "drtOnline removed it: no taxi within its time windows"


@dataclass(frozen=True)
class StartedTaxi:
    """A taxi of our run as SUMO's tripinfo has it."""

    id: str
    depart_s: float
    lane: str  # the lane it entered on: its start link's first passenger lane
    speed_factor: float


def pulp_installed() -> bool:
    """Whether drtOnline's ILP modeller imports (in this interpreter, which runs drtOnline)."""
    try:
        import pulp  # noqa: F401
    except ImportError:
        return False
    return True


def network_folder(network: Path, cache: Path) -> Path:
    """An imported network folder: `network` itself if it is one, else `network` (an OSM
    or SUMO file) imported once into `cache`."""
    from cosim.network import import_network

    if (network / "network.net.xml.gz").exists():
        return network
    if not network.is_file():
        raise FileNotFoundError(f"--network: {network} does not exist")
    folder = cache / network.name.split(".")[0]
    summary = folder / "network.json"
    if summary.exists() and json.loads(summary.read_text())["source"] == str(network.resolve()):
        return folder
    import_network(network.resolve(), folder)
    return folder


def scenario_sets(args: argparse.Namespace, network: Path, locations: Path | None) -> list[str]:
    """The `--set` values of the scenario (every system's)."""
    sets = {
        "network.path": network, "fleet.size": args.fleet, "sim.duration_s": 60.0 * args.minutes,
        "sim.seed": args.seed, "demand.seed": args.seed, "demand.profile": "flat",
        "demand.mod_share": 1.0, "demand.trips_per_hour": 60.0 * REQUESTS_PER_MINUTE,
        "traffic.background_scale": 0.0, "traffic.warmup_s": 0.0,
        # With no background traffic the live link times are free flow: the training run
        # of the default (predictive) mode would add nothing but time.
        "dispatch.travel_times": "dynamic",
    }  # fmt: skip
    if locations is not None:
        sets["network.locations"] = locations
    return [f"{k}={v}" for k, v in sets.items()]


def fleet_of(run: Path) -> list[StartedTaxi]:
    """Our run's taxis, from its tripinfo output."""
    from cosim.traffic.sumo import TAXI_TYPE

    taxis = [
        StartedTaxi(t.get("id", ""), float(t.get("depart", "nan")), t.get("departLane", ""),
                    float(t.get("speedFactor", "1")))
        for t in ET.parse(run / "sumo" / "tripinfo.xml").getroot().iter("tripinfo")
        if t.get("vType") == TAXI_TYPE
    ]  # fmt: skip
    return sorted(taxis, key=lambda t: int(t.id.removeprefix("taxi")))


def requests_of(run: Path) -> list[dict[str, str]]:
    with open(run / "requests.csv", newline="") as stream:
        return sorted(csv.DictReader(stream), key=lambda r: float(r["t_request"]))


def write_scenario(run: Path, out: Path, graph: Any) -> tuple[Path, Path]:
    """drtOnline's persons and taxis files in `out`, from our run in `run`."""
    persons, taxis = out / "persons.rou.xml", out / "taxis.rou.xml"
    lines = ["<routes>"]
    for r in requests_of(run):
        if r["origin_link"] != r["dest_link"]:  # ours rejects those unseen by SUMO
            lines += [f'    <person id="{r["request_id"]}" depart="{r["t_request"]}" '
                      'departPos="0">',
                      f'        <ride from="{r["origin_link"]}" to="{r["dest_link"]}" '
                      'lines="taxi"/>',
                      "    </person>"]  # fmt: skip
    persons.write_text("\n".join([*lines, "</routes>", ""]), encoding="utf-8")
    from cosim.traffic.sumo import TAXI_TYPE

    lines = ["<routes>"]
    for t in fleet_of(run):
        edge, lane_index = t.lane.rsplit("_", 1)
        end_m = graph.length_m[graph.index[edge]]
        lines += [f'    <vehicle id="{t.id}" type="{TAXI_TYPE}" depart="{t.depart_s:.2f}" '
                  f'departLane="{lane_index}" speedFactor="{t.speed_factor!r}">',
                  f'        <route edges="{edge}"/>',
                  f'        <stop lane="{t.lane}" endPos="{end_m:.2f}" duration="1"/>',
                  "    </vehicle>"]  # fmt: skip
    taxis.write_text("\n".join([*lines, "</routes>", ""]), encoding="utf-8")
    return persons, taxis


def run_drt_online(source: Path, out: Path) -> dict[str, Any]:
    """drtOnline on the scenario of our run in `source`, scored into `out`; its summary."""
    from cosim._io import ensure_output_dir
    from cosim.config import load_config
    from cosim.demand.build import network_file
    from cosim.graph import load_link_graph
    from cosim.network.netconvert import sumo_home
    from cosim.traffic.sumo import SumoKernel, fleet_run_options

    config = load_config(source / "config.toml")
    sim, disp = config.sim, config.dispatch
    net = network_file(config)
    graph = load_link_graph(net)
    sumo_dir = ensure_output_dir(out / "sumo")
    persons, taxis = write_scenario(source, out, graph)
    end_s = sim.begin_s + sim.duration_s + sim.drain_s
    options = fleet_run_options(
        sumo_dir, dispatcher="traci", period_s=disp.epoch_s, capacity=config.fleet.capacity,
        speed_dev=config.fleet.speed_dev,
        extra=["--time-to-teleport", "-1", "--vehroute-output", str(sumo_dir / "vehroutes.xml"),
               "--vehroute-output.exit-times", "true",
               "--vehroute-output.write-unfinished", "true"],
    )  # fmt: skip
    # Our SUMO command line (SumoKernel builds it), saved as the .sumocfg drtOnline runs;
    # SUMO runs a little past drtOnline's last step, which is at most one step past end_s.
    kernel = SumoKernel(net, graph.link_ids, route_files=[persons, taxis], begin_s=sim.begin_s,
                        end_s=end_s + 2 * disp.epoch_s + 1, seed=sim.seed,
                        extra_options=options)  # fmt: skip
    sumocfg = out / "drtOnline.sumocfg"
    subprocess.run([*kernel.command, "--save-configuration", str(sumocfg)], check=True,
                   capture_output=True)  # fmt: skip
    home = sumo_home()
    max_ride_s = disp.max_wait_s + disp.max_delay_s
    command = [
        sys.executable, str(home / "tools" / "drt" / "drtOnline.py"), "--sumocfg", str(sumocfg),
        "-r", str(persons), "--taxis", str(taxis), "--sim-step", str(round(disp.epoch_s)),
        "--max-wait", repr(disp.max_wait_s), "--drf", "0", "--drf-min", repr(max_ride_s),
        "--end-time", repr(end_s), "--seed", str(sim.seed),
    ]  # fmt: skip
    env = dict(os.environ, SUMO_HOME=str(home), PROJ_DATA=str(home / "data" / "proj"))
    started = time.perf_counter()
    with open(out / "drtOnline.log", "w", encoding="utf-8") as log:
        done = subprocess.run(command, cwd=sumo_dir, env=env, stdout=log, stderr=subprocess.STDOUT,
                              check=False)  # fmt: skip
    wall_s = time.perf_counter() - started
    if done.returncode != 0:
        tail = (out / "drtOnline.log").read_text().strip().splitlines()[-3:]
        raise SystemExit(f"drtOnline failed ({done.returncode}): {' | '.join(tail)}")
    header = (sumo_dir / "tripinfo.xml").read_text()[:8000]
    if '<mesosim value="true"/>' not in header:
        raise SystemExit(f"drtOnline's SUMO did not run in meso: {sumo_dir / 'tripinfo.xml'}")
    return score(source, out, config, graph, net.resolve(), wall_s=wall_s)


def score(source: Path, out: Path, config: Any, graph: Any, net: Path, *,
          wall_s: float) -> dict[str, Any]:  # fmt: skip
    """summary.json (and the rest of a run's results) of drtOnline's run in `out`, by the
    code that scores ours: its SUMO records become our events and link traversals."""
    from cosim.events import (
        DroppedOff,
        Ended,
        Event,
        EventLog,
        Fleet,
        Known,
        Odometers,
        PickedUp,
        Rejected,
        Started,
    )
    from cosim.results import write_results
    from cosim.simulation import SAME_LINK
    from cosim.traffic.traversals import TRAVERSALS_FILE, append_traversals

    sim, disp = config.sim, config.dispatch
    sumo_dir = out / "sumo"
    fleet = [t.id for t in fleet_of(source)]
    traversals = vehroute_traversals(sumo_dir / "vehroutes.xml", graph, fleet)
    (out / TRAVERSALS_FILE).unlink(missing_ok=True)
    append_traversals(out / TRAVERSALS_FILE, traversals, graph.link_ids, fleet)
    odometer = Odometer(traversals, graph, len(fleet))
    begin, end = sim.begin_s, sim.begin_s + sim.duration_s
    requests = requests_of(source)
    events: list[Event] = [
        Started(begin, begin, end, disp.epoch_s, len(fleet), config.fleet.capacity, PEER,
                "static", str(net), sim.seed, sim.drain_s),
        Fleet(begin, len(fleet)),
    ]  # fmt: skip
    for r in requests:
        events.append(Known(begin, r["request_id"], float(r["t_request"]), r["origin_link"],
                            r["dest_link"]))  # fmt: skip
        if r["origin_link"] == r["dest_link"]:
            events.append(Rejected(begin, r["request_id"], SAME_LINK))
    index = {t: k for k, t in enumerate(fleet)}
    aboard = dict.fromkeys(fleet, 0)
    last_s = begin
    for person, vehicle, board_s, alight_s in sumo_rides(sumo_dir / "personinfo.xml"):
        last_s = max([last_s, *(t for t in (board_s, alight_s) if math.isfinite(t))])
        if math.isnan(board_s):  # removed by drtOnline, or still waiting at the end
            if vehicle == "NULL" and math.isfinite(alight_s):
                events.append(Rejected(alight_s, person, REMOVED))
            continue
        k = index[vehicle]
        events.append(PickedUp(board_s, person, vehicle, odometer.at(k, board_s)))
        if math.isfinite(alight_s):
            events.append(DroppedOff(alight_s, person, vehicle, odometer.at(k, alight_s)))
        else:
            aboard[vehicle] += 1
    end_s = max(last_s, float(traversals.t_in_s.max()) if len(traversals) else begin)
    events.append(Odometers(end_s, {t: (odometer.at(index[t], end_s), aboard[t]) for t in fleet}))
    events.append(Ended(end_s, "complete", wall_s))
    with EventLog(out / "events.jsonl") as log:
        for event in sorted(events, key=lambda e: e.t):  # stable: each request's in order
            log.write(event)
    _, summary = write_results(out, status="complete", max_wait_s=disp.max_wait_s,
                               max_delay_s=disp.max_delay_s, wall_time_s=wall_s)  # fmt: skip
    return summary


def sumo_rides(path: Path) -> list[tuple[str, str, float, float]]:
    """(person, vehicle, boarding, alighting) of each person in SUMO's personinfo output
    (nan for what did not happen). A person removed before a ride has vehicle "NULL",
    no boarding, and alighting when it was removed."""
    out = []
    for _, elem in ET.iterparse(path):
        if elem.tag == "personinfo":
            ride = elem.find("ride")
            if ride is not None:
                times = [float(ride.get(k, "-1")) for k in ("depart", "arrival")]
                board_s, alight_s = (x if x >= 0 else math.nan for x in times)
                out.append((elem.get("id", ""), ride.get("vehicle", ""), board_s, alight_s))
            elem.clear()
    return out


def vehroute_traversals(path: Path, graph: Any, fleet: Sequence[str]) -> Any:
    """The taxis' link traversals (`cosim.traffic.traversals`) from SUMO's vehicle-route
    output with exit times: each link after the first, from the time the taxi left the
    one before to the time it left it (nan for the one it was on at the end). Where the
    taxis stopped is not known, so every traversal counts as stopped."""
    import numpy as np

    from cosim.traffic.traversals import Traversals

    index = {t: k for k, t in enumerate(fleet)}
    cols: list[list[float]] = [[], [], [], [], []]
    for _, elem in ET.iterparse(path):
        if elem.tag != "vehicle" or elem.get("id") not in index:
            continue
        # The route it drove is the last one, the only one without replacedOnEdge.
        route = [r for r in elem.iter("route") if r.get("replacedOnEdge") is None][-1]
        edges = route.get("edges", "").split()
        exits = [float(x) for x in route.get("exitTimes", "").split()]
        for k in range(1, len(edges)):
            if exits[k - 1] < 0:
                break
            nxt = graph.index.get(edges[k + 1], -1) if k + 1 < len(edges) else -1
            row = (graph.index[edges[k]], exits[k - 1], exits[k] if exits[k] >= 0 else math.nan,
                   index[elem.get("id", "")], nxt if exits[k] >= 0 else -1)  # fmt: skip
            for col, value in zip(cols, row, strict=True):
                col.append(value)
        elem.clear()
    link, t_in, t_out, vehicle, nxt = (np.array(c) for c in cols)
    return Traversals(link.astype(np.int64), t_in.astype(np.float64), t_out.astype(np.float64),
                      vehicle.astype(np.int64), nxt.astype(np.int64),
                      np.ones(link.size, bool))  # fmt: skip


class Odometer:
    """Each taxi's distance at a time: the length of the links it had left by then."""

    def __init__(self, traversals: Any, graph: Any, n_taxis: int) -> None:
        import numpy as np

        done = np.isfinite(traversals.t_out_s)
        self._t: list[Any] = []
        self._m: list[Any] = []
        for k in range(n_taxis):
            mine = done & (traversals.vehicle == k)
            order = np.argsort(traversals.t_out_s[mine], kind="stable")
            self._t.append(traversals.t_out_s[mine][order])
            self._m.append(np.cumsum(graph.length_m[traversals.link[mine][order]]))

    def at(self, taxi: int, t_s: float) -> float:
        import numpy as np

        n = int(np.searchsorted(self._t[taxi], t_s, side="right"))
        return float(self._m[taxi][n - 1]) if n else 0.0


def driven_km(run: Path, graph: Any) -> float:
    """The length of the links the run's taxis drove through (their finished traversals)."""
    from cosim.traffic.traversals import TRAVERSALS_FILE, fleet_traversals

    rows = fleet_traversals(run / TRAVERSALS_FILE) or {}
    return sum(float(graph.length_m[graph.index[link]]) for taxi in rows.values()
               for link, _, t_out in taxi if t_out == t_out) / 1000.0  # fmt: skip


def line(system: str, run: Path, summary: dict[str, Any], wall_s: float,
         graph: Any) -> dict[str, Any]:  # fmt: skip
    served = summary["requests_served"]
    km = driven_km(run, graph)
    return {
        "bench": "peers", "system": system, "wall_s": round(wall_s, 2),
        "requests": summary["requests_total"], "served": served,
        "ontime": summary["ontime_rate"], "wait_mean_s": summary["wait_mean_s"],
        "km_per_served": round(km / served, 3) if served else None,
        "rejected": summary["requests_rejected"], "unfinished": summary["requests_unfinished"],
        "fleet_km": round(km, 1),
    }  # fmt: skip


def ratios(best: dict[str, Any], peer: dict[str, Any]) -> dict[str, Any]:
    """Our best line's figures over drtOnline's."""

    def ratio(key: str) -> float | None:
        a, b = best[key], peer[key]
        return round(a / b, 3) if a is not None and b else None

    return {"bench": "peers", "ratio": f"{best['system']} / {peer['system']}",
            **{k: ratio(k) for k in ("served", "ontime", "wait_mean_s", "km_per_served",
                                     "wall_s")}}  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--network", type=Path, default=CITY_OSM,
                        help="OSM or SUMO network file (imported once), or an imported folder")
    parser.add_argument("--locations", type=Path, default=None,
                        help="locations CSV for the demand (default: Ann Arbor's with the "
                             "default network, none otherwise)")
    parser.add_argument("--fleet", type=int, default=50)
    parser.add_argument("--minutes", type=float, default=10.0, help="of requests")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--systems", default=",".join([*RUNS, PEER]),
                        help=f"comma-separated, of {', '.join([*RUNS, PEER])}; drtOnline "
                             "replays the scenario of the first of the others")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "bench_peers")
    args = parser.parse_args()  # fmt: skip

    systems = [s for s in args.systems.split(",") if s]
    cosim_runs = [s for s in systems if s in RUNS]
    unknown = sorted(set(systems) - {*RUNS, PEER})
    problem = None
    if unknown:
        problem = f"--systems: unknown {', '.join(unknown)} (known: {', '.join([*RUNS, PEER])})"
    elif PEER in systems and not cosim_runs:
        problem = "--systems: drtOnline replays the scenario of a cosim run: name one too"
    elif PEER in systems and not pulp_installed():
        problem = "drtOnline needs PuLP, which is not installed: pip install -e '.[peers]'"
    elif args.fleet < 1 or args.minutes <= 0:
        problem = "--fleet and --minutes must be positive"
    locations = args.locations
    if locations is None and args.network == CITY_OSM:
        locations = CITY_LOCATIONS
    if problem is None and locations is not None and not locations.is_file():
        problem = f"--locations: {locations} does not exist"
    if problem is not None:
        print(f"bench_peers: error: {problem}", file=sys.stderr)
        return 2

    from cosim.errors import CosimError
    from cosim.graph import load_link_graph

    try:
        network = network_folder(args.network, args.out / "networks")
    except (CosimError, FileNotFoundError) as exc:
        print(f"bench_peers: error: {exc}", file=sys.stderr)
        return 2
    graph = load_link_graph(network / "network.net.xml.gz")
    sets = scenario_sets(args, network.resolve(), locations.resolve() if locations else None)
    runs = args.out / "runs"
    lines = []
    # drtOnline right after the run whose scenario it replays: it is the one most likely to fail.
    order = [*cosim_runs[:1], *([PEER] if PEER in systems else []), *cosim_runs[1:]]
    for system in order:
        out = runs / system.replace(":", "_")
        if system == PEER:
            summary = run_drt_online(runs / cosim_runs[0].replace(":", "_"), out)
            wall_s = summary["wall_time_s"]
        else:
            wall_s = run_cosim(system, out, [*sets, f"dispatch.policy={system}"])["process_wall_s"]
            summary = json.loads((out / "summary.json").read_text())
        lines.append(line(system, out, summary, wall_s, graph))
        print(json.dumps(lines[-1]), flush=True)
    peer = next((x for x in lines if x["system"] == PEER), None)
    mine = [x for x in lines if x["system"] in OURS]
    if peer is not None and mine:  # our best: the most requests on time, then the most served
        best = max(mine, key=lambda x: (x["ontime"] or 0.0, x["served"]))
        print(json.dumps(ratios(best, peer)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
