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

import time
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from cosim.dispatch.legs import LegTimes
from cosim.dispatch.model import Onboard, Request, Snapshot, Stop, Vehicle
from cosim.dispatch.routing import (
    Problem,
    build_problem,
    route_layer,
    route_stops,
    solve,
    stop_links,
)

MAX_CANDIDATES = 62  # requests per vehicle (lowest pool indices): trips are bit masks


@dataclass(frozen=True)
class Trip:
    vehicle: int  # index into snapshot.vehicles
    requests: tuple[int, ...]  # indices into snapshot.pool, sorted
    cost_s: float  # wait + delay of everyone in the vehicle under this plan
    end_link: int  # the plan's last stop (the vehicle's own link if it has none)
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


def trip_stops(trip: Trip, snapshot: Snapshot, legs: LegTimes) -> tuple[Stop, ...] | None:
    """The stops of a trip, routed again (only the chosen trips need them); None should the
    legs no longer allow it (they are the same legs, so it should not happen)."""
    vehicle = snapshot.vehicles[trip.vehicle]
    if trip.late_onboard:
        vehicle = _relaxed(vehicle)
    planned = route_trip(vehicle, [snapshot.pool[r] for r in trip.requests], legs, snapshot.t_s)
    return None if planned is None else planned[1]


def _problem(vehicle: Vehicle, requests: list[Request], legs: LegTimes, t_now_s: float) -> Problem:
    stops = stop_links(vehicle, requests)
    leg_s = legs.legs(vehicle.link, stops, n_onboard=len(vehicle.onboard), scale=vehicle.slowness)
    return build_problem(vehicle, requests, t_now_s, leg_s)


def late_trips(vehicles: dict[int, Vehicle], legs: LegTimes, t_now_s: float) -> list[Trip]:
    """Base trips of vehicles whose passengers (or committed requests) cannot all be served
    in time any more.

    Traffic got worse: the deadlines are dropped and everyone is delivered in the
    cheapest order. Such a vehicle takes no new requests this epoch.
    """
    # Unbounded searches into their stops, so that every leg has its true length; only legs
    # from the vehicle and between its own stops are needed.
    targets: list[int] = []
    needed: list[NDArray[np.int64]] = []
    for v in vehicles.values():
        own = stop_links(v, [])
        targets += own.tolist()
        needed += [np.concatenate([[v.link], own])] * own.size
    legs.require(targets, [np.inf] * len(targets), needed)
    out = []
    for index, vehicle in vehicles.items():
        problem = _problem(_relaxed(vehicle), [], legs, t_now_s)
        route = solve(problem)
        if route is None:  # a dropoff is unreachable, which a strongly connected net rules out
            raise RuntimeError(f"vehicle {vehicle.id}: no route to its passengers' destinations")
        end = int(problem.links[route.order[-1]])
        out.append(Trip(index, (), route.cost_s, end, late_onboard=True))
    return out


def _relaxed(vehicle: Vehicle) -> Vehicle:
    """The vehicle with the deadlines of its passengers and committed requests dropped."""
    return replace(
        vehicle,
        onboard=tuple(Onboard(_unlimited(p.request), p.t_pickup_s) for p in vehicle.onboard),
        committed=tuple(_unlimited(r) for r in vehicle.committed),
    )


def _unlimited(r: Request) -> Request:
    return replace(r, latest_pickup_s=np.inf, max_ride_s=np.inf)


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
    shareable = np.zeros((len(snapshot.pool),) * 2, dtype=np.bool_)
    if pairs:
        first, second = np.array(list(pairs), dtype=np.int64).T
        shareable[first, second] = shareable[second, first] = True
    for vi in involved:
        vehicle = snapshot.vehicles[vi]
        n_fixed = len(vehicle.committed)
        cands = sorted(candidates.get(vi, []))[: MAX_CANDIDATES - n_fixed]
        size_cap = vehicle.capacity if max_size is None else min(max_size, vehicle.capacity)
        grown = _grow(vehicle, [snapshot.pool[r] for r in cands], cands, shareable, legs,
                      t_now, size_cap=size_cap, budget_s=budget_s)  # fmt: skip
        if not grown or grown[0][0] != (1 << n_fixed) - 1:  # no base plan: someone will be late
            late[vi] = vehicle
            continue
        for mask, cost, end_link in grown:
            requests = _members(mask >> n_fixed, cands)
            trips.append(Trip(vi, requests, cost, end_link))
            n_rv += len(requests) == 1
    trips.extend(late_trips(late, legs, t_now))
    return trips, n_rv


def _members(mask: int, items: list[int]) -> tuple[int, ...]:
    """The items whose bits are set in `mask`, in order (one step per set bit)."""
    out = []
    while mask:
        low = mask & -mask
        out.append(items[low.bit_length() - 1])
        mask ^= low
    return tuple(out)


def _grow(
    vehicle: Vehicle, requests: list[Request], pool_index: list[int],
    shareable: NDArray[np.bool_], legs: LegTimes, t_now_s: float, *, size_cap: int,
    budget_s: float,
) -> list[tuple[int, float, int]]:  # fmt: skip
    """(candidate mask, cost, end link) of every feasible trip, layer by layer from the
    base plan (mask 0), which comes first if it is feasible."""
    start = time.perf_counter()
    on = vehicle.onboard
    stops = stop_links(vehicle, requests)  # the committed requests come first
    leg_full = legs.legs(vehicle.link, stops, n_onboard=len(on), scale=vehicle.slowness)
    links = np.concatenate([[vehicle.link], stops])
    n_fixed = len(vehicle.committed)
    requests = [*vehicle.committed, *requests]
    n = len(requests)
    pair_ok = np.zeros((n, n), dtype=np.bool_)  # the committed requests pair with none
    index = np.asarray(pool_index, dtype=np.int64)
    pair_ok[n_fixed:, n_fixed:] = shareable[index[:, None], index[None, :]]
    args = (
        t_now_s + vehicle.remaining_s, leg_full, len(on),
        np.array([p.deadline_s for p in on], dtype=np.float64),
        np.array([p.request.cost_base_s for p in on], dtype=np.float64),
        np.array([r.latest_pickup_s for r in requests]),
        np.array([r.max_ride_s for r in requests]),
        np.array([r.cost_base_s for r in requests]),
        vehicle.capacity,
    )  # fmt: skip
    out: list[tuple[int, float, int]] = []
    prev = np.zeros(0, dtype=np.int64)
    for size in range(n_fixed, max(n_fixed, min(size_cap, n)) + 1):
        if size > n_fixed + 1 and (prev.size == 0 or time.perf_counter() - start > budget_s):
            break
        if size == n_fixed + 1 and not out:
            break  # the base plan is infeasible
        masks, costs, last = route_layer(*args, prev, pair_ok, n_fixed, size)
        # A plan without stops ends where the vehicle is: its last node is 0, links[0].
        out += zip(masks.tolist(), costs.tolist(), links[last].tolist(), strict=True)
        prev = masks
    return out
