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
from numba import njit
from numpy.typing import NDArray

from cosim.dispatch.legs import LegTimes, leg_matrix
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
    pool = _PoolArrays.of(snapshot.pool)
    for vi in involved:
        vehicle = snapshot.vehicles[vi]
        n_fixed = len(vehicle.committed)
        cands = sorted(candidates.get(vi, []))[: MAX_CANDIDATES - n_fixed]
        size_cap = vehicle.capacity if max_size is None else min(max_size, vehicle.capacity)
        grown = _grow(vehicle, cands, pool, shareable, legs, t_now, size_cap=size_cap,
                      budget_s=budget_s)  # fmt: skip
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


@dataclass(frozen=True)
class _PoolArrays:
    """The pool's requests as arrays, by pool index (`_grow` slices them per vehicle)."""

    ends: NDArray[np.int64]  # (n, 2): origin and destination links
    latest_pickup_s: NDArray[np.float64]
    max_ride_s: NDArray[np.float64]
    cost_base_s: NDArray[np.float64]

    @classmethod
    def of(cls, pool: tuple[Request, ...]) -> _PoolArrays:
        return cls(
            np.array([(r.origin, r.destination) for r in pool], dtype=np.int64).reshape(-1, 2),
            np.array([r.latest_pickup_s for r in pool], dtype=np.float64),
            np.array([r.max_ride_s for r in pool], dtype=np.float64),
            np.array([r.cost_base_s for r in pool], dtype=np.float64),
        )


def _grow(
    vehicle: Vehicle, pool_index: list[int], pool: _PoolArrays, shareable: NDArray[np.bool_],
    legs: LegTimes, t_now_s: float, *, size_cap: int, budget_s: float,
) -> list[tuple[int, float, int]]:  # fmt: skip
    """(candidate mask, cost, end link) of every feasible trip with the pool requests
    `pool_index`, layer by layer from the base plan (mask 0), which comes first if it
    is feasible."""
    start = time.perf_counter()
    on, fixed = vehicle.onboard, vehicle.committed
    n_fixed, index = len(fixed), np.asarray(pool_index, dtype=np.int64)
    top = max(n_fixed, min(size_cap, n_fixed + index.size))
    t0_s = t_now_s + vehicle.remaining_s
    # One array per group, split in columns (a link index is exact as a float).
    mine = np.array([(p.request.destination, p.deadline_s, p.request.cost_base_s) for p in on],
                    dtype=np.float64).reshape(-1, 3).T.copy()  # fmt: skip
    kept = np.array([(r.origin, r.destination, r.latest_pickup_s, r.max_ride_s, r.cost_base_s)
                     for r in fixed], dtype=np.float64).reshape(-1, 5).T.copy()  # fmt: skip
    on_deadline_s, on_base_s = mine[1], mine[2]
    # The base plan and, if it is feasible, the single additions: no budget between them.
    links, leg_full, pair_ok, pick_dl, ride, base, m0, c0, l0, m1, c1, l1 = _vehicle_layers(
        vehicle.link, t0_s, vehicle.slowness, vehicle.capacity, top, mine[0].astype(np.int64),
        on_deadline_s, on_base_s, np.ascontiguousarray(kept[:2].T, dtype=np.int64), kept[2],
        kept[3], kept[4], index, pool.ends, pool.latest_pickup_s, pool.max_ride_s,
        pool.cost_base_s, shareable, *legs.arrays(),
    )  # fmt: skip
    out: list[tuple[int, float, int]] = []
    for masks, costs, last in ((m0, c0, l0), (m1, c1, l1)):
        # A plan without stops ends where the vehicle is: its last node is 0, links[0].
        out += zip(masks.tolist(), costs.tolist(), links[last].tolist(), strict=True)
    if not out:
        return out  # the base plan is infeasible
    args = (t0_s, leg_full, len(on), on_deadline_s, on_base_s, pick_dl, ride, base,
            vehicle.capacity)
    prev = m1
    for size in range(n_fixed + 2, top + 1):
        if prev.size == 0 or time.perf_counter() - start > budget_s:
            break
        masks, costs, last = route_layer(*args, prev, pair_ok, n_fixed, size)
        out += zip(masks.tolist(), costs.tolist(), links[last].tolist(), strict=True)
        prev = masks
    return out


@njit(cache=True)
def _vehicle_layers(
    link: int, t0: float, slowness: float, capacity: int, top: int,
    on_dest: NDArray[np.int64], on_deadline: NDArray[np.float64], on_base: NDArray[np.float64],
    c_ends: NDArray[np.int64], c_pick_dl: NDArray[np.float64], c_ride: NDArray[np.float64],
    c_base: NDArray[np.float64], index: NDArray[np.int64], p_ends: NDArray[np.int64],
    p_pick_dl: NDArray[np.float64], p_ride: NDArray[np.float64], p_base: NDArray[np.float64],
    shareable: NDArray[np.bool_], table: NDArray[np.float64], row_of: NDArray[np.int64],
    indptr: NDArray[np.int32], heads: NDArray[np.int32], weights: NDArray[np.float64],
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64],
           NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], NDArray[np.float64],
           NDArray[np.int64], NDArray[np.int64], NDArray[np.float64],
           NDArray[np.int64]]:  # fmt: skip
    """One vehicle's problem for `route_layer` and its first two layers (`_first_layers`):
    its nodes' links (the vehicle's, then `stop_links`' order with the pool requests
    `index` after the committed ones `c_*`), leg matrix, pairs, the requests' limits
    and costs, then the layers' masks, costs and last nodes."""
    n_on, n_fixed, n_c = on_dest.size, c_pick_dl.size, index.size
    n = n_fixed + n_c
    links = np.empty(1 + n_on + 2 * n, np.int64)
    links[0] = link
    links[1:1 + n_on] = on_dest
    pick_dl, ride, base = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        if i < n_fixed:
            o, d = c_ends[i, 0], c_ends[i, 1]
            pick_dl[i], ride[i], base[i] = c_pick_dl[i], c_ride[i], c_base[i]
        else:
            r = index[i - n_fixed]
            o, d = p_ends[r, 0], p_ends[r, 1]
            pick_dl[i], ride[i], base[i] = p_pick_dl[r], p_ride[r], p_base[r]
        links[1 + n_on + 2 * i], links[2 + n_on + 2 * i] = o, d
    leg_full = leg_matrix(table, row_of, indptr, heads, weights, links, n_on, slowness)
    pair_ok = np.zeros((n, n), np.bool_)  # the committed requests pair with none
    for a in range(n_c):
        for b in range(n_c):
            pair_ok[n_fixed + a, n_fixed + b] = shareable[index[a], index[b]]
    m0, c0, l0, m1, c1, l1 = _first_layers(t0, leg_full, n_on, on_deadline, on_base, pick_dl,
                                           ride, base, capacity, pair_ok, n_fixed, top)
    return links, leg_full, pair_ok, pick_dl, ride, base, m0, c0, l0, m1, c1, l1


@njit(cache=True)
def _first_layers(
    t0: float, leg_full: NDArray[np.float64], n_on: int, on_deadline: NDArray[np.float64],
    on_base: NDArray[np.float64], c_pick_dl: NDArray[np.float64], c_ride: NDArray[np.float64],
    c_base: NDArray[np.float64], capacity: int, pair_ok: NDArray[np.bool_], n_fixed: int,
    top: int,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64],
           NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:  # fmt: skip
    """`route_layer` for the base plan (size n_fixed) and, if that is feasible and
    `top` allows, for one request more; that layer comes back empty otherwise."""
    none = np.zeros(0, np.int64)
    m0, c0, l0 = route_layer(t0, leg_full, n_on, on_deadline, on_base, c_pick_dl, c_ride,
                             c_base, capacity, none, pair_ok, n_fixed, n_fixed)  # fmt: skip
    if m0.size == 0 or top < n_fixed + 1:
        return m0, c0, l0, none, np.zeros(0), none
    m1, c1, l1 = route_layer(t0, leg_full, n_on, on_deadline, on_base, c_pick_dl, c_ride,
                             c_base, capacity, m0, pair_ok, n_fixed, n_fixed + 1)  # fmt: skip
    return m0, c0, l0, m1, c1, l1
