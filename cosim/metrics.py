"""Service metrics from what SUMO did: pure functions over the run's records.

The inputs are the per-request outcomes (request time, pickup and dropoff as
SUMO reported them) and each taxi's odometer log (a reading at every pickup
and dropoff, with the number of passengers after it). Plans never enter: a
run of SUMO's own dispatchers is scored by the same code.
"""

from __future__ import annotations

import itertools
import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

STATUSES = ("served", "rejected", "unfinished")
REQUEST_COLUMNS = ["request_id", "t_request", "origin_link", "dest_link", "status", "vehicle",
                   "t_pickup", "t_dropoff", "wait_s", "delay_s", "direct_s"]  # fmt: skip


@dataclass(frozen=True)
class Outcome:
    """One request at the end of a run (a row of requests.csv, plus its reason)."""

    request_id: str
    t_request: float
    origin_link: str
    dest_link: str
    status: str  # one of STATUSES
    vehicle: str
    t_pickup: float  # nan if never picked up
    t_dropoff: float  # nan if never dropped off
    direct_s: float  # origin -> destination at request time
    reason: str = ""

    @property
    def wait_s(self) -> float:
        return self.t_pickup - self.t_request

    @property
    def delay_s(self) -> float:
        return (self.t_dropoff - self.t_pickup) - self.direct_s

    def row(self) -> list[Any]:
        def num(x: float) -> str:
            return "" if math.isnan(x) else f"{x:.2f}"

        return [self.request_id, f"{self.t_request:.2f}", self.origin_link, self.dest_link,
                self.status, self.vehicle, num(self.t_pickup), num(self.t_dropoff),
                num(self.wait_s), num(self.delay_s), num(self.direct_s)]  # fmt: skip


def sumo_rides(personinfo: Path) -> dict[str, tuple[float, float, str]]:
    """person -> (boarding, alighting, vehicle) of each finished taxi ride in SUMO's
    personinfo output: SUMO's own record of the pickups and dropoffs."""
    rides: dict[str, tuple[float, float, str]] = {}
    if not personinfo.exists():
        return rides
    for _, elem in ET.iterparse(personinfo):
        if elem.tag == "personinfo":
            for ride in elem.iter("ride"):
                if ride.get("vehicle") and ride.get("arrival") not in (None, "-1", "-1.00"):
                    rides[elem.get("id", "")] = (float(ride.get("depart", "nan")),
                                                 float(ride.get("arrival", "nan")),
                                                 ride.get("vehicle", ""))  # fmt: skip
            elem.clear()
    return rides


@dataclass(frozen=True)
class Reading:
    t_s: float
    odometer_m: float
    passengers: int  # on board after this reading


def distances_m(log: Mapping[str, Sequence[Reading]]) -> tuple[float, float, int]:
    """Total and empty distance over all taxis, and how many taxis carried anyone.

    Between two readings a taxi carries the passengers of the first one, so a
    stretch counts as empty when that number is 0.
    """
    total = empty = 0.0
    used = 0
    for readings in log.values():
        if not readings:
            continue
        used += any(r.passengers > 0 for r in readings)
        total += readings[-1].odometer_m - readings[0].odometer_m
        for a, b in itertools.pairwise(readings):
            if a.passengers == 0:
                empty += b.odometer_m - a.odometer_m
    return total, empty, used


def summarize(
    outcomes: Sequence[Outcome], log: Mapping[str, Sequence[Reading]], *, max_wait_s: float,
    max_delay_s: float, dispatch_times_s: Sequence[float], customers_per_vehicle: Sequence[float],
    fleet_size: int, epochs: int, sim_time_s: float, wall_time_s: float, policy: str,
    travel_times: str, network: str, seed: int,
) -> dict[str, Any]:  # fmt: skip
    """The keys of summary.json (DESIGN.md section 2)."""
    counts = {s: sum(o.status == s for o in outcomes) for s in STATUSES}
    served = [o for o in outcomes if o.status == "served"]
    wait = np.array([o.wait_s for o in served])
    delay = np.array([o.delay_s for o in served])
    ontime = [o for o in served if o.wait_s <= max_wait_s and o.delay_s <= max_delay_s]
    total_m, empty_m, used = distances_m(log)
    n = len(outcomes)
    decided = counts["served"] + counts["rejected"]
    times = np.array(dispatch_times_s, dtype=float)

    def stat(values: np.ndarray, fn: Any) -> float | None:
        return round(float(fn(values)), 3) if values.size else None

    return {
        "requests_total": n,
        "requests_served": counts["served"],
        "requests_rejected": counts["rejected"],
        "requests_unfinished": counts["unfinished"],
        "service_rate": round(counts["served"] / n, 4) if n else None,
        # Of the requests whose fate is known (served or rejected): served within both limits.
        "ontime_rate": round(len(ontime) / decided, 4) if decided else None,
        "ontime_share_of_requests": round(len(ontime) / n, 4) if n else None,
        "wait_mean_s": stat(wait, np.mean),
        "wait_p95_s": stat(wait, lambda v: np.percentile(v, 95)),
        "delay_mean_s": stat(delay, np.mean),
        "customers_per_vehicle_mean": stat(np.array(customers_per_vehicle, float), np.mean),
        "distance_per_served_km": round(total_m / 1000 / len(served), 3) if served else None,
        "vkt_km": round(total_m / 1000, 2),
        "empty_km": round(empty_m / 1000, 2),
        "fleet_size": fleet_size,
        "vehicles_used": used,
        "epochs": epochs,
        "dispatch_time_p50_s": stat(times, np.median),
        "dispatch_time_p95_s": stat(times, lambda v: np.percentile(v, 95)),
        "sim_time_s": sim_time_s,
        "wall_time_s": round(wall_time_s, 2),
        "policy": policy,
        "travel_times": travel_times,
        "network": network,
        "seed": seed,
        "rejected_reasons": _reasons(o for o in outcomes if o.status == "rejected"),
        "unfinished_reasons": _reasons(o for o in outcomes if o.status == "unfinished"),
    }


def _reasons(outcomes: Any) -> dict[str, int]:
    out: dict[str, int] = {}
    for o in outcomes:
        out[o.reason] = out.get(o.reason, 0) + 1
    return out
