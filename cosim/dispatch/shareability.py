"""The shareability graph: which vehicles can reach which requests, which requests pair up.

Request-vehicle candidates come from the bounded reverse search into each
request's origin (`LegTimes`): a vehicle is a candidate when it can reach the
origin before the request's latest pickup, cheapest first, optionally capped
per request. Whether it can also keep its promises to the passengers on board
is decided by the routing DP in `cosim.dispatch.trips`.

Two requests are shareable when an empty vehicle waiting at the origin of one
of them could serve both within their limits (Alonso-Mora et al. 2017).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cosim.dispatch.legs import LegTimes
from cosim.dispatch.model import Request, Snapshot, Vehicle
from cosim.dispatch.routing import build_problem, solve, stop_links


def require_pool_legs(snapshot: Snapshot, legs: LegTimes) -> None:
    """Searches into every pool request's origin and destination."""
    pool = snapshot.pool
    legs.require([r.origin for r in pool], [r.latest_pickup_s for r in pool])
    legs.require([r.destination for r in pool], [r.latest_dropoff_s for r in pool])


def require_onboard_legs(
    snapshot: Snapshot, involved: list[int], candidates: dict[int, list[int]], legs: LegTimes
) -> None:
    """Searches into the stops the `involved` vehicles already have: their passengers'
    dropoffs and their committed requests' pickups and dropoffs.

    Only legs from the vehicle's own link, its other dropoffs and its candidate
    requests' stops are ever asked of these rows, so each search stops once
    those are settled. A plan reaches a candidate's pickup no sooner than the
    shortest leg into it from another of these stops, and its dropoff no sooner
    than that plus the shortest leg into the dropoff (`LegTimes.lower_bounds`: the
    pool's rows are full). A leg from there into one of the vehicle's stops that is
    longer than what is left to the stop's deadline fails the routing DP's deadline
    checks however long it is, so the search need not settle it.

    A stop on a link that already has a row (a pool request's) is searched in full
    first: with time-dependent link times a row searched again to a later deadline
    is timed anew, and its times may fall, so the bounds are taken after it.
    """
    stops_of: dict[int, list[tuple[int, float]]] = {}
    for vi in involved:
        v = snapshot.vehicles[vi]
        stops = [(p.request.destination, p.deadline_s) for p in v.onboard]
        for r in v.committed:
            stops += [(r.origin, r.latest_pickup_s), (r.destination, r.latest_dropoff_s)]
        if stops:
            stops_of[vi] = stops
    # A link that has a row is searched in full whatever `needed` says (`require`).
    again = [(link, dl) for stops in stops_of.values() for link, dl in stops
             if legs.has_row(link)]  # fmt: skip
    if again:
        legs.require([link for link, _ in again], [dl for _, dl in again])
    targets: list[int] = []
    deadlines: list[float] = []
    needed: list[NDArray[np.int64]] = []
    within: list[NDArray[np.float64]] = []
    ends = np.array([(r.origin, r.destination) for r in snapshot.pool],
                    dtype=np.int64).reshape(-1, 2)  # fmt: skip
    bounds = legs.lower_bounds()
    for vi, stops in stops_of.items():
        v = snapshot.vehicles[vi]
        own = stop_links(v, [])
        sources = np.concatenate([np.array([v.link], dtype=np.int64), own,
                                  ends[candidates.get(vi, [])].ravel()])  # fmt: skip
        ahead_s = _earliest_after_free_s(*bounds, sources, 1 + own.size)
        free_s = snapshot.t_s + v.remaining_s
        for link, deadline_s in stops:
            if legs.has_row(link):
                continue
            targets.append(link)
            deadlines.append(deadline_s)
            needed.append(sources)
            within.append(deadline_s - free_s - ahead_s)
    legs.require(targets, deadlines, needed, needed_within_s=within)


@njit(cache=True)
def _earliest_after_free_s(
    table: NDArray[np.float64], row_of: NDArray[np.int64], bound_s: NDArray[np.float64],
    nodes: NDArray[np.int64], n_before: int,
) -> NDArray[np.float64]:  # fmt: skip
    """Per node, no more than the time after the vehicle is free that a plan reaches it:
    0 for the first `n_before` (the vehicle and its own stops); for a request's pickup
    and dropoff after them, the shortest leg into the pickup from another node, and
    that plus the shortest leg into the dropoff from another node. A leg beyond its
    row's search counts as the row's limit (`LegTimes.lower_bounds`)."""
    out = np.zeros(nodes.size)
    for b in range(n_before, nodes.size):
        row = row_of[nodes[b]]
        best = np.inf
        for a in range(nodes.size):
            if a != b:
                best = min(best, table[row, nodes[a]] if row >= 0 else 0.0)
        if row >= 0:
            best = min(best, bound_s[row])
        out[b] = best if (b - n_before) % 2 == 0 else out[b - 1] + best
    return out


def reachable_vehicles(
    snapshot: Snapshot, legs: LegTimes, *, max_vehicles: int | None = None
) -> list[NDArray[np.int64]]:
    """Per pool request: the vehicles that can reach its origin in time, nearest first."""
    links = np.array([v.link for v in snapshot.vehicles], dtype=np.int64)
    remaining = np.array([v.remaining_s for v in snapshot.vehicles], dtype=np.float64)
    out = []
    for r in snapshot.pool:
        arrive = snapshot.t_s + remaining + legs.into(r.origin)[links]
        ok = np.flatnonzero(arrive <= r.latest_pickup_s)
        ok = ok[np.argsort(arrive[ok], kind="stable")]
        out.append(ok if max_vehicles is None else ok[:max_vehicles])
    return out


def candidates_by_vehicle(reach: list[NDArray[np.int64]]) -> dict[int, list[int]]:
    """`reachable_vehicles` turned round: per vehicle, the pool requests it can reach,
    in pool order."""
    candidates: dict[int, list[int]] = {}
    for ri, vs in enumerate(reach):
        for vi in vs.tolist():
            candidates.setdefault(vi, []).append(ri)
    return candidates


def pair_feasible(a: Request, b: Request, legs: LegTimes, t_now_s: float, capacity: int) -> bool:
    """Whether an empty vehicle at either origin, now, could serve both requests, by the
    routing DP (`request_pairs` decides the same for many pairs at once)."""
    for start in (a, b):
        virtual = Vehicle("virtual", start.origin, 0.0, capacity)
        stops = stop_links(virtual, [a, b])
        # The vehicle stands where the customer waits, not past it: no loop to pick up.
        if solve(build_problem(virtual, [a, b], t_now_s, legs.legs(start.origin, stops))):
            return True
    return False


def request_pairs(snapshot: Snapshot, legs: LegTimes, *, capacity: int) -> set[tuple[int, int]]:
    """The request-request edges (i < j, indices into the pool)."""
    pool = snapshot.pool
    if len(pool) < 2 or capacity < 2:
        return set()
    origins = [r.origin for r in pool]
    # between[i, j]: time from origin i to origin j; j's latest pickup bounds the useful ones.
    between = legs.matrix(origins, origins)
    latest = np.array([r.latest_pickup_s for r in pool]) - snapshot.t_s
    close = (between <= latest[None, :]) | (latest[:, None] >= between.T)
    first, second = np.nonzero(np.triu(close, k=1))
    if first.size == 0:
        return set()
    # Per pair, its four stops (pickup i, dropoff i, pickup j, dropoff j) and all 16 legs
    # between their links, the same legs `pair_feasible` gives the DP.
    ends = np.array([[r.origin, r.destination] for r in pool], dtype=np.int64)
    links = np.concatenate([ends[first], ends[second]], axis=1)
    leg_s = np.empty((first.size, 4, 4))
    for x in range(4):
        for y in range(4):
            leg_s[:, x, y] = legs.times(links[:, x], links[:, y])
    pick_dl = np.array([r.latest_pickup_s for r in pool])
    ride = np.array([r.max_ride_s for r in pool])
    ok = _pairs_feasible(
        snapshot.t_s, leg_s,
        np.stack([pick_dl[first], pick_dl[second]], axis=1),
        np.stack([ride[first], ride[second]], axis=1),
    )  # fmt: skip
    return {(int(i), int(j)) for i, j in zip(first[ok], second[ok], strict=True)}


# The six orders of two pickups (stops 0 and 2) and their dropoffs (1 and 3).
_ORDERS = np.array(
    [[0, 1, 2, 3], [0, 2, 1, 3], [0, 2, 3, 1], [2, 0, 1, 3], [2, 0, 3, 1], [2, 3, 0, 1]],
    dtype=np.int64,
)


@njit(cache=True)
def _pairs_feasible(
    t0_s: float, leg_s: NDArray[np.float64], pick_dl_s: NDArray[np.float64],
    ride_s: NDArray[np.float64],
) -> NDArray[np.bool_]:  # fmt: skip
    """Per pair, whether some order of its four stops is feasible from either origin.

    The routing DP's rules exactly, its look-ahead included (the legs need not obey
    the triangle inequality, so the look-ahead can decide): the same comparisons on
    the same sums, so the answer is the DP's (its dominance keeps feasibility). Two
    passengers fit any vehicle `request_pairs` asks about.
    """
    n = leg_s.shape[0]
    out = np.zeros(n, np.bool_)
    pk = np.empty(2, np.float64)
    for k in range(n):
        for start in (0, 2):
            for o in range(_ORDERS.shape[0]):
                order = _ORDERS[o]
                t, last, mask, ok = t0_s, start, 0, True
                for step in range(4):
                    s = order[step]
                    p = s // 2
                    ta = t + leg_s[k, last, s]
                    if s % 2 == 0:
                        if ta > pick_dl_s[k, p]:
                            ok = False
                            break
                        pk[p] = ta
                    elif ta > pk[p] + ride_s[k, p]:
                        ok = False
                        break
                    mask |= 1 << s
                    for s2 in range(4):  # look-ahead: each stop left reachable directly
                        if mask & (1 << s2):
                            continue
                        p2 = s2 // 2
                        if s2 % 2 == 0:
                            deadline = pick_dl_s[k, p2]
                        elif mask & (1 << (2 * p2)):
                            deadline = pk[p2] + ride_s[k, p2]
                        else:
                            deadline = pick_dl_s[k, p2] + ride_s[k, p2]
                        if ta + leg_s[k, s, s2] > deadline:
                            ok = False
                            break
                    if not ok:
                        break
                    t, last = ta, s
                if ok:
                    out[k] = True
                    break
            if out[k]:
                break
    return out
