"""The co-simulation with the real SUMO on the small test town: accounting, SUMO's own
record of pickups and dropoffs, capacity, SUMO's dispatchers, refusals and live speeds."""

from __future__ import annotations

import csv
import gzip
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from cosim.config import load_config
from cosim.metrics import REQUEST_COLUMNS
from cosim.results import EPOCH_COLUMNS
from cosim.simulation import EpochLoop, dispatch_is_safe
from cosim.supervisor import run_supervised
from tests.conftest import run_cli

SUMMARY_KEYS = {
    "requests_total", "requests_served", "requests_rejected", "requests_unfinished",
    "service_rate", "ontime_rate", "wait_mean_s", "wait_p95_s", "delay_mean_s",
    "customers_per_vehicle_mean", "distance_per_served_km", "vkt_km", "empty_km", "fleet_size",
    "vehicles_used", "epochs", "dispatch_time_p50_s", "dispatch_time_p95_s", "sim_time_s",
    "wall_time_s", "policy", "travel_times", "network", "seed", "status", "faults",
    "idle_share_mean",
}  # fmt: skip
CAPACITY = 2


def town_config(small_town: Path, **overrides: object):
    sets = {
        "network.path": str(small_town), "demand.trips_per_hour": 6000, "demand.mod_share": 0.02,
        "traffic.background_scale": 0.3, "traffic.warmup_s": 120, "fleet.size": 4,
        "fleet.capacity": CAPACITY, "dispatch.policy": "reactive",
        # the default (predictive) runs a training run first: covered in test_forecast
        "dispatch.travel_times": "dynamic",
        "sim.begin_s": 61320, "sim.duration_s": 900,
    } | overrides  # fmt: skip
    return load_config(None, [f"{k}={v}" for k, v in sets.items()])


@pytest.fixture(scope="module")
def reactive_run(small_town: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reactive")
    outcome = run_supervised(town_config(small_town), out, progress=False)
    assert outcome.exit_status == 0, outcome.message
    return out


def read_requests(run: Path) -> list[dict[str, str]]:
    with open(run / "requests.csv", newline="") as stream:
        return list(csv.DictReader(stream))


def sumo_rides(run: Path) -> dict[str, tuple[float, float, str]]:
    """person -> (ride depart, ride arrival, vehicle) from SUMO's personinfo output."""
    rides = {}
    for person in ET.parse(run / "sumo" / "personinfo.xml").getroot().iter("personinfo"):
        for ride in person.iter("ride"):
            rides[person.get("id")] = (float(ride.get("depart")), float(ride.get("arrival")),
                                       ride.get("vehicle"))  # fmt: skip
    return rides


def test_files_and_accounting(reactive_run: Path) -> None:
    summary = json.loads((reactive_run / "summary.json").read_text())
    assert summary.keys() >= SUMMARY_KEYS
    rows = read_requests(reactive_run)
    assert list(rows[0].keys()) == REQUEST_COLUMNS
    assert len({r["request_id"] for r in rows}) == len(rows) == summary["requests_total"]
    assert {r["status"] for r in rows} <= {"served", "rejected", "unfinished"}
    assert (summary["requests_served"] + summary["requests_rejected"]
            + summary["requests_unfinished"]) == summary["requests_total"]  # fmt: skip
    assert summary["requests_served"] >= 0.6 * summary["requests_total"]
    with open(reactive_run / "epochs.csv", newline="") as stream:
        assert next(csv.reader(stream)) == EPOCH_COLUMNS
    for name in ("customers_per_vehicle", "distance_per_customer", "wait_ontime_hist",
                 "plan_adherence", "time_lost"):
        assert (reactive_run / "figures" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    assert load_config(reactive_run / "config.toml").dispatch.policy == "reactive"


def test_pickups_and_dropoffs_match_sumo(reactive_run: Path) -> None:
    rides = sumo_rides(reactive_run)
    served = [r for r in read_requests(reactive_run) if r["status"] == "served"]
    assert served
    # The live events the controller ran on saw each ride within a few steps of SUMO.
    live: dict[tuple[str, str], tuple[float, str]] = {}
    for line in (reactive_run / "events.jsonl").read_text().splitlines():
        e = json.loads(line)
        if e["event"] in ("pickup", "dropoff"):
            live[e["request"], e["event"]] = (e["t"], e["vehicle"])
    for r in served:
        depart, arrival, vehicle = rides[r["request_id"]]
        t_pick, taxi = live[r["request_id"], "pickup"]
        t_drop, _ = live[r["request_id"], "dropoff"]
        assert taxi == vehicle and 0 <= t_pick - depart <= 3 and 0 <= t_drop - arrival <= 3
        # requests.csv carries SUMO's own times
        assert float(r["t_pickup"]) == pytest.approx(depart, abs=0.01)
        assert float(r["t_dropoff"]) == pytest.approx(arrival, abs=0.01)
        assert r["vehicle"] == vehicle
        wait = float(r["t_pickup"]) - float(r["t_request"])
        assert wait == pytest.approx(float(r["wait_s"]), abs=0.02)


def test_our_taxis_are_routed_by_sumo_on_free_flow_weights(reactive_run: Path) -> None:
    """traffic.sumo_weights and routing_algorithm "auto": SUMO's per-second averaging
    of link speeds is off and customizable contraction hierarchies route (SUMO heads
    its outputs with its options)."""
    head = (reactive_run / "sumo" / "tripinfo.xml").read_text()[:20000]
    assert '<routing-algorithm value="CCH"/>' in head
    assert '<device.rerouting.adaptation-interval value="0"/>' in head


def test_the_idle_share_leaves_out_the_taxis_sumo_has_carrying(reactive_run: Path) -> None:
    """At each epoch a taxi SUMO has a rider in is not idle (one boarding at that very
    instant may not show yet); the summary's mean is over the request window's epochs."""
    summary = json.loads((reactive_run / "summary.json").read_text())
    fleet = summary["fleet_size"]
    rides = list(sumo_rides(reactive_run).values())
    with open(reactive_run / "epochs.csv", newline="") as stream:
        epochs = [(float(r["t"]), float(r["idle_share"])) for r in csv.DictReader(stream)]
    busy_epochs = 0
    for t, idle in epochs:
        carrying = {v for depart, arrival, v in rides if depart < t < arrival}
        busy_epochs += bool(carrying)
        assert 0.0 <= idle <= 1.0 - len(carrying) / fleet + 1e-9
    assert busy_epochs > 0
    config = load_config(reactive_run / "config.toml")
    end = config.sim.begin_s + config.sim.duration_s
    window = [idle for t, idle in epochs if config.sim.begin_s < t <= end]
    assert summary["idle_share_mean"] == pytest.approx(sum(window) / len(window), abs=1e-3)


def test_capacity_never_exceeded_in_sumo_output(reactive_run: Path) -> None:
    changes: dict[str, list[tuple[float, int]]] = {}
    for depart, arrival, vehicle in sumo_rides(reactive_run).values():
        changes.setdefault(vehicle, []).extend([(depart, 1), (arrival, -1)])
    shared = 0
    for events in changes.values():
        load = 0
        for _, step in sorted(events, key=lambda e: (e[0], e[1])):  # drop-offs first on ties
            load += step
            assert load <= CAPACITY
            shared += load > 1
    assert changes


def test_sumo_dispatcher_runs_the_same_scenario(small_town: Path, tmp_path: Path) -> None:
    out = tmp_path / "greedy"
    sets = {
        "network.path": small_town, "demand.trips_per_hour": 6000, "demand.mod_share": 0.02,
        "traffic.background_scale": 0.3, "traffic.warmup_s": 120, "fleet.size": 4,
        "fleet.capacity": CAPACITY, "dispatch.policy": "sumo:greedyShared",
        "sim.begin_s": 61320, "sim.duration_s": 900, "traffic.routing_algorithm": "astar",
    }  # fmt: skip
    args = [x for k, v in sets.items() for x in ("--set", f"{k}={v}")]
    result = run_cli("run", "--out", out, *args)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary.keys() >= SUMMARY_KEYS and summary["policy"] == "sumo:greedyShared"
    assert summary["requests_served"] > 0
    assert (summary["requests_served"] + summary["requests_rejected"]
            + summary["requests_unfinished"]) == summary["requests_total"]  # fmt: skip
    assert "served" in result.stdout  # the table
    # SUMO heads its outputs with the options it ran with.
    head = (out / "sumo" / "tripinfo.xml").read_text()[:20000]
    assert '<routing-algorithm value="astar"/>' in head
    assert "adaptation-interval" not in head  # SUMO's own dispatcher keeps adapted weights
    rides = sumo_rides(out)
    for r in read_requests(out):
        if r["status"] == "served":
            assert abs(float(r["t_dropoff"]) - rides[r["request_id"]][1]) <= 1.0
    # SUMO's dispatcher routes the taxis out of our sight: none of their traversals is
    # taken for a link's time.
    taxi_rows = [r for r in traversal_rows(out) if r["vehicle"]]
    assert taxi_rows and {r["stopped"] for r in taxi_rows} == {"1"}


def traversal_rows(run: Path) -> list[dict[str, str]]:
    with gzip.open(run / "traversals.csv.gz", "rt", newline="") as stream:
        return list(csv.DictReader(stream))


def test_the_taxis_traversals_that_held_a_stop_are_marked(reactive_run: Path) -> None:
    """Every pickup and dropoff SUMO recorded (personinfo) falls in a traversal of its
    taxi marked stopped; a marked traversal without one is where the taxi parks, idle,
    at the end of the run; taxis that drove a link through are not marked."""
    rows = traversal_rows(reactive_run)
    assert {r["stopped"] for r in rows if not r["vehicle"]} == {""}
    by_taxi: dict[str, list[tuple[float, float, str]]] = {}
    for r in rows:
        if r["vehicle"]:
            t_out = float(r["t_out"]) if r["t_out"] else np.inf
            t_out = np.inf if np.isnan(t_out) else t_out  # still on the link at the end
            by_taxi.setdefault(r["vehicle"], []).append((float(r["t_in"]), t_out, r["stopped"]))
    checked = 0
    for depart, arrival, taxi in sumo_rides(reactive_run).values():
        for t in (depart, arrival):
            # SUMO's times and our readings may sit a step apart at a link's ends.
            around = [s for t_in, t_out, s in by_taxi.get(taxi, ()) if t_in - 1 <= t <= t_out + 1]
            if around:
                checked += 1
                assert "1" in around, (taxi, t, around)
    assert checked >= 10
    ride_times: dict[str, list[float]] = {}
    for depart, arrival, taxi in sumo_rides(reactive_run).values():
        ride_times.setdefault(taxi, []).extend([depart, arrival])
    for taxi, trips in by_taxi.items():
        for t_in, t_out, s in trips:
            if s == "1" and not any(t_in - 1 <= t <= t_out + 1 for t in ride_times.get(taxi, [])):
                assert t_out == np.inf, (taxi, t_in, t_out)
    flags = [s for trips in by_taxi.values() for _, _, s in trips]
    assert flags.count("0") > 0 and flags.count("1") > 0


def test_a_run_stopped_early_accounts_for_everyone(small_town: Path, tmp_path: Path) -> None:
    summary = run_supervised(
        town_config(small_town, **{"sim.duration_s": 150, "sim.drain_s": 0}), tmp_path,
        progress=False,
    ).summary  # fmt: skip
    assert summary["status"] == "complete"
    assert summary["requests_unfinished"] > 0
    assert (summary["requests_served"] + summary["requests_rejected"]
            + summary["requests_unfinished"]) == summary["requests_total"]  # fmt: skip
    reasons = {r["status"] for r in read_requests(tmp_path)}
    assert "unfinished" in reasons
    assert summary["sim_time_s"] == 150 and summary["drain_simulated_s"] == 0


def test_the_town_over_half_an_hour_loses_no_taxi_and_no_dropoff(
    small_town: Path, tmp_path: Path
) -> None:
    """At seed 0 this run once lost taxi3 with a customer on board (a dropoff behind a
    pickup on one meso segment) and SUMO then segfaulted at 17:22:00; with the stops
    joined every customer is set down by the taxi that carried it."""
    summary = run_supervised(town_config(small_town, **{"sim.duration_s": 1800}), tmp_path,
                             progress=False).summary  # fmt: skip
    assert summary["status"] == "complete"
    assert not {"vehicle_lost", "customer_lost", "stop_dropped", "stops_unjoined"} & set(
        summary["faults"]), summary["faults"]  # fmt: skip
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").open()]
    carried = {e["request"]: e["vehicle"] for e in events if e["event"] == "pickup"}
    dropped = {e["request"]: e["vehicle"] for e in events if e["event"] == "dropoff"}
    assert dropped and dropped == carried  # everyone picked up was set down, by that taxi
    assert len(sumo_rides(tmp_path)) == summary["requests_served"] == len(dropped)


def test_the_drain_decides_every_request(small_town: Path, tmp_path: Path) -> None:
    """After the request window no request is added, and the run goes on only while one
    is open: every request ends served or rejected, or unfinished for the drain's limit."""
    drain_s = 1200.0
    config = town_config(small_town, **{"sim.duration_s": 150, "sim.drain_s": drain_s})
    summary = run_supervised(config, tmp_path, progress=False).summary
    assert summary["status"] == "complete"
    end = config.sim.begin_s + config.sim.duration_s
    rows = read_requests(tmp_path)
    assert rows and all(float(r["t_request"]) < end for r in rows)
    assert summary["requests_unfinished"] == 0 or set(summary["unfinished_reasons"]) <= {
        "on board by the end of the drain (sim.drain_s)",
        "not picked up by the end of the drain (sim.drain_s)",
    }
    assert 0 < summary["drain_simulated_s"] <= drain_s
    assert summary["sim_time_s"] == 150 + summary["drain_simulated_s"]
    with open(tmp_path / "epochs.csv", newline="") as stream:
        epochs = list(csv.DictReader(stream))
    after = [e for e in epochs if float(e["t"]) > end]
    assert after and all(int(e["n_new"]) == 0 for e in after)
    if summary["requests_unfinished"] == 0:  # it stopped at the end of the epoch deciding the last
        events = [json.loads(line) for line in (tmp_path / "events.jsonl").open()]
        last = max(e["t"] for e in events if e["event"] in ("dropoff", "reject"))
        stopped = config.sim.begin_s + summary["simulated_to_s"]
        assert 0 <= stopped - last <= config.dispatch.epoch_s


def taxi_speed_factors(run: Path) -> list[float]:
    root = ET.parse(run / "sumo" / "tripinfo.xml").getroot()
    return [float(t.get("speedFactor")) for t in root.iter("tripinfo")
            if t.get("vType") == "cosim_taxi"]  # fmt: skip


def test_fleet_speed_dev_sets_the_taxis_speed_factors(
    small_town: Path, reactive_run: Path, tmp_path: Path
) -> None:
    """SUMO draws each taxi's speed factor with fleet.speed_dev: its default spreads them,
    0 makes every taxi drive at the limit."""
    assert len(set(taxi_speed_factors(reactive_run))) > 1
    config = town_config(small_town, **{"sim.duration_s": 150, "sim.drain_s": 0,
                                        "fleet.speed_dev": 0})  # fmt: skip
    assert run_supervised(config, tmp_path, progress=False).exit_status == 0
    factors = taxi_speed_factors(tmp_path)
    assert len(factors) == config.fleet.size and set(factors) == {1.0}


def test_dispatch_guard() -> None:
    open_res = {"p1"}
    assert dispatch_is_safe(0, "gone", open_res)  # idle at its last dropoff
    assert dispatch_is_safe(1, None, open_res)
    assert dispatch_is_safe(2, "p1", open_res)
    assert not dispatch_is_safe(2, "gone", open_res)  # busy, at a stop of a finished customer
    # Busy and at its next stop, its customer still to board (the city run's segfault).
    assert not dispatch_is_safe(1, "p1", open_res, at_stop=True)
    assert dispatch_is_safe(0, "p1", open_res, at_stop=True)  # parked where it idles


def test_a_refused_dispatch_does_not_end_the_run(small_town: Path) -> None:
    from cosim.graph import load_link_graph
    from cosim.traffic.sumo import SumoKernel, taxi_options

    graph = load_link_graph(small_town / "network.net.xml.gz")
    add = small_town / "fleet.add.xml"
    from cosim.traffic.sumo import taxi_type_xml

    add.write_text(taxi_type_xml(2))
    kernel = SumoKernel(small_town / "network.net.xml.gz", graph.link_ids, begin_s=0,
                        extra_options=[*taxi_options("traci", period_s=30),
                                       "--additional-files", str(add)])  # fmt: skip
    with kernel:
        kernel.add_taxi("t0", graph.link_ids[0])
        kernel.step_to(5)
        error = kernel.dispatch("t0", ["no-such-reservation"])
        assert error
        kernel.step_to(20)  # SUMO carries on
        assert [t.id for t in kernel.taxis(["t0"])] == ["t0"]


def test_dynamic_plans_see_a_slowed_link_and_static_ones_do_not(
    small_town: Path, tmp_path: Path
) -> None:
    from cosim.graph import load_link_graph

    graph = load_link_graph(small_town / "network.net.xml.gz")
    busiest = int(np.argmax(graph.length_m))
    edge = graph.link_ids[busiest]
    lanes = " ".join(f"{edge}_{k}" for k in range(int(graph.lanes[busiest])))
    vss = tmp_path / "slow.add.xml"
    vss.write_text(
        f'<additional><variableSpeedSign id="slow" lanes="{lanes}">'
        '<step time="61500" speed="1.5"/></variableSpeedSign></additional>'
    )
    times = {}
    for mode in ("dynamic", "static"):
        # In this process, not supervised: the test reads the loop's oracle afterwards.
        sim = EpochLoop(
            town_config(small_town, **{"dispatch.travel_times": mode, "sim.duration_s": 300}),
            tmp_path / mode, progress=False, sumo_options=["--additional-files", str(vss)],
        )  # fmt: skip
        assert sim.run() == "complete"
        times[mode] = float(sim.plan_oracle.link_time_s[busiest])
    free_s = float(graph.link_time_s(meso=True)[busiest])
    assert times["dynamic"] > 2 * free_s
    assert times["static"] < 1.25 * free_s  # held at the warm-up's speeds, from before the sign


def test_report_compares_runs_and_rejects_unfinished_folders(
    reactive_run: Path, tmp_path: Path
) -> None:
    out = tmp_path / "report"
    result = run_cli("report", reactive_run, reactive_run, "--out", out)
    assert result.returncode == 0, result.stderr
    assert "service rate" in result.stdout and "reactive/dynamic" in result.stdout
    assert (out / "comparison.png").read_bytes()[:4] == b"\x89PNG"
    bad = run_cli("report", tmp_path / "nowhere")
    assert bad.returncode == 2
    assert len(bad.stderr.strip().splitlines()) == 1 and "summary.json" in bad.stderr


def test_run_rejects_an_unknown_policy_in_one_line(tmp_path: Path) -> None:
    result = run_cli("run", "--set", "dispatch.policy=nearest", "--out", tmp_path)
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1 and "dispatch.policy" in result.stderr


def test_fleet_km_are_the_links_the_taxis_drove(reactive_run: Path) -> None:
    """vkt_km is the length (by sumolib) of the links each taxi left, not SUMO's meso
    odometer, which counts about twice that (docs/sumo-notes.md)."""
    import gzip

    import sumolib

    config = load_config(reactive_run / "config.toml")
    net = sumolib.net.readNet(str(config.resolve(config.network.path) / "network.net.xml.gz"))
    driven_m = 0.0
    with gzip.open(reactive_run / "traversals.csv.gz", "rt", newline="") as stream:
        for row in csv.DictReader(stream):
            if row["vehicle"] and np.isfinite(float(row["t_out"] or "nan")):
                driven_m += net.getEdge(row["link"]).getLength()
    summary = json.loads((reactive_run / "summary.json").read_text())
    assert driven_m > 1000
    assert summary["vkt_km"] == pytest.approx(driven_m / 1000, abs=0.011)
    assert 0 <= summary["empty_km"] <= summary["vkt_km"]
    odometer_m = 0.0
    with open(reactive_run / "events.jsonl") as stream:
        for line in stream:
            event = json.loads(line)
            if event.get("event") == "odometers":
                odometer_m += sum(odo for odo, _ in event["taxis"].values())
    assert odometer_m > 1.5 * driven_m  # SUMO 1.28's meso odometer, seen here


def test_the_floor_drives_the_runs_taxi_routes_without_dispatching(reactive_run: Path) -> None:
    """tools/bench_cosim.py's floor: the run's background and each taxi on the links it
    drove, in SUMO alone, over the run's whole simulated span."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import bench_cosim
    from _bench import run_fresh

    line = run_fresh(bench_cosim.floor, str(reactive_run))
    config = load_config(reactive_run / "config.toml")
    summary = json.loads((reactive_run / "summary.json").read_text())
    assert line["sim_time_s"] == config.traffic.warmup_s + summary["sim_time_s"]
    with gzip.open(reactive_run / "traversals.csv.gz", "rt", newline="") as stream:
        moved = {row["vehicle"] for row in csv.DictReader(stream) if row["vehicle"]}
    assert line["taxis_on_fixed_routes"] == len(moved) > 0
    assert line["vehicles_inserted"] > len(moved) and line["wall_time_s"] > 0
    # Its SUMO calls are most of what it does, and never more than all of it.
    assert 0.5 * line["wall_time_s"] < line["sumo_wall_s"] <= line["wall_time_s"]


def test_the_ended_event_tells_the_loops_time_inside_sumo(reactive_run: Path) -> None:
    """The `ended` event carries the wall time the loop spent inside SUMO's start, steps
    and link-state readings: some of the loop's time, not all of it (the dispatcher,
    the recording and the rest are ours)."""
    from cosim.events import Ended, EpochDone, read_events

    events = list(read_events(reactive_run / "events.jsonl"))
    ended = [e for e in events if isinstance(e, Ended)]
    assert len(ended) == 1
    dispatch_s = sum(e.total_s or 0.0 for e in events if isinstance(e, EpochDone))
    assert 0 < ended[0].sumo_wall_s < ended[0].wall_s - dispatch_s


def test_the_floors_taxis_keep_their_run_names_whatever_the_files_row_order(
    reactive_run: Path, tmp_path: Path
) -> None:
    """The floor adds each taxi under its name in the run, on the links it drove in the
    order it entered them, from the time it left its first: the same vehicles from a
    file with the same rows in another order (which differs between identical runs)."""
    import random
    import shutil
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    from bench_cosim import fleet_routes

    from cosim.demand.build import build_demand
    from cosim.simulation import fleet_ids

    config = load_config(reactive_run / "config.toml")
    ids = build_demand(config).graph.link_ids
    with gzip.open(reactive_run / "traversals.csv.gz", "rt", newline="") as stream:
        header, *rows = list(csv.reader(stream))
    random.Random(7).shuffle(rows)
    with gzip.open(tmp_path / "traversals.csv.gz", "wt", newline="") as stream:
        csv.writer(stream).writerows([header, *rows])
    shutil.copy(reactive_run / "config.toml", tmp_path / "config.toml")
    taxis = fleet_routes(reactive_run, config, ids)
    assert fleet_routes(tmp_path, config, ids) == taxis
    # Against the file read directly: each taxi's links in the order it entered them.
    driven: dict[str, list[tuple[float, str, str]]] = {}
    for row in rows:
        if row[3]:
            driven.setdefault(row[3], []).append((float(row[1]), row[0], row[4]))
    assert len(taxis) == len(driven) > 1
    assert {name for name, _, _ in taxis} <= set(fleet_ids(config.fleet.size))
    for name, edges, depart_s in taxis:
        own = sorted(driven[name])
        assert edges[: len(own)] == [link for _, link, _ in own]
        assert edges[len(own):] == ([own[-1][2]] if own[-1][2] else [])
        assert depart_s == max(own[0][0], config.sim.begin_s)


def test_parked_taxis_left_unread_until_rerouted_miss_no_traversal(
    small_town: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The kernel does not read a taxi on its route's last link (parked) until it is
    dispatched or driven again: the same traversals as reading every vehicle every
    step, with far fewer reads of the taxis."""
    import libsumo

    from cosim.traffic.sumo import SumoKernel
    from cosim.traffic.traversals import TRAVERSALS_FILE

    road_id = libsumo.vehicle.getRoadID
    rows, taxi_reads = {}, {}
    for every in (True, False):
        reads = [0]

        def counted(vehicle: str, reads: list[int] = reads) -> str:
            reads[0] += vehicle.startswith("taxi")
            return road_id(vehicle)

        monkeypatch.setattr(libsumo.vehicle, "getRoadID", counted)
        monkeypatch.setattr(SumoKernel, "read_every_vehicle", every)
        out = tmp_path / ("every" if every else "lazy")
        assert EpochLoop(town_config(small_town), out, progress=False).run() == "complete"
        with gzip.open(out / TRAVERSALS_FILE, "rt") as stream:
            rows[every] = sorted(stream.read().splitlines()[1:])
        taxi_reads[every] = reads[0]
    taxi_rows = [r for r in rows[True] if r.split(",")[3].startswith("taxi")]
    assert len(rows[True]) > 1_000 and taxi_rows
    assert rows[False] == rows[True]
    assert taxi_reads[False] < 0.5 * taxi_reads[True]


def test_the_compiled_reads_record_what_the_python_reads_do(
    small_town: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A whole run with taxis (dispatched, rerouted, parked) records the same
    traversals and makes the same decisions with the lazy reads (and the taxis' and
    next edges' reads) compiled as with them in Python."""
    from cosim.traffic import native
    from cosim.traffic.sumo import SumoKernel
    from cosim.traffic.traversals import TRAVERSALS_FILE

    if native.load() is None:
        pytest.skip("no C++ compiler or headers here (test_native checks that they build)")
    chosen = []
    pick = SumoKernel._compiled_reads

    def seen(kernel: SumoKernel) -> object:
        chosen.append(pick(kernel))
        return chosen[-1]

    monkeypatch.setattr(SumoKernel, "_compiled_reads", seen)
    timing = {"total_s", "ilp_s"}  # the epochs' wall-clock times, never the same twice
    rows, events = {}, {}
    for compiled in (True, False):
        monkeypatch.setattr(SumoKernel, "native_reads", compiled)
        out = tmp_path / str(compiled)
        assert EpochLoop(town_config(small_town), out, progress=False).run() == "complete"
        with gzip.open(out / TRAVERSALS_FILE, "rt") as stream:
            rows[compiled] = sorted(stream.read().splitlines()[1:])
        events[compiled] = sorted(
            json.dumps({k: v for k, v in json.loads(line).items()
                        if "wall" not in k and k not in timing}, sort_keys=True)
            for line in (out / "events.jsonl").read_text().splitlines())  # fmt: skip
    assert chosen[0] is not None and chosen[1] is None
    assert sum(r.split(",")[3].startswith("taxi") for r in rows[True]) > 100
    assert rows[True] == rows[False]
    assert sum('"pickup"' in e for e in events[True]) > 10
    assert events[True] == events[False]
