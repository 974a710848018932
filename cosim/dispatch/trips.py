"""Trip enumeration: per vehicle, the sets of new requests it could serve, with their routes.

A trip is a vehicle and a set of pool requests. Size 1 comes from the
request-vehicle candidates; a set of size k is tried only when every subset of
size k - 1 is a feasible trip of the same vehicle (and, for pairs, the two
requests are shareable), up to the vehicle's capacity. Each is routed exactly
(`cosim.dispatch.routing`). Every vehicle that has passengers also gets the
trip with no new requests, "keep serving the passengers on board"; an idle
vehicle's is the empty plan.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cosim.dispatch.legs import LegTimes
from cosim.dispatch.model import Onboard, Request, Snapshot, Stop, Vehicle
from cosim.dispatch.routing import Problem, build_problem, route_stops, solve, stop_links


@dataclass(frozen=True)
class Trip:
    vehicle: int  # index into snapshot.vehicles
    requests: tuple[int, ...]  # indices into snapshot.pool, sorted
    cost_s: float  # wait + delay of everyone in the vehicle under this plan
    stops: tuple[Stop, ...]
    late_onboard: bool = False  # the passengers on board cannot all arrive in time any more


def route_trip(
    vehicle: Vehicle, requests: list[Request], legs: LegTimes, t_now_s: float
) -> tuple[float, tuple[Stop, ...]] | None:
    """Cost and stops of the cheapest feasible plan, or None."""
    problem = _problem(vehicle, requests, legs, t_now_s)
    route = solve(problem)
    if route is None:
        return None
    return route.cost_s, route_stops(problem, route)


def _problem(vehicle: Vehicle, requests: list[Request], legs: LegTimes, t_now_s: float) -> Problem:
    stops = stop_links(vehicle, requests)
    return build_problem(vehicle, requests, t_now_s, legs.legs(vehicle.link, stops))


def base_trip(vehicle: Vehicle, index: int, legs: LegTimes, t_now_s: float) -> Trip | None:
    """The plan with no new requests, or None if a passenger on board will be late."""
    planned = route_trip(vehicle, [], legs, t_now_s)
    return None if planned is None else Trip(index, (), planned[0], planned[1])


def late_trips(vehicles: dict[int, Vehicle], legs: LegTimes, t_now_s: float) -> list[Trip]:
    """Base trips of vehicles whose passengers cannot all arrive in time any more.

    Traffic got worse: the deadlines are dropped and everyone is delivered in the
    cheapest order. Such a vehicle takes no new requests this epoch.
    """
    # Unbounded searches into their dropoffs, so that every leg has its true length.
    dropoffs = [p.request.destination for v in vehicles.values() for p in v.onboard]
    legs.require(dropoffs, [np.inf] * len(dropoffs))
    out = []
    for index, vehicle in vehicles.items():
        relaxed = Vehicle(vehicle.id, vehicle.link, vehicle.remaining_s, vehicle.capacity,
                          tuple(Onboard(_unlimited(p.request), p.t_pickup_s)
                                for p in vehicle.onboard))  # fmt: skip
        problem = _problem(relaxed, [], legs, t_now_s)
        route = solve(problem)
        if route is None:  # a dropoff is unreachable, which a strongly connected net rules out
            raise RuntimeError(f"vehicle {vehicle.id}: no route to its passengers' destinations")
        out.append(Trip(index, (), route.cost_s, route_stops(problem, route), late_onboard=True))
    return out


def _unlimited(r: Request) -> Request:
    return Request(r.id, r.t_request_s, r.origin, r.destination, r.direct_s, np.inf, np.inf)


def enumerate_trips(
    snapshot: Snapshot,
    legs: LegTimes,
    involved: list[int],
    candidates: dict[int, list[int]],
    pairs: set[tuple[int, int]],
    *,
    budget_s: float = np.inf,
    max_size: int | None = None,
) -> tuple[list[Trip], int]:
    """All feasible trips of the `involved` vehicles, and the number of RV edges.

    `candidates` maps a vehicle to the pool requests that can reach it; `pairs` are
    the shareable request pairs. Each vehicle stops growing trips after `budget_s`.
    Returns the trips (base trips included) and the number of request-vehicle edges
    (feasible trips of size 1).
    """
    t_now = snapshot.t_s
    trips: list[Trip] = []
    n_rv = 0
    late: dict[int, Vehicle] = {}
    for vi in involved:
        vehicle = snapshot.vehicles[vi]
        base = base_trip(vehicle, vi, legs, t_now)
        if base is None:
            late[vi] = vehicle
            continue
        trips.append(base)
        start = time.perf_counter()
        size_cap = vehicle.capacity if max_size is None else min(max_size, vehicle.capacity)
        feasible: dict[tuple[int, ...], Trip] = {}
        for ri in sorted(candidates.get(vi, [])):
            planned = route_trip(vehicle, [snapshot.pool[ri]], legs, t_now)
            if planned is not None:
                feasible[(ri,)] = Trip(vi, (ri,), *planned)
        n_rv += len(feasible)
        layer = sorted(feasible)
        singles = [key[0] for key in layer]
        for _size in range(2, size_cap + 1):
            if time.perf_counter() - start > budget_s:
                break
            grown: list[tuple[int, ...]] = []
            for key in layer:
                for ri in singles:
                    if ri <= key[-1]:
                        continue
                    combo = (*key, ri)
                    if not _subsets_feasible(combo, feasible, pairs):
                        continue
                    planned = route_trip(vehicle, [snapshot.pool[i] for i in combo], legs, t_now)
                    if planned is not None:
                        feasible[combo] = Trip(vi, combo, *planned)
                        grown.append(combo)
            layer = grown
            if not layer:
                break
        trips.extend(feasible[key] for key in sorted(feasible, key=lambda k: (len(k), k)))
    trips.extend(late_trips(late, legs, t_now))
    return trips, n_rv


def _subsets_feasible(
    combo: tuple[int, ...], feasible: dict[tuple[int, ...], Trip], pairs: set[tuple[int, int]]
) -> bool:
    if len(combo) == 2:
        return combo in pairs
    return all(sub in feasible for sub in itertools.combinations(combo, len(combo) - 1))


def trip_arrays(trips: list[Trip]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Vehicle index and cost per trip."""
    return (np.array([t.vehicle for t in trips], dtype=np.int64),
            np.array([t.cost_s for t in trips], dtype=np.float64))  # fmt: skip
