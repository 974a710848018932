"""Soak test: random small scenarios through `cosim run`, each run checked; one JSON line.

Each scenario (reproducible from its seed) is a network from SUMO's
netgenerate (grid, random or spider; random speed, one or two lanes, some
with sidewalks so that lane 0 is no car lane), imported with `cosim
import-net`, and a short co-simulation on it: random fleet size and capacity,
demand from light to far beyond what the fleet can serve, random dispatch
limits and epoch, background traffic from none to heavy, mostly the
`reactive` policy, sometimes `dpgmm`. Each run is `python -m cosim.cli run`
in a fresh process, exactly as a user runs it, and is then checked:

1. status: exit 0 (complete) or 3 (crashed), with summary.json's `status` to
   match; any other exit status is a failure;
2. accounting: served + rejected + unfinished = total, requests.csv has one
   row per request with a status; a request of events.jsonl missing from it,
   or without a status, is a lost request;
3. capacity: in SUMO's personinfo, no taxi ever carries more riders than
   `fleet.capacity`;
4. single pickup: one pickup event per request, one ride per SUMO person;
5. times: served rows carry SUMO's own boarding and alighting times, and
   wait = pickup - request;
6. plans: every plan the policy sent picks its new requests up by their
   pickup limit as it stood then (the pool's, or the rebalancing's relaxed
   one), delivers them within direct time + `dispatch.max_delay_s`, and its
   planned times never go back.

A failed check is counted and reported, never raised: `failed_checks` counts
the checks (of the six) each run failed, `lost_requests` the requests. Served
rows whose SUMO person has no finished ride in personinfo (SUMO died while
writing it, say) are counted apart (`rides_not_in_personinfo`), and so are
SUMO's own "Error:" lines on the runs' stderr (`sumo_errors`). Networks that
`cosim import-net` refuses as bad input (exit 2, e.g. nothing routable) are
skipped. Runs share a route and partition cache of their own, under --out
(removed at the end unless --keep).
Exit status 0 if there was no crash, lost request or failed check, else 1.

Each scenario's line (settings, exit status, faults, problems, seconds) goes to
OUT/scenarios.jsonl as it finishes; its folder is deleted once checked unless
it failed or --keep is given.

Usage: python tools/soak.py [--scenarios N] [--seed S] [--out DIR] [--keep]
       python tools/soak.py --scenario SEED --keep --out DIR   # one scenario again
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import random
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
import xml.etree.ElementTree as ET
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

DEMAND_BEGIN_S = 17 * 3600.0  # the default demand window, 17:00-18:00
TRIPS_PER_LINK_KM_H = 112_500 / 935.5  # the default scenario's trips per hour per km of road
RIDES_PER_TAXI_H = 30.0  # rides one taxi could give in an hour on these small networks, roughly
# New requests per epoch at most, by capacity. On a small network every request can share
# with every other, so a vehicle's trips grow as (new requests) ** capacity: 27 new requests
# for 42 taxis of capacity 4 made an epoch of 400,000 trips that took 200 s to dispatch.
MAX_NEW_PER_EPOCH = {1: 100, 2: 40, 3: 15, 4: 10}
STATUSES = ("served", "rejected", "unfinished")
RUN_TIMEOUT_S = 600.0  # a run this slow is a failure (they take seconds to minutes)
TIME_TOL_S = 0.01  # requests.csv against personinfo (both written to 0.01 s)
WAIT_TOL_S = 0.02  # wait_s against t_pickup - t_request (three roundings to 0.01 s)
PLAN_TOL_S = 1.0  # planned times against limits
ABOUT_KEYS = {"fleet.size", "fleet.capacity", "dispatch.policy", "dispatch.epoch_s",
              "dispatch.max_wait_s", "sim.duration_s"}  # fmt: skip
CHECKS = ("status", "accounting", "capacity", "single_pickup", "times", "plans")


# ------------------------------------------------------------------ scenarios
@dataclass(frozen=True)
class Scenario:
    """One random scenario: a netgenerate network and the knobs of its run. Settings
    that scale with the network (fleet, demand) are made once its size is known."""

    seed: int
    shape: str  # grid, rand or spider
    netgenerate: list[str]
    knobs: dict[str, Any]


def draw_scenario(seed: int) -> Scenario:
    rng = random.Random(seed)
    shape = rng.choice(["grid", "grid", "rand", "spider"])
    net = ["--seed", str(seed)]
    if shape == "grid":
        net += ["--grid", "--grid.number", str(rng.randint(3, 10)),
                "--grid.length", f"{rng.uniform(80, 300):.0f}"]  # fmt: skip
    elif shape == "rand":
        net += ["--rand", "--rand.iterations", str(rng.randint(20, 200))]
    else:
        net += ["--spider", "--spider.arm-number", str(rng.randint(3, 9)),
                "--spider.circle-number", str(rng.randint(2, 6)),
                "--spider.space-radius", f"{rng.uniform(60, 200):.0f}"]  # fmt: skip
    net += ["--default.speed", f"{rng.uniform(8, 25):.1f}"]
    if rng.random() < 0.3:
        net += ["--default.lanenumber", "2"]
    if rng.random() < 0.3:  # lane 0 becomes a sidewalk, whatever the speed
        net += ["--sidewalks.guess", "true", "--sidewalks.guess.max-speed", "50"]
    warmup = rng.choice([60, 120, 180, 300])
    epoch = rng.choice([10, 15, 20, 30, 30, 45, 60])
    knobs = {
        "fleet": math.exp(rng.uniform(math.log(5), math.log(300))),
        "capacity": rng.randint(1, 4),
        "load": math.exp(rng.uniform(math.log(0.05), math.log(5.0))),  # demand / fleet's service
        "background": rng.uniform(0.3, 1.5),  # background trips against the default's density
        "background_scale": 0.0 if rng.random() < 0.3 else round(rng.uniform(0.02, 0.5), 3),
        "max_wait_s": rng.choice([60, 120, 180, 300]),
        "max_delay_s": rng.choice([60, 120, 240, 600, 900]),
        "reject_after_s": rng.choice([60, 150, 300, 600, 900]),
        "epoch_s": epoch,
        "duration_s": max(rng.choice([120, 180, 300, 450, 600]), 2 * epoch),
        "warmup_s": warmup,
        "begin_s": DEMAND_BEGIN_S + warmup + rng.choice([0, 0, 300, 1200]),
        "policy": "dpgmm" if rng.random() < 0.15 else "reactive",
        "travel_times": rng.choice(["dynamic", "dynamic", "static"]),
        "demand_seed": rng.randint(0, 999),
        "sim_seed": rng.randint(0, 999),
    }
    return Scenario(seed, shape, net, knobs)


def run_settings(s: Scenario, net_dir: Path, length_km: float) -> list[str]:
    """The --set values of the scenario's run on its imported network."""
    k = s.knobs
    fleet = max(5, min(int(k["fleet"]), int(20 * length_km)))  # no more than the roads hold
    most_h = MAX_NEW_PER_EPOCH[k["capacity"]] * 3600.0 / k["epoch_s"]
    requests_h = min(k["load"] * fleet * RIDES_PER_TAXI_H, most_h)
    background_h = k["background"] * TRIPS_PER_LINK_KM_H * length_km
    sets = {
        "network.path": str(net_dir),
        "demand.trips_per_hour": round(requests_h + background_h, 1),
        "demand.mod_share": round(requests_h / (requests_h + background_h), 4),
        "demand.seed": k["demand_seed"],
        "fleet.size": fleet,
        "fleet.capacity": k["capacity"],
        "dispatch.policy": k["policy"],
        "dispatch.travel_times": k["travel_times"],
        "dispatch.epoch_s": k["epoch_s"],
        "dispatch.max_wait_s": k["max_wait_s"],
        "dispatch.max_delay_s": k["max_delay_s"],
        "dispatch.reject_after_s": k["reject_after_s"],
        "traffic.background_scale": k["background_scale"],
        "traffic.warmup_s": k["warmup_s"],
        "sim.begin_s": k["begin_s"],
        "sim.duration_s": k["duration_s"],
        "sim.seed": k["sim_seed"],
    }
    if k["policy"] == "dpgmm":  # the partition of a small network, quickly
        sets |= {"partition.points": 2000, "partition.sweeps": 10}
    return [f"{key}={value}" for key, value in sets.items()]


# ------------------------------------------------------------------ reading run files
@dataclass(frozen=True)
class Ride:
    person: str
    vehicle: str
    depart_s: float  # boarding
    arrival_s: float  # alighting; inf if still riding at the end


def read_events(path: Path) -> list[dict[str, Any]]:
    """The events of events.jsonl as dicts; a last line cut short by a crash is skipped."""
    if not path.exists():
        return []
    lines = path.read_text(encoding="utf-8").split("\n")
    events = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            events.append(json.loads(line))
        except ValueError:
            if number < len(lines):  # only the unfinished last line may be broken
                raise ValueError(f"{path}: line {number} is not JSON") from None
    return events


def read_requests(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as stream:
        return list(csv.DictReader(stream))


def read_rides(path: Path) -> tuple[list[Ride], list[str]]:
    """Every taxi ride of SUMO's personinfo output (boarded, finished or not), and the
    person ids in file order (a person listed twice shows twice). A file cut short by a
    crash gives what was written before the cut."""
    rides: list[Ride] = []
    persons: list[str] = []
    if not path.exists():
        return rides, persons
    try:
        for _, elem in ET.iterparse(path):
            if elem.tag != "personinfo":
                continue
            person = elem.get("id", "")
            persons.append(person)
            for ride in elem.iter("ride"):
                vehicle, depart = ride.get("vehicle", ""), _num(ride.get("depart"))
                if vehicle in ("", "NULL") or not depart >= 0:
                    continue  # never boarded
                arrival = _num(ride.get("arrival"))
                rides.append(Ride(person, vehicle, depart, arrival if arrival >= 0 else math.inf))
            elem.clear()
    except ET.ParseError:
        pass
    return rides, persons


def _num(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


# ------------------------------------------------------------------ checks
@dataclass
class Verdict:
    """What the checks found in one run."""

    requests: int = 0
    lost: list[str] = field(default_factory=list)  # request ids
    problems: dict[str, list[str]] = field(default_factory=dict)  # check -> what failed
    rides_unmatched: int = 0  # served rows whose SUMO person has no finished ride on file

    def fail(self, check: str, message: str) -> None:
        self.problems.setdefault(check, []).append(message)

    @property
    def failed(self) -> list[str]:
        return [c for c in CHECKS if self.problems.get(c)]

    def first(self) -> str:
        check = self.failed[0]
        more = len(self.problems[check]) - 1
        return f"{check}: {self.problems[check][0]}" + (f" (+{more} more)" if more else "")


def check_status(
    v: Verdict, exit_status: int, summary: dict[str, Any] | None, message: str = ""
) -> None:
    """1. exit 0 with a complete summary, or 3 (a crash, counted apart) with a crashed one.
    `message` is the run's last line on stderr."""
    if exit_status not in (0, 3):
        v.fail("status", f"cosim run exited {exit_status}: {message}")
    if summary is None:
        v.fail("status", "summary.json is missing or does not parse")
        return
    want = {0: "complete", 3: "crashed"}.get(exit_status)
    if want is not None and summary.get("status") != want:
        v.fail("status", f"exit {exit_status} but summary.json status {summary.get('status')!r}")


def check_accounting(
    v: Verdict, summary: dict[str, Any] | None, rows: list[dict[str, str]] | None,
    events: list[dict[str, Any]],
) -> None:  # fmt: skip
    """2. every request ends in exactly one status, in summary.json and in requests.csv."""
    known = [e["request"] for e in events if e.get("event") == "known"]
    v.requests = len(known)
    if summary is not None:
        parts = [summary.get(f"requests_{s}") for s in STATUSES]
        total = summary.get("requests_total")
        if any(not isinstance(n, int) for n in [*parts, total]):
            v.fail("accounting", f"summary.json request counts missing: {parts} of {total}")
        elif sum(parts) != total:  # type: ignore[arg-type]
            v.fail("accounting", f"served + rejected + unfinished = {parts} != total {total}")
        elif total != len(known):
            v.fail("accounting", f"requests_total {total} but {len(known)} known in events")
    if rows is None:
        v.lost += known
        if known:
            v.fail("accounting", "requests.csv is missing")
        return
    ids = [r.get("request_id", "") for r in rows]
    if summary is not None and len(rows) != summary.get("requests_total"):
        v.fail("accounting", f"{len(rows)} rows in requests.csv, "
                             f"requests_total {summary.get('requests_total')}")  # fmt: skip
    duplicated = sorted(rid for rid, n in Counter(ids).items() if n > 1)
    if duplicated:
        v.fail("accounting", f"request ids listed twice in requests.csv: {duplicated[:5]}")
    status = {r.get("request_id", ""): r.get("status", "") for r in rows}
    unknown = sorted(set(ids) - set(known))
    if unknown:
        v.fail("accounting", f"requests.csv lists requests never known: {unknown[:5]}")
    lost = [rid for rid in known if status.get(rid) not in STATUSES]
    if lost:
        v.lost += lost
        v.fail("accounting", f"{len(lost)} lost requests (missing or no status): {lost[:5]}")


# At a stop where one rider alights and another boards, personinfo may put the boarding
# a step before the alighting rider's arrival (a city run: taxi1189's rider boarded at
# 63062 s on the link where the one it replaced arrived at 63063 s, at capacity 4), while
# SUMO lets nobody board a full vehicle (MSBaseVehicle::allowsBoarding). So an
# alighting counts from one step before its recorded arrival.
ALIGHT_SLACK_S = 1.0


def check_capacity(v: Verdict, rides: list[Ride], capacity: int) -> None:
    """3. riders per taxi never exceed its capacity (alightings first at equal times,
    and from `ALIGHT_SLACK_S` before their recorded arrival)."""
    by_vehicle: dict[str, list[tuple[float, int]]] = {}
    for r in rides:
        changes = by_vehicle.setdefault(r.vehicle, [])
        changes += [(r.depart_s, +1), (r.arrival_s - ALIGHT_SLACK_S, -1)]
    for vehicle, changes in sorted(by_vehicle.items()):
        aboard = 0
        for t_s, change in sorted(changes):  # -1 sorts before +1 at the same time
            aboard += change
            if aboard > capacity:
                v.fail("capacity", f"{vehicle} carries {aboard} > {capacity} at t={t_s:g}")
                break


def check_single_pickup(
    v: Verdict, events: list[dict[str, Any]], rides: list[Ride], persons: list[str]
) -> None:
    """4. no customer picked up twice or by two taxis."""
    pickups = Counter(e.get("request") for e in events if e.get("event") == "pickup")
    twice = sorted(str(rid) for rid, n in pickups.items() if n > 1)
    if twice:
        v.fail("single_pickup", f"picked up more than once (events): {twice[:5]}")
    ridden = Counter(r.person for r in rides)
    twice = sorted(p for p, n in ridden.items() if n > 1)
    if twice:
        v.fail("single_pickup", f"more than one ride in personinfo: {twice[:5]}")
    listed = sorted(p for p, n in Counter(persons).items() if n > 1)
    if listed:
        v.fail("single_pickup", f"listed more than once in personinfo: {listed[:5]}")


def person_of(events: Iterable[dict[str, Any]]) -> dict[str, str]:
    """request -> its SUMO person at the end (the request id unless it was added again)."""
    out: dict[str, str] = {}
    for e in events:
        if e.get("event") == "known":
            out[e["request"]] = e["request"]
        elif e.get("event") == "release" and e.get("person"):
            out[e["request"]] = e["person"]
    return out


def check_times(
    v: Verdict, rows: list[dict[str, str]], rides: list[Ride], persons: dict[str, str]
) -> None:
    """5. requests.csv's pickup and dropoff are SUMO's; wait = pickup - request."""
    finished = {r.person: r for r in rides if math.isfinite(r.arrival_s)}
    for row in rows:
        rid = row.get("request_id", "")
        t_request, t_pickup = _num(row.get("t_request")), _num(row.get("t_pickup"))
        if row.get("status") == "served":
            t_dropoff = _num(row.get("t_dropoff"))
            if not (t_request <= t_pickup <= t_dropoff):
                v.fail(
                    "times",
                    f"{rid}: served but request {row.get('t_request')}, "
                    f"pickup {row.get('t_pickup')}, dropoff {row.get('t_dropoff')}",
                )
                continue
            ride = finished.get(persons.get(rid, rid))
            if ride is None:
                v.rides_unmatched += 1
            elif (abs(t_pickup - ride.depart_s) > TIME_TOL_S
                  or abs(t_dropoff - ride.arrival_s) > TIME_TOL_S
                  or row.get("vehicle") != ride.vehicle):  # fmt: skip
                v.fail("times", f"{rid}: requests.csv {row.get('vehicle')} {t_pickup:g}-"
                                f"{t_dropoff:g}, personinfo {ride.vehicle} "
                                f"{ride.depart_s:g}-{ride.arrival_s:g}")  # fmt: skip
        if math.isfinite(t_pickup):
            wait = _num(row.get("wait_s"))
            if not abs(wait - (t_pickup - t_request)) <= WAIT_TOL_S:
                v.fail(
                    "times",
                    f"{rid}: wait_s {row.get('wait_s')} != pickup "
                    f"{row.get('t_pickup')} - request {row.get('t_request')}",
                )


def check_plans(v: Verdict, events: list[dict[str, Any]], max_delay_s: float) -> None:
    """6. each plan the policy sent met its new requests' limits as they stood then.

    A request's pickup limit is the one of its "pool" event, or the later one a
    rebalancing plan relaxed it to (the `relaxed` of a dispatch event, which the
    request keeps: the ledger's rule). Its ride limit is its planning direct time
    plus max delay. Stops list each new request twice, pickup then dropoff.
    """
    limit: dict[str, float] = {}
    direct: dict[str, float] = {}
    for e in events:
        kind = e.get("event")
        if kind == "pool":
            limit[e["request"]] = _json_num(e.get("latest_pickup_s"))
            direct[e["request"]] = _json_num(e.get("plan_direct_s"))
            continue
        if kind != "dispatch":
            continue
        relaxed = e.get("relaxed") or {}
        for rid, value in relaxed.items():
            limit[rid] = _json_num(value)
        if e.get("repair") or not e.get("pickups"):
            continue
        stops, planned = list(e.get("stops", [])), [_json_num(t) for t in e.get("planned_s", [])]
        where = f"{e.get('vehicle')} at t={e.get('t')}"
        if len(stops) != len(planned):
            v.fail("plans", f"{where}: {len(stops)} stops, {len(planned)} planned times")
            continue
        # A pickup is planned at the start of its link; the plan's own clock (and the
        # direct time) runs from the link's end, that link's time later.
        seen: set[str] = set()
        link_s = e.get("pickup_link_s") or {}
        for i, rid in enumerate(stops):
            if rid in link_s and rid not in seen and stops.count(rid) == 2:
                planned[i] += float(link_s[rid])
            seen.add(rid)
        back = [i for i in range(1, len(planned)) if planned[i] < planned[i - 1] - 1e-6]
        if back:
            v.fail("plans", f"{where}: planned time goes back at stop {back[0]}: {planned}")
        for rid in e["pickups"]:
            at = [i for i, s in enumerate(stops) if s == rid]
            if len(at) != 2:
                v.fail("plans", f"{where}: new request {rid} at {len(at)} stops, not 2")
                continue
            pick, drop = planned[at[0]], planned[at[1]]
            latest = limit.get(rid, math.nan)
            if not pick <= latest + PLAN_TOL_S:
                v.fail("plans", f"{where}: {rid} planned pickup {pick:.1f} after its "
                                f"limit {latest:.1f}")  # fmt: skip
            ride_limit = direct.get(rid, math.nan) + max_delay_s
            if rid not in relaxed and not drop - pick <= ride_limit + PLAN_TOL_S:
                v.fail("plans", f"{where}: {rid} planned ride {drop - pick:.1f} s over its "
                                f"limit {ride_limit:.1f} s")  # fmt: skip


def _json_num(value: Any) -> float:
    return math.nan if value is None else float(value)


def check_run(
    run_dir: Path, exit_status: int, message: str = ""
) -> tuple[Verdict, dict[str, Any] | None]:
    """All checks on one run's folder (`message`: the run's last line on stderr); returns
    the verdict and summary.json (if readable)."""
    v = Verdict()
    summary: dict[str, Any] | None
    try:
        summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        summary = None
    check_status(v, exit_status, summary, message)
    try:
        events = read_events(run_dir / "events.jsonl")
    except (OSError, ValueError) as exc:
        v.fail("accounting", f"events.jsonl unreadable: {exc}")
        events = []
    try:
        rows: list[dict[str, str]] | None = read_requests(run_dir / "requests.csv")
    except OSError:
        rows = None
    check_accounting(v, summary, rows, events)
    config = _config(run_dir / "config.toml")
    rides, persons = read_rides(run_dir / "sumo" / "personinfo.xml")
    check_capacity(v, rides, int(config.get("fleet", {}).get("capacity", 4)))
    check_single_pickup(v, events, rides, persons)
    check_times(v, rows or [], rides, person_of(events))
    check_plans(v, events, float(config.get("dispatch", {}).get("max_delay_s", math.inf)))
    return v, summary


def _config(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return {}


# ------------------------------------------------------------------ running
@dataclass
class Result:
    seed: int
    folder: Path
    skipped: str = ""  # why the network was not used
    exit_status: int | str | None = None  # of cosim run ("timeout" if it was killed)
    message: str = ""  # the last line cosim run wrote to stderr
    verdict: Verdict = field(default_factory=Verdict)
    faults: dict[str, int] = field(default_factory=dict)
    about: dict[str, Any] = field(default_factory=dict)  # the network and the run's settings
    seconds: float = 0.0
    sumo_errors: list[str] = field(default_factory=list)  # SUMO's "Error:" lines on stderr

    @property
    def crashed(self) -> bool:
        return self.exit_status == 3

    @property
    def bad(self) -> bool:
        return bool(self.verdict.failed or self.verdict.lost) or self.crashed

    def first_failure(self) -> str:
        if self.verdict.failed:
            return self.verdict.first()
        return f"crashed: {self.message}" if self.crashed else ""

    def line(self) -> dict[str, Any]:
        """The scenario's line of scenarios.jsonl."""
        v = self.verdict
        return {"seed": self.seed, "seconds": round(self.seconds, 1), **self.about,
                "skipped": self.skipped, "exit_status": self.exit_status,
                "requests": v.requests, "lost": len(v.lost), "faults": self.faults,
                "problems": {c: p[:3] for c, p in v.problems.items()},
                "rides_not_in_personinfo": v.rides_unmatched,
                "sumo_errors": len(self.sumo_errors),
                "sumo_errors_first": self.sumo_errors[:3]}  # fmt: skip


def run_scenario(s: Scenario, folder: Path, env: dict[str, str], result: Result) -> None:
    """Generate, import, run and check one scenario in `folder`, into `result`."""
    from cosim.network.netconvert import sumo_binary, sumo_home

    folder.mkdir(parents=True, exist_ok=True)
    net_file, net_dir, run_dir = folder / "net.net.xml", folder / "net", folder / "run"
    env = dict(env, SUMO_HOME=str(sumo_home()))
    commands = [[str(sumo_binary("netgenerate")), *s.netgenerate, "-o", str(net_file)],
                _cosim("import-net", str(net_file), "--out", str(net_dir))]  # fmt: skip
    for step, command in zip(("netgenerate", "import-net"), commands, strict=True):
        _write_commands(folder, commands)
        status, stderr = _call(command, env, folder / f"{step}.stderr.txt")
        if step == "import-net" and status == 2:  # bad input: a network too small, say
            result.skipped = _last_line(stderr)
            return
        if status != 0:
            result.verdict.fail("status", f"{step} exited {status}: {_last_line(stderr)}")
            return
    network = json.loads((net_dir / "network.json").read_text(encoding="utf-8"))
    sets = run_settings(s, net_dir, float(network["length_km"]))
    result.about |= {"links": network["n_links"], "km": network["length_km"]}
    result.about |= {k.split(".")[1]: v for k, v in (item.split("=", 1) for item in sets)
                     if k in ABOUT_KEYS}  # fmt: skip
    run = _cosim("run", "--out", str(run_dir))
    for item in sets:
        run += ["--set", item]
    commands.append(run)
    _write_commands(folder, commands)
    status, stderr = _call(run, env, folder / "run.stderr.txt", timeout_s=RUN_TIMEOUT_S)
    result.exit_status = "timeout" if status is None else status
    result.message = _last_line(stderr)
    result.sumo_errors = sumo_errors(stderr)
    if status is None:
        result.verdict.fail("status", f"cosim run took over {RUN_TIMEOUT_S:g} s (killed)")
        return
    result.verdict, summary = check_run(run_dir, status, result.message)
    result.faults = dict((summary or {}).get("faults") or {})


def sumo_errors(stderr: str) -> list[str]:
    """SUMO's "Error: ..." messages in a run's stderr (written into the progress bar's line,
    so found anywhere in a line)."""
    return re.findall(r"Error: [^\r\n]*", stderr)


def _cosim(*args: str) -> list[str]:
    return [sys.executable, "-m", "cosim.cli", *args]


def _write_commands(folder: Path, commands: list[list[str]]) -> None:
    """The scenario's command lines, to run it again by hand."""
    (folder / "commands.sh").write_text("".join(shlex.join(c) + "\n" for c in commands))


def _call(
    command: list[str], env: dict[str, str], stderr_file: Path, *, timeout_s: float | None = None
) -> tuple[int | None, str]:
    """Run `command` in a session of its own (so a timeout ends its children too); its exit
    status (None if it timed out) and stderr, which is also saved to `stderr_file`."""
    with open(stderr_file, "w+", encoding="utf-8") as err:
        proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=err, env=env,
                                start_new_session=True)  # fmt: skip
        try:
            status: int | None = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            status = None
        err.seek(0)
        return status, err.read()


def _last_line(text: str) -> str:
    lines = [line for line in text.replace("\r", "\n").splitlines() if line.strip()]
    return lines[-1].strip()[:300] if lines else ""


def scenario_seeds(seed: int, n: int) -> Iterator[int]:
    return (seed * 100_000 + i for i in range(n))


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenarios", type=int, default=20, metavar="N")
    parser.add_argument("--seed", type=int, default=0, metavar="S")
    parser.add_argument(
        "--scenario",
        type=int,
        action="append",
        default=[],
        metavar="SEED",
        help="run this scenario seed (repeatable) instead of --scenarios",
    )
    parser.add_argument("--out", type=Path, metavar="DIR", help="default: a temporary folder")
    parser.add_argument(
        "--keep",
        action="store_true",
        help="keep every run folder (those of failing runs are always kept)",
    )
    args = parser.parse_args()

    from tqdm import tqdm

    started = time.perf_counter()
    root = args.out or Path(tempfile.mkdtemp(prefix="cosim-soak-"))
    root.mkdir(parents=True, exist_ok=True)
    # Route and partition caches of the soak's own: its networks are used once.
    env = dict(os.environ, COSIM_CACHE_DIR=str(root / "cache"))
    seeds = args.scenario or list(scenario_seeds(args.seed, args.scenarios))
    results: list[Result] = []
    bar = tqdm(seeds, unit="scenario", desc="soak", file=sys.stderr)
    for seed in bar:
        scenario = draw_scenario(seed)
        result = Result(seed, root / f"s{seed}", about={"shape": scenario.shape})
        t0 = time.perf_counter()
        run_scenario(scenario, result.folder, env, result)
        result.seconds = time.perf_counter() - t0
        results.append(result)
        with open(root / "scenarios.jsonl", "a", encoding="utf-8") as log:
            log.write(json.dumps(result.line()) + "\n")
        if not result.bad and not args.keep:
            shutil.rmtree(result.folder, ignore_errors=True)
        bar.set_postfix(
            bad=sum(r.bad for r in results), skipped=sum(bool(r.skipped) for r in results)
        )
    bar.close()
    ran = [r for r in results if not r.skipped]
    faults: Counter[str] = Counter()
    for r in ran:
        faults.update(r.faults)
    bad = [r for r in ran if r.bad]
    line = {
        "scenarios": len(results),
        "skipped": len(results) - len(ran),
        "requests": sum(r.verdict.requests for r in ran),
        "lost_requests": sum(len(r.verdict.lost) for r in ran),
        "crashes": sum(r.crashed for r in ran),
        "failed_checks": sum(len(r.verdict.failed) for r in ran),
        "rides_not_in_personinfo": sum(r.verdict.rides_unmatched for r in ran),
        "sumo_errors": sum(len(r.sumo_errors) for r in ran),
        "faults": dict(sorted(faults.items())),
        "exit_statuses": dict(sorted(Counter(str(r.exit_status) for r in ran
                                             if r.exit_status is not None).items())),
        "seconds": round(time.perf_counter() - started, 1),
        "failures": [
            {"seed": r.seed, "check": r.first_failure(), "folder": str(r.folder)}
            for r in bad
        ],
    }  # fmt: skip
    if not args.keep:
        shutil.rmtree(root / "cache", ignore_errors=True)
        if not args.out and not bad:
            shutil.rmtree(root, ignore_errors=True)
    if bad:
        print(
            f"soak: the failing scenarios' folders are kept under {root} (rerun one with "
            "--scenario SEED, or by its commands.sh)",
            file=sys.stderr,
        )
    print(json.dumps(line), flush=True)
    return 1 if line["crashes"] or line["lost_requests"] or line["failed_checks"] else 0


if __name__ == "__main__":
    sys.exit(main())
