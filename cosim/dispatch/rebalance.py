"""Rebalancing: requests the ILP left out get an idle vehicle; the unreachable are rejected.

The idle vehicles (no passengers, nothing assigned this epoch) and the left-out
requests are matched by a minimum-total-wait assignment (scipy's
`linear_sum_assignment`), allowing any pickup up to `reject_after_s` after the
request: such a vehicle will be late, but it is on its way. A request that no
vehicle of the fleet, idle or not, could reach by then is rejected; any other
left-out request stays in the pool for the next epoch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from cosim.dispatch.legs import LegTimes
from cosim.dispatch.model import Plan, Snapshot, Stop

REJECT_UNREACHABLE = "no vehicle can reach it within dispatch.reject_after_s"


@dataclass(frozen=True)
class Rebalancing:
    plans: dict[int, Plan]  # vehicle index -> plan
    rejected: dict[int, str]  # pool index -> reason
    latest_pickup_s: dict[int, float]  # pool index -> the relaxed pickup limit


def rebalance(
    snapshot: Snapshot, legs: LegTimes, left_out: list[int], idle: list[int], *,
    reject_after_s: float,
) -> Rebalancing:  # fmt: skip
    """Match `left_out` pool requests to `idle` vehicles (indices into the snapshot)."""
    if not left_out:
        return Rebalancing({}, {}, {})
    now = snapshot.t_s
    pool = snapshot.pool
    deadline = np.array([pool[r].t_request_s + reject_after_s for r in left_out])
    legs.require([pool[r].origin for r in left_out], deadline)
    links = np.array([v.link for v in snapshot.vehicles], dtype=np.int64)
    remaining = np.array([v.remaining_s for v in snapshot.vehicles])
    # arrive[k, v]: when vehicle v could be at the origin of left_out[k]; one already on
    # that link is past the customer (waiting at its start) and goes round.
    origins = [pool[r].origin for r in left_out]
    leg = legs.matrix(links, origins)
    for k, origin in enumerate(origins):
        leg[links == origin, k] = legs.loop_s(origin)
    slowness = np.array([v.slowness for v in snapshot.vehicles])
    arrive = now + remaining[None, :] + leg.T * slowness[None, :]
    reachable = arrive <= deadline[:, None]
    rejected = {r: REJECT_UNREACHABLE for k, r in enumerate(left_out) if not reachable[k].any()}
    plans: dict[int, Plan] = {}
    relaxed: dict[int, float] = {}
    rows = np.array([k for k, r in enumerate(left_out) if r not in rejected], dtype=np.int64)
    if rows.size and idle:
        idle_arr = np.asarray(idle, dtype=np.int64)
        wait = arrive[np.ix_(rows, idle_arr)] - now
        ok = reachable[np.ix_(rows, idle_arr)]
        big = 10.0 * (float(wait[ok].max()) if ok.any() else 1.0) + 1e6
        req_i, veh_i = linear_sum_assignment(np.where(ok, wait, big))
        for a, b in zip(req_i, veh_i, strict=True):
            if not ok[a, b]:
                continue
            r, v = left_out[rows[a]], int(idle_arr[b])
            request = pool[r]
            t_pick = float(arrive[rows[a], v])
            t_drop = t_pick + request.direct_s
            plans[v] = Plan(
                snapshot.vehicles[v].id,
                (Stop(request.id, "pickup", request.origin, t_pick),
                 Stop(request.id, "dropoff", request.destination, t_drop)),
                cost_s=t_drop - request.cost_base_s,
                pickups=(request.id,),
                rebalanced=True,
            )  # fmt: skip
            relaxed[r] = float(deadline[rows[a]])
    return Rebalancing(plans, rejected, relaxed)
