"""Dispatch policies by name: a snapshot in, plans and an epoch record out.

`reactive` is Alonso-Mora et al. (2017); `dpgmm` adds the KL term of the paper
(eq. 19) over the partition's regions. Both run the same stages, timed in the
record:

1. searches: bounded reverse searches into every pool origin and destination;
2. rv: vehicles within reach of each request (nearest first, capped);
3. rr: shareable request pairs;
4. trips: per vehicle, its feasible trips with exact routes;
5. ilp: one trip per vehicle (HiGHS), the KL term added to each trip's cost;
6. rebalance: requests left out get idle vehicles; the unreachable are rejected.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cosim.config import DispatchConfig
from cosim.dispatch.assignment import assign, kl_costs
from cosim.dispatch.legs import LegTimes
from cosim.dispatch.model import Plan, Snapshot
from cosim.dispatch.rebalance import rebalance
from cosim.dispatch.registry import policy_spec
from cosim.dispatch.shareability import (
    candidates_by_vehicle,
    reachable_vehicles,
    request_pairs,
    require_onboard_legs,
    require_pool_legs,
)
from cosim.dispatch.trips import enumerate_trips, trip_stops
from cosim.paths import TravelTimeOracle

# The penalty for leaving a request unassigned, in multiples of the worst wait + delay
# a passenger may get: serving one more request is always worth more than any delay.
PENALTY_FACTOR = 10.0
# A request assigned in an earlier epoch is dropped only if it cannot be kept at all.
KEEP_FACTOR = 10.0


@dataclass(frozen=True)
class EpochRecord:
    t_s: float
    n_pool: int
    n_candidates: int  # vehicle-request pairs within reach
    n_rv_edges: int  # of those, the vehicle can also keep its onboard promises
    n_rr_edges: int
    n_trips: int  # base trips included
    n_searches: int
    objective: float
    ilp_gap: float
    components: int
    n_assigned: int
    n_rebalanced: int
    n_rejected: int
    n_reroute_failed: int  # chosen trips the DP could not route again (expected: 0)
    searches_s: float
    rv_s: float
    rr_s: float
    trips_s: float
    ilp_s: float
    rebalance_s: float
    total_s: float
    ilp_status: str = "optimal"  # or what the ILP fell back to, and why


@dataclass(frozen=True)
class EpochResult:
    # vehicle id -> plan, for every vehicle the epoch decided on (those with candidates or a
    # previous assignment); any other vehicle keeps its current plan.
    plans: dict[str, Plan]
    rejected: dict[str, str]  # request id -> reason
    latest_pickup_s: dict[str, float]  # request id -> relaxed pickup limit (rebalanced)
    unassigned: tuple[str, ...]  # left in the pool for the next epoch
    record: EpochRecord


class Dispatcher:
    """One policy: call it with a Snapshot every epoch.

    `link_region` and `q` (a region-pair matrix, or a function of time giving
    one) are needed only when `w_r` > 0.
    """

    def __init__(
        self, oracle: TravelTimeOracle, config: DispatchConfig, *, w_r: float,
        link_region: NDArray[np.int64] | None = None,
        q: NDArray[np.float64] | Callable[[float], NDArray[np.float64]] | None = None,
    ) -> None:  # fmt: skip
        if w_r > 0 and (link_region is None or q is None):
            raise ValueError("the KL term needs link_region and q")
        self.oracle = oracle
        self.config = config
        self.w_r = w_r
        self.link_region = link_region
        self.q = q

    def __call__(self, snapshot: Snapshot) -> EpochResult:
        cfg = self.config
        t_total = time.perf_counter()
        now = snapshot.t_s
        pool, vehicles = snapshot.pool, snapshot.vehicles

        t = time.perf_counter()
        legs = LegTimes(self.oracle, now)
        require_pool_legs(snapshot, legs)
        searches_s = time.perf_counter() - t

        t = time.perf_counter()
        cap = cfg.max_vehicles_per_request or None
        reach = reachable_vehicles(snapshot, legs, max_vehicles=cap)
        candidates = candidates_by_vehicle(reach)
        # Vehicles nobody can use and with nothing to give up keep their current plans.
        previously = set(snapshot.assigned.values())
        involved = sorted(
            set(candidates) | {i for i, v in enumerate(vehicles) if v.id in previously}
        )
        require_onboard_legs(snapshot, involved, candidates, legs)
        rv_s = time.perf_counter() - t

        t = time.perf_counter()
        max_cap = max((v.capacity for v in vehicles), default=0)
        pairs = request_pairs(snapshot, legs, capacity=max_cap)
        rr_s = time.perf_counter() - t

        t = time.perf_counter()
        trips, n_rv = enumerate_trips(snapshot, legs, involved, candidates, pairs,
                                      budget_s=cfg.trip_budget_s)  # fmt: skip
        trips_s = time.perf_counter() - t

        t = time.perf_counter()
        costs = np.array([tr.cost_s for tr in trips])
        if self.w_r > 0:
            assert self.link_region is not None and self.q is not None
            q = self.q(now) if callable(self.q) else self.q
            costs = costs + kl_costs(
                trips, vehicle_links=np.array([v.link for v in vehicles], dtype=np.int64),
                capacities=np.array([v.capacity for v in vehicles], dtype=np.int64),
                onboard=np.array([len(v.onboard) + len(v.committed) for v in vehicles],
                                 dtype=np.int64),
                link_region=self.link_region, q=q, w_r=self.w_r,
            )  # fmt: skip
        worst = cfg.max_wait_s + cfg.max_delay_s
        penalty = np.array([
            PENALTY_FACTOR * worst * (KEEP_FACTOR if r.id in snapshot.assigned else 1.0)
            for r in pool
        ])  # fmt: skip
        result = assign(trips, len(pool), costs=costs, penalty=penalty,
                        time_limit_s=cfg.ilp_time_limit_s, mip_gap=cfg.ilp_gap)  # fmt: skip
        ilp_s = time.perf_counter() - t

        t = time.perf_counter()
        plans: dict[str, Plan] = {}
        busy: set[int] = set()
        left_out = list(result.unassigned)
        reroute_failed = 0
        for i in result.chosen:
            tr = trips[i]
            vehicle = vehicles[tr.vehicle]
            if not tr.requests and vehicle.id not in previously:
                continue  # nothing new, nothing given up: the current plan stands (no re-dispatch)
            stops = trip_stops(tr, snapshot, legs)
            if stops is None:  # cannot happen with unchanged legs; if it does, no harm done
                left_out += tr.requests
                busy.add(tr.vehicle)
                reroute_failed += 1
                continue
            plans[vehicle.id] = Plan(vehicle.id, stops, tr.cost_s,
                                     tuple(pool[r].id for r in tr.requests),
                                     late=tr.late_onboard)  # fmt: skip
            if stops:
                busy.add(tr.vehicle)
        for v in vehicles:  # vehicles that lost their assignment are told to stop
            if v.id in previously and v.id not in plans:
                plans[v.id] = Plan(v.id, (), 0.0)
        idle = [
            i for i, v in enumerate(vehicles) if i not in busy and not v.onboard and not v.committed
        ]
        rb = rebalance(snapshot, legs, left_out, idle, reject_after_s=cfg.reject_after_s)
        for vi, plan in rb.plans.items():
            plans[vehicles[vi].id] = plan
        rebalanced = {pool[r].id for r in rb.latest_pickup_s}
        unassigned = tuple(pool[r].id for r in left_out
                           if r not in rb.rejected and pool[r].id not in rebalanced)  # fmt: skip
        rebalance_s = time.perf_counter() - t

        record = EpochRecord(
            t_s=now, n_pool=len(pool), n_candidates=sum(len(v) for v in reach), n_rv_edges=n_rv,
            n_rr_edges=len(pairs), n_trips=len(trips), n_searches=legs.searches,
            objective=result.objective, ilp_gap=result.gap, components=result.components,
            n_assigned=len(pool) - len(left_out), n_rebalanced=len(rb.plans),
            n_rejected=len(rb.rejected), n_reroute_failed=reroute_failed,
            searches_s=searches_s, rv_s=rv_s, rr_s=rr_s,
            trips_s=trips_s, ilp_s=ilp_s, rebalance_s=rebalance_s,
            total_s=time.perf_counter() - t_total, ilp_status=result.status,
        )  # fmt: skip
        return EpochResult(
            plans,
            {pool[r].id: reason for r, reason in rb.rejected.items()},
            {pool[r].id: limit for r, limit in rb.latest_pickup_s.items()},
            unassigned,
            record,
        )


def warm_up(oracle: TravelTimeOracle, config: DispatchConfig, *, t_s: float) -> None:
    """Run the dispatcher once on a small synthetic snapshot at `t_s` and drop its
    result, so that numba compiles its kernels (cached on disk after the first time)
    before an epoch counts the wall-clock trip budget (`trip_budget_s`). On a cold
    cache the first epoch's first vehicle otherwise spent its budget compiling and
    lost its trips beyond one request: a fresh install's first run of a seed
    differed from its second."""
    from cosim.dispatch.snapshots import synthetic_snapshot

    # Trip ends near one another, so that vehicles have candidates and pairs share.
    near = np.argsort(oracle.from_links([0])[0])[: min(oracle.n_links, 60)]
    rng = np.random.default_rng(0)
    snapshot = synthetic_snapshot(oracle, near, rng.permutation(near), n_vehicles=6, n_new=6,
                                  t_s=t_s, capacity=4, seed=0)  # fmt: skip
    Dispatcher(oracle, config, w_r=0.0)(snapshot)


def make_policy(
    name: str, oracle: TravelTimeOracle, config: DispatchConfig, *,
    link_region: NDArray[np.int64] | None = None,
    q: NDArray[np.float64] | Callable[[float], NDArray[np.float64]] | None = None,
) -> Dispatcher:  # fmt: skip
    """Our policy registered as `name` (see `cosim.dispatch.registry`)."""
    spec = policy_spec(name)
    if spec.builtin:
        raise ValueError(f"{name} is SUMO's own dispatcher, not one of ours")
    if not spec.kl_term:
        return Dispatcher(oracle, config, w_r=0.0)
    return Dispatcher(oracle, config, w_r=config.w_r, link_region=link_region, q=q)
