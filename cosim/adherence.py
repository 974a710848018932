"""Plan adherence: what the plans said against what SUMO drove.

Pure functions over the run's events (`Dispatched` carries each plan's stop
times and its route) and the taxis' link traversals (traversals.csv.gz). Per
request it keeps the plan it was assigned in and the last plan before its
pickup (and before its dropoff); per served ride, whether anyone else was on
board, and the links the taxi drove from pickup to dropoff.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cosim.events import Dispatched, DroppedOff, Event, Known, PickedUp

NAN = math.nan


@dataclass
class PlannedRide:
    """One request's plans, and what happened."""

    origin: str
    destination: str
    first_pickup_s: float = NAN  # in the plan that assigned it
    first_dropoff_s: float = NAN
    pickup_s: float = NAN  # in the last plan before the pickup
    dropoff_s: float = NAN  # in the last plan before the dropoff
    ride_s: float = NAN  # planned dropoff - pickup, in the last plan before the pickup
    path: list[str] = field(default_factory=list)  # planned links, origin to destination
    vehicle: str = ""
    t_pickup_s: float = NAN
    t_dropoff_s: float = NAN
    solo: bool = True  # nobody else on board at any time of the ride


@dataclass
class Adherence:
    """Replays the events that say what was planned and what happened."""

    rides: dict[str, PlannedRide] = field(default_factory=dict)
    aboard: dict[str, set[str]] = field(default_factory=dict)  # vehicle -> requests

    @classmethod
    def replay(cls, events: Iterable[Event]) -> Adherence:
        out = cls()
        for event in events:
            out.apply(event)
        return out

    def apply(self, event: Event) -> None:
        if isinstance(event, Known):
            self.rides[event.request] = PlannedRide(event.origin, event.destination)
        elif isinstance(event, Dispatched) and not event.repair:
            self._plan(event)
        elif isinstance(event, PickedUp) and event.request in self.rides:
            ride = self.rides[event.request]
            ride.vehicle, ride.t_pickup_s = event.vehicle, event.t
            others = self.aboard.setdefault(event.vehicle, set())
            ride.solo = not others
            for rid in others:
                self.rides[rid].solo = False
            others.add(event.request)
        elif isinstance(event, DroppedOff) and event.request in self.rides:
            self.rides[event.request].t_dropoff_s = event.t
            self.aboard.get(event.vehicle, set()).discard(event.request)

    def _plan(self, event: Dispatched) -> None:
        """Each stop's planned time; a request with both stops in the plan also gets
        its planned ride and path (the route between its two stops)."""
        seen: dict[str, int] = {}
        for rid in event.stops:
            seen[rid] = seen.get(rid, 0) + 1
        position = 0  # where the route reaches the stop (stops follow it in order)
        at: dict[str, list[tuple[float, int]]] = {}
        for rid, t in zip(event.stops, event.planned_s, strict=True):
            ride = self.rides.get(rid)
            if ride is None:
                continue
            first = seen[rid] == 2 and rid not in at
            link = ride.origin if first else ride.destination
            while position < len(event.route) and event.route[position] != link:
                position += 1
            at.setdefault(rid, []).append((t, position))
        for rid, stops in at.items():
            ride = self.rides[rid]
            if math.isnan(stops[-1][0]):
                continue
            if len(stops) == 2 and math.isnan(ride.t_pickup_s):
                (t_pick, i), (t_drop, j) = stops
                if rid in event.pickups:
                    ride.first_pickup_s, ride.first_dropoff_s = t_pick, t_drop
                ride.pickup_s, ride.ride_s = t_pick, t_drop - t_pick
                ride.path = list(event.route[i : j + 1]) if j < len(event.route) else []
            if math.isnan(ride.t_dropoff_s):
                ride.dropoff_s = stops[-1][0]


BOUNDARY_S = 2.0  # SUMO reports a stop and the taxi's change of link up to a step apart


def driven_links(
    taxi_traversals: Sequence[tuple[str, float, float]], t_pickup_s: float, t_dropoff_s: float,
    origin: str, destination: str,
) -> list[str]:  # fmt: skip
    """The links a taxi drove from a pickup on `origin` to a dropoff on `destination`,
    from its traversals (link, entered, left; left is nan for the link it was on
    when the run ended), in the order it entered them; [] if it was not seen on
    both. Meso makes a stop as the taxi enters the stop's segment, which the
    traversals see a step or two later, so the stops' times get that much slack."""
    near = [link for link, t_in, t_out in taxi_traversals
            if (math.isnan(t_out) or t_out >= t_pickup_s - BOUNDARY_S)
            and t_in <= t_dropoff_s + BOUNDARY_S]  # fmt: skip
    if origin not in near:
        return []
    start = near.index(origin)
    if destination not in near[start + 1 :]:
        return []
    return near[start : near.index(destination, start + 1) + 1]


def follows(driven: Sequence[str], path: Sequence[str]) -> bool:
    """Whether a taxi seen on the links `driven` drove `path`: it was seen on both its
    ends and on no link off it, in its order. (A link a taxi crosses within one step
    is never seen on, so the path may hold links `driven` lacks.)"""
    if not driven or not path or driven[0] != path[0] or driven[-1] != path[-1]:
        return False
    rest = iter(path)
    return all(link in rest for link in driven)  # consumes `rest`: order is kept


def adherence_summary(
    adherence: Adherence, outcomes: Mapping[str, tuple[float, float]],
    traversals: Mapping[str, Sequence[tuple[str, float, float]]] | None,
) -> dict[str, Any]:  # fmt: skip
    """summary.json's plan-adherence keys. `outcomes`: served request -> (pickup,
    dropoff) as SUMO recorded them; `traversals`: each taxi's (link, entered, left),
    in order (None: no traversal record, so no route match)."""

    def pct(values: list[float], q: float) -> float | None:
        return round(float(np.percentile(values, q)), 3) if values else None

    ratios, pick_err, drop_err, matches = [], [], [], []
    for rid, (t_pick, t_drop) in outcomes.items():
        ride = adherence.rides.get(rid)
        if ride is None:
            continue
        if not math.isnan(ride.pickup_s):
            pick_err.append(abs(t_pick - ride.pickup_s))
        if not math.isnan(ride.dropoff_s):
            drop_err.append(abs(t_drop - ride.dropoff_s))
        if ride.solo and ride.ride_s > 0:
            ratios.append((t_drop - t_pick) / ride.ride_s)
            if traversals is not None and ride.path and ride.vehicle in traversals:
                driven = driven_links(traversals[ride.vehicle], t_pick, t_drop, ride.origin,
                                      ride.destination)  # fmt: skip
                matches.append(follows(driven, ride.path))
    return {
        "ride_ratio_solo_p50": pct(ratios, 50),
        "ride_ratio_solo_p90": pct(ratios, 90),
        "plan_error_pickup_p90_s": pct(pick_err, 90),
        "plan_error_dropoff_p90_s": pct(drop_err, 90),
        "route_match_share": round(sum(matches) / len(matches), 4) if matches else None,
        "solo_rides_planned": len(ratios),
    }
