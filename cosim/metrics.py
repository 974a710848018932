"""Service metrics from what SUMO did: pure functions over the run's events.

`RunEvents` replays events.jsonl (`cosim.events`) into the request ledger,
each taxi's odometer log (a reading at every pickup and dropoff, with the
number of passengers after it), the epochs and the faults. `outcomes` turns
the ledger into per-request outcomes (request time, pickup and dropoff as
SUMO reported them), and `summarize` those into summary.json's keys. Plans
never enter: a run of SUMO's own dispatchers is scored by the same code, and
so is a run whose SUMO crashed, over the events it left.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cosim.adherence import Adherence, adherence_summary
from cosim.events import (
    DroppedOff,
    Ended,
    EpochDone,
    Event,
    Fault,
    JamCleared,
    Odometers,
    Phase,
    PickedUp,
    Started,
)
from cosim.ledger import Ledger, State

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


def driven_log(
    log: Mapping[str, Sequence[Reading]], traversals: Mapping[str, Sequence[tuple[str, float,
    float]]], length_m: Mapping[str, float],
) -> dict[str, list[Reading]]:  # fmt: skip
    """The odometer log with each reading replaced by the length of the links the taxi
    had left by then. SUMO 1.28's meso odometer (`vehicle.getDistance`) counts about
    twice the distance driven (docs/sumo-notes.md); the links a taxi left are what it
    drove, at the resolution of a link."""
    out = {}
    for taxi, readings in log.items():
        left = sorted((t_out, length_m.get(link, 0.0)) for link, _, t_out in
                      traversals.get(taxi, ()) if math.isfinite(t_out))  # fmt: skip
        times = np.array([t for t, _ in left])
        cumulative = np.concatenate([[0.0], np.cumsum([m for _, m in left])])
        out[taxi] = [Reading(r.t_s, float(cumulative[np.searchsorted(times, r.t_s, "right")]),
                             r.passengers) for r in readings]  # fmt: skip
    return out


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


STATUSES_OF_RUN = ("complete", "interrupted", "crashed")


@dataclass
class RunEvents:
    """A run's events, replayed: what the outputs are computed from."""

    started: Started | None = None
    ledger: Ledger = field(default_factory=Ledger)
    log: dict[str, list[Reading]] = field(default_factory=dict)
    epochs: list[EpochDone] = field(default_factory=list)
    faults: dict[str, int] = field(default_factory=dict)
    ended: Ended | None = None
    last_t_s: float = math.nan
    last_phase: str = ""
    adherence: Adherence = field(default_factory=Adherence)
    background_removed: int = 0  # stuck background vehicles taken out of SUMO

    @classmethod
    def replay(cls, events: Iterable[Event]) -> RunEvents:
        run = cls()
        for event in events:
            run.apply(event)
        return run

    def apply(self, event: Event) -> None:
        self.ledger.apply(event)
        self.adherence.apply(event)
        self.last_t_s = event.t
        if isinstance(event, Started):
            self.started = event
        elif isinstance(event, Phase):
            self.last_phase = event.phase
        elif isinstance(event, (PickedUp, DroppedOff)):
            begin = self.started.begin_s if self.started else event.t
            log = self.log.setdefault(event.vehicle, [Reading(begin, 0.0, 0)])
            aboard = log[-1].passengers + (1 if isinstance(event, PickedUp) else -1)
            if math.isfinite(event.odometer_m):
                log.append(Reading(event.t, event.odometer_m, max(aboard, 0)))
        elif isinstance(event, Odometers):
            for taxi, (odo, aboard) in event.taxis.items():
                begin = self.started.begin_s if self.started else event.t
                self.log.setdefault(taxi, [Reading(begin, 0.0, 0)]).append(
                    Reading(event.t, float(odo), int(aboard))
                )
        elif isinstance(event, EpochDone):
            self.epochs.append(event)
        elif isinstance(event, Fault):
            self.faults[event.fault] = self.faults.get(event.fault, 0) + 1
        elif isinstance(event, Ended):
            self.ended = event
        elif isinstance(event, JamCleared):
            self.background_removed += event.vehicles


NOT_PICKED_UP = "not picked up by the end of the run"
ON_BOARD_AT_END = "on board at the end of the run"
NOT_YET_REQUESTED = "its request time was not reached"
_WHEN = {"complete": "by the end of the run", "interrupted": "when the run was interrupted",
         "crashed": "when SUMO crashed"}  # fmt: skip


def outcomes(
    ledger: Ledger, *, status: str = "complete",
    rides: Mapping[str, tuple[float, float, str]] | None = None, drained: bool = False,
    direct_s: Mapping[str, float] | None = None,
) -> list[Outcome]:  # fmt: skip
    """Each request's outcome, in request order. `rides` (SUMO person -> boarding,
    alighting, vehicle: SUMO's own record) replace the times the events saw for
    the rides SUMO finished; `status` (and `drained`: the run had a drain) words
    the reasons of unfinished ones. `direct_s` (request -> direct time, the
    realized ruler of `cosim.ruler`) replaces the direct times taken at joining."""
    when = _WHEN.get(status, "by the end of the run")
    if status == "complete" and drained:
        when = "by the end of the drain (sim.drain_s)"
    out = []
    for r in sorted(ledger.records.values(), key=lambda r: (r.t_request_s, r.id)):
        pickup, dropoff, vehicle = r.t_pickup_s, r.t_dropoff_s, r.vehicle
        if r.state is State.SERVED:
            result, reason = "served", ""
            if rides and r.person in rides:
                pickup, dropoff, vehicle = rides[r.person]
        elif r.state is State.REJECTED:
            result, reason = "rejected", r.reason
        else:
            result = "unfinished"
            if r.state is State.ONBOARD:
                reason = f"on board {when}"
            elif r.state is State.FUTURE and status != "complete":
                reason = f"{NOT_YET_REQUESTED} {when}"
            else:
                reason = f"not picked up {when}"
        if result != "served":
            dropoff = math.nan
        direct = direct_s.get(r.id, r.direct_s) if direct_s is not None else r.direct_s
        out.append(Outcome(r.id, r.t_request_s, r.origin, r.destination, result, vehicle,
                           pickup, dropoff, direct, reason))  # fmt: skip
    return out


def summarize_run(
    run: RunEvents, *, status: str, max_wait_s: float, max_delay_s: float, wall_time_s: float,
    rides: Mapping[str, tuple[float, float, str]] | None = None,
    traversals: Mapping[str, Sequence[tuple[str, float, float]]] | None = None,
    direct_s: Mapping[str, float] | None = None,
) -> tuple[list[Outcome], dict[str, Any]]:  # fmt: skip
    """The outcomes and summary.json of a replayed run ended with `status`
    (`traversals`: each taxi's links driven, for the route match; `direct_s`: the
    realized ruler's direct times, see `outcomes`)."""
    if status not in STATUSES_OF_RUN:
        raise ValueError(f"unknown run status {status!r}")
    s = run.started
    results = outcomes(run.ledger, status=status, rides=rides,
                       drained=bool(s and s.drain_s > 0), direct_s=direct_s)  # fmt: skip
    decided = [e for e in run.epochs if e.total_s is not None]
    begin = s.begin_s if s else math.nan
    summary = summarize(
        results, run.log, max_wait_s=max_wait_s, max_delay_s=max_delay_s,
        dispatch_times_s=[float(e.total_s) for e in decided if e.total_s is not None],
        customers_per_vehicle=[e.occupancy for e in run.epochs],
        fleet_size=s.fleet_size if s else 0, epochs=len(run.epochs),
        sim_time_s=round(run.last_t_s - s.begin_s, 2) if s else 0.0, wall_time_s=wall_time_s,
        policy=s.policy if s else "", travel_times=s.travel_times if s else "",
        network=s.network if s else "", seed=s.seed if s else 0,
    )  # fmt: skip
    served = {o.request_id: (o.t_pickup, o.t_dropoff) for o in results if o.status == "served"}
    summary.update(adherence_summary(run.adherence, served, traversals))
    # The ruler delay is measured against: realized after the run (cosim.ruler), or, without
    # a traversal record, the live link times when the request joined the pool.
    summary["direct_ruler"] = "realized" if direct_s is not None else "live_at_join"
    summary["status"] = status
    summary["simulated_to_s"] = round(run.last_t_s - begin, 2) if s else None
    # How long the run went on after its request window to decide what was open.
    summary["drain_simulated_s"] = round(max(run.last_t_s - s.end_s, 0.0), 2) if s else None
    summary["teleports"] = run.ended.teleports if run.ended else None
    summary["background_removed"] = run.background_removed
    # The idle fleet while requests arrive (the paper's "idle vehicles kept").
    window = [e.idle_share for e in run.epochs if s and s.begin_s < e.t <= s.end_s]
    summary["idle_share_mean"] = round(sum(window) / len(window), 4) if window else None
    summary["faults"] = dict(sorted(run.faults.items()))
    # Served rides SUMO's person records lack (SUMO died before writing them): their
    # times are the events', a step or two later than SUMO's own.
    summary["rides_timed_by_events"] = sum(
        1 for r in run.ledger.records.values()
        if r.state is State.SERVED and rides is not None and r.person not in rides
    )
    return results, summary
