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
    those are settled.
    """
    targets: list[int] = []
    deadlines: list[float] = []
    needed: list[NDArray[np.int64]] = []
    for vi in involved:
        v = snapshot.vehicles[vi]
        if not v.onboard and not v.committed:
            continue
        reqs = [snapshot.pool[r] for r in candidates.get(vi, [])]
        own = stop_links(v, [])
        sources = np.concatenate(
            [[v.link], own, [x for r in reqs for x in (r.origin, r.destination)]]
        )
        for p in v.onboard:
            targets.append(p.request.destination)
            deadlines.append(p.deadline_s)
            needed.append(sources)
        for r in v.committed:
            targets += [r.origin, r.destination]
            deadlines += [r.latest_pickup_s, r.latest_dropoff_s]
            needed += [sources, sources]
    legs.require(targets, deadlines, needed)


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


def pair_feasible(a: Request, b: Request, legs: LegTimes, t_now_s: float, capacity: int) -> bool:
    """Whether an empty vehicle at either origin, now, could serve both requests."""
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
    pairs = set()
    for i, j in zip(*np.nonzero(np.triu(close, k=1)), strict=True):
        if pair_feasible(pool[i], pool[j], legs, snapshot.t_s, capacity):
            pairs.add((int(i), int(j)))
    return pairs
