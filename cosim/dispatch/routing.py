"""The cheapest feasible order of one vehicle's pickups and dropoffs (exact).

Dynamic programming over states (stops visited, last stop); the visited set
fixes who has been served and who is on board. The limits of a passenger
picked up inside the plan depend on when that happened, so a state keeps a
small Pareto set of labels (time, cost, pickup times) instead of one value:

- travel times are deterministic and there is no waiting, so two labels of a
  state that follow the same remaining stops keep their time difference;
- with m dropoffs left, label A is never worse than label B when
  t_A <= t_B (fixed deadlines), c_A + m t_A <= c_B + m t_B (final cost), and
  every passenger picked up in the plan and still on board has at least as
  much ride slack left under A (pickup_A - t_A >= pickup_B - t_B).

Labels that no label of their state dominates survive; the cheapest complete
label is optimal. A look-ahead drops a label as soon as some remaining stop
cannot be reached by its deadline even directly (the triangle inequality holds
for shortest-path times). The kernel is compiled with numba: trip enumeration
calls it thousands of times per epoch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cosim.dispatch.model import Onboard, Request, Stop, Vehicle

PICKUP, DROPOFF = 0, 1
MAX_STOPS = 16  # states are bit masks over the stops


@dataclass(frozen=True)
class Problem:
    """One vehicle and a set of new requests as arrays (see `build_problem`)."""

    t0_s: float  # when the vehicle is at the end of its current link
    leg_s: NDArray[np.float64]  # (1 + S, 1 + S): node 0 is the vehicle, node s + 1 is stop s
    kind: NDArray[np.int64]  # per stop: PICKUP or DROPOFF
    pax: NDArray[np.int64]  # per stop: passenger index
    onboard: NDArray[np.bool_]  # per passenger
    pick_deadline_s: NDArray[np.float64]
    ride_limit_s: NDArray[np.float64]
    drop_deadline_s: NDArray[np.float64]  # fixed, for passengers already on board
    cost_base_s: NDArray[np.float64]
    pick_stop: NDArray[np.int64]  # per passenger: its pickup stop, -1 if on board
    capacity: int
    links: NDArray[np.int64]  # per stop
    request_ids: tuple[str, ...]  # per passenger


@dataclass(frozen=True)
class Route:
    cost_s: float  # sum over passengers of wait + delay
    order: NDArray[np.int64]  # stop indices in visiting order
    times_s: NDArray[np.float64]  # arrival at each stop of `order`


def stop_links(vehicle: Vehicle, requests: Sequence[Request]) -> NDArray[np.int64]:
    """The links of the stops of `build_problem`, in its stop order."""
    links = [p.request.destination for p in vehicle.onboard]
    for r in (*vehicle.committed, *requests):
        links += [r.origin, r.destination]
    return np.asarray(links, dtype=np.int64)


def build_problem(
    vehicle: Vehicle, requests: Sequence[Request], t_now_s: float, leg_s: NDArray[np.float64]
) -> Problem:
    """Stops: the onboard passengers' dropoffs, then the pickup and dropoff of each of the
    vehicle's committed requests and of each of `requests`.

    `leg_s` is the (1 + S, 1 + S) matrix of travel times between the vehicle's
    link (node 0) and the links of `stop_links(vehicle, requests)`.
    """
    onboard: tuple[Onboard, ...] = vehicle.onboard
    links = stop_links(vehicle, requests)  # before the committed join `requests`: it adds them
    requests = [*vehicle.committed, *requests]
    n_on, n_new = len(onboard), len(requests)
    kind = np.array([DROPOFF] * n_on + [PICKUP, DROPOFF] * n_new, dtype=np.int64)
    pax = np.array(list(range(n_on)) + [n_on + i for i in range(n_new) for _ in (0, 1)],
                   dtype=np.int64)  # fmt: skip
    inf = np.inf
    return Problem(
        t0_s=t_now_s + vehicle.remaining_s,
        leg_s=leg_s,
        kind=kind,
        pax=pax,
        onboard=np.array([True] * n_on + [False] * n_new, dtype=np.bool_),
        pick_deadline_s=np.array([inf] * n_on + [r.latest_pickup_s for r in requests]),
        ride_limit_s=np.array([inf] * n_on + [r.max_ride_s for r in requests]),
        drop_deadline_s=np.array([p.deadline_s for p in onboard] + [inf] * n_new),
        cost_base_s=np.array(
            [p.request.cost_base_s for p in onboard] + [r.cost_base_s for r in requests]
        ),
        pick_stop=np.array([-1] * n_on + [n_on + 2 * i for i in range(n_new)], dtype=np.int64),
        capacity=vehicle.capacity,
        links=links,
        request_ids=tuple(p.request.id for p in onboard) + tuple(r.id for r in requests),
    )


def solve(problem: Problem) -> Route | None:
    """The cheapest feasible visiting order, or None if there is none."""
    if problem.kind.size > MAX_STOPS:
        raise ValueError(f"{problem.kind.size} stops; at most {MAX_STOPS} are supported")
    load0 = int(problem.onboard.sum())
    if load0 > problem.capacity:
        return None
    cost, order, times = _route(
        problem.t0_s, problem.leg_s, problem.kind, problem.pax, problem.onboard,
        problem.pick_deadline_s, problem.ride_limit_s, problem.drop_deadline_s,
        problem.cost_base_s, problem.pick_stop, problem.capacity, load0,
    )  # fmt: skip
    if not np.isfinite(cost):
        return None
    return Route(float(cost), order, times)


def route_stops(problem: Problem, route: Route) -> tuple[Stop, ...]:
    """The route as Stop records."""
    return tuple(
        Stop(
            problem.request_ids[problem.pax[s]],
            "pickup" if problem.kind[s] == PICKUP else "dropoff",
            int(problem.links[s]),
            float(t),
        )
        for s, t in zip(route.order, route.times_s, strict=True)
    )


# ------------------------------------------------------------------ kernel
@njit(cache=True)
def _grow_f(a: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    out = np.empty(n, np.float64)
    out[: a.size] = a
    return out


@njit(cache=True)
def _grow_i(a: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    out = np.empty(n, np.int64)
    out[: a.size] = a
    return out


@njit(cache=True)
def _grow_2(a: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    out = np.empty((n, a.shape[1]), np.float64)
    out[: a.shape[0]] = a
    return out


@njit(cache=True)
def _route(
    t0: float, leg: NDArray[np.float64], kind: NDArray[np.int64], pax: NDArray[np.int64],
    onboard: NDArray[np.bool_], pick_dl: NDArray[np.float64], ride: NDArray[np.float64],
    drop_dl: NDArray[np.float64], base: NDArray[np.float64], pick_stop: NDArray[np.int64],
    capacity: int, load0: int,
) -> tuple[float, NDArray[np.int64], NDArray[np.float64]]:  # fmt: skip
    n_stops = kind.size
    n_pax = onboard.size
    full = (1 << n_stops) - 1
    cap = 256
    l_mask = np.empty(cap, np.int64)
    l_last = np.empty(cap, np.int64)  # node: 0 = start, s + 1 = stop s
    l_load = np.empty(cap, np.int64)
    l_t = np.empty(cap, np.float64)
    l_c = np.empty(cap, np.float64)
    l_pk = np.empty((cap, max(n_pax, 1)), np.float64)
    l_par = np.empty(cap, np.int64)
    l_mask[0], l_last[0], l_load[0], l_t[0], l_c[0], l_par[0] = 0, 0, load0, t0, 0.0, -1
    l_pk[0, :] = np.nan
    begin, end = 0, 1
    for _layer in range(n_stops):
        n = end
        for li in range(begin, end):
            mask, last, load, t = l_mask[li], l_last[li], l_load[li], l_t[li]
            for s in range(n_stops):
                if mask & (1 << s):
                    continue
                p = pax[s]
                ta = t + leg[last, s + 1]
                if kind[s] == 0:
                    if load >= capacity or ta > pick_dl[p]:
                        continue
                elif onboard[p]:
                    if ta > drop_dl[p]:
                        continue
                else:
                    if not mask & (1 << pick_stop[p]) or ta > l_pk[li, p] + ride[p]:
                        continue
                new_mask = mask | (1 << s)
                ok = True  # look-ahead: every remaining stop still reachable directly
                for s2 in range(n_stops):
                    if new_mask & (1 << s2):
                        continue
                    p2 = pax[s2]
                    if kind[s2] == 0:
                        deadline = pick_dl[p2]
                    elif onboard[p2]:
                        deadline = drop_dl[p2]
                    elif s == pick_stop[p2]:
                        deadline = ta + ride[p2]
                    elif new_mask & (1 << pick_stop[p2]):
                        deadline = l_pk[li, p2] + ride[p2]
                    else:
                        deadline = pick_dl[p2] + ride[p2]
                    if ta + leg[s + 1, s2 + 1] > deadline:
                        ok = False
                        break
                if not ok:
                    continue
                if n == cap:
                    cap *= 2
                    l_mask, l_last, l_load = _grow_i(l_mask, cap), _grow_i(l_last, cap), _grow_i(
                        l_load, cap)  # fmt: skip
                    l_t, l_c, l_par = _grow_f(l_t, cap), _grow_f(l_c, cap), _grow_i(l_par, cap)
                    l_pk = _grow_2(l_pk, cap)
                l_mask[n], l_last[n], l_t[n], l_par[n] = new_mask, s + 1, ta, li
                l_pk[n, :] = l_pk[li, :]
                if kind[s] == 0:
                    l_load[n] = load + 1
                    l_c[n] = l_c[li]
                    l_pk[n, p] = ta
                else:
                    l_load[n] = load - 1
                    l_c[n] = l_c[li] + ta - base[p]
                n += 1
        # Dominance within each state; the survivors are compacted to [end, kept).
        cand = np.arange(end, n)
        if cand.size == 0:
            return np.inf, np.empty(0, np.int64), np.empty(0, np.float64)
        keys = l_mask[cand] * (n_stops + 1) + l_last[cand]
        m_left = np.zeros(cand.size, np.float64)  # dropoffs still to make
        for i in range(cand.size):
            for s in range(n_stops):
                if kind[s] == 1 and not l_mask[cand[i]] & (1 << s):
                    m_left[i] += 1.0
        final = l_c[cand] + m_left * l_t[cand]
        by_final = np.argsort(final)  # then a stable sort by state: cheapest first per state
        order = by_final[np.argsort(keys[by_final], kind="mergesort")]
        keep = np.zeros(cand.size, np.bool_)
        g0 = 0
        while g0 < order.size:
            g1 = g0
            while g1 < order.size and keys[order[g1]] == keys[order[g0]]:
                g1 += 1
            for a in range(g0, g1):
                ia = cand[order[a]]
                dominated = False
                for b in range(g0, a):
                    if not keep[order[b]]:
                        continue
                    ib = cand[order[b]]
                    if l_t[ib] > l_t[ia] or final[order[b]] > final[order[a]]:
                        continue
                    better = True
                    for p in range(n_pax):
                        if onboard[p] or not (l_mask[ia] & (1 << pick_stop[p])):
                            continue
                        if l_mask[ia] & (1 << (pick_stop[p] + 1)):
                            continue  # dropped off already (its dropoff follows its pickup)
                        if l_pk[ib, p] - l_t[ib] < l_pk[ia, p] - l_t[ia]:
                            better = False
                            break
                    if better:
                        dominated = True
                        break
                keep[order[a]] = not dominated
            g0 = g1
        kept = end
        for i in range(cand.size):
            if keep[i]:
                src = cand[i]
                l_mask[kept], l_last[kept], l_load[kept] = l_mask[src], l_last[src], l_load[src]
                l_t[kept], l_c[kept], l_par[kept] = l_t[src], l_c[src], l_par[src]
                l_pk[kept, :] = l_pk[src, :]
                kept += 1
        begin, end = end, kept
    best, best_cost = -1, np.inf
    for li in range(begin, end):
        if l_mask[li] == full and l_c[li] < best_cost:
            best, best_cost = li, l_c[li]
    if best < 0:
        return np.inf, np.empty(0, np.int64), np.empty(0, np.float64)
    order_out = np.empty(n_stops, np.int64)
    times = np.empty(n_stops, np.float64)
    li = best
    for k in range(n_stops - 1, -1, -1):
        order_out[k] = l_last[li] - 1
        times[k] = l_t[li]
        li = l_par[li]
    return best_cost, order_out, times


@njit(cache=True)
def _has(sorted_masks: NDArray[np.int64], mask: int) -> bool:
    k = np.searchsorted(sorted_masks, mask)
    return bool(k < sorted_masks.size and sorted_masks[k] == mask)


@njit(cache=True)
def route_layer(
    t0: float, leg_full: NDArray[np.float64], n_on: int, on_deadline: NDArray[np.float64],
    on_base: NDArray[np.float64], c_pick_dl: NDArray[np.float64], c_ride: NDArray[np.float64],
    c_base: NDArray[np.float64], capacity: int, prev: NDArray[np.int64],
    pair_ok: NDArray[np.bool_], n_fixed: int, size: int,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:  # fmt: skip
    """Route every set of `size` candidate requests that holds the first `n_fixed` (the
    vehicle's committed ones) and whose subsets of `size` - 1 with them are all in `prev`
    (sorted bit masks; two extra requests must also be `pair_ok`), for one vehicle.

    `leg_full` is over the vehicle (node 0), its onboard dropoffs (1..n_on) and each
    candidate c's pickup (1 + n_on + 2c) and dropoff (2 + n_on + 2c). Returns the
    feasible sets as sorted masks, their costs and the full-node index of their last stop.
    Call it with size = n_fixed first (the base plan), then one more each time.
    """
    n_c = c_pick_dl.size
    one = np.int64(1)
    fixed = (one << n_fixed) - one
    todo = [fixed]
    if size > n_fixed:
        todo.pop()
    if size == n_fixed + 1:
        for c in range(n_fixed, n_c):
            todo.append(fixed | (one << c))
    elif size > n_fixed + 1:
        for m in prev:
            hi = 62
            while not (m >> hi) & 1:
                hi -= 1
            for c in range(hi + 1, n_c):
                new = m | (one << c)
                if size == n_fixed + 2:
                    if not pair_ok[hi, c] or not _has(prev, int(fixed | (one << c))):
                        continue
                else:
                    ok = True
                    for b in range(n_fixed, n_c):
                        if (new >> b) & 1 and b != c and not _has(prev, new & ~(one << b)):
                            ok = False
                            break
                    if not ok:
                        continue
                todo.append(new)
    n_pax = n_on + size
    n_stops = n_on + 2 * size
    kind = np.empty(n_stops, np.int64)
    pax = np.empty(n_stops, np.int64)
    onboard = np.zeros(n_pax, np.bool_)
    pick_dl = np.full(n_pax, np.inf)
    ride = np.full(n_pax, np.inf)
    drop_dl = np.full(n_pax, np.inf)
    base = np.empty(n_pax, np.float64)
    pick_stop = np.full(n_pax, -1, np.int64)
    nodes = np.empty(n_stops + 1, np.int64)
    nodes[0] = 0
    for i in range(n_on):
        kind[i], pax[i], onboard[i] = 1, i, True
        drop_dl[i], base[i] = on_deadline[i], on_base[i]
        nodes[1 + i] = 1 + i
    for j in range(size):
        s = n_on + 2 * j
        kind[s], kind[s + 1] = 0, 1
        pax[s] = pax[s + 1] = n_on + j
        pick_stop[n_on + j] = s
    leg = np.empty((n_stops + 1, n_stops + 1), np.float64)
    masks = np.empty(len(todo), np.int64)
    costs = np.empty(len(todo), np.float64)
    last = np.empty(len(todo), np.int64)
    n_ok = 0
    for mask in todo:
        j = 0
        for c in range(n_c):
            if (mask >> c) & 1:
                p, s = n_on + j, n_on + 2 * j
                pick_dl[p], ride[p], base[p] = c_pick_dl[c], c_ride[c], c_base[c]
                nodes[1 + s], nodes[2 + s] = 1 + n_on + 2 * c, 2 + n_on + 2 * c
                j += 1
        for a in range(n_stops + 1):
            for b in range(n_stops + 1):
                leg[a, b] = leg_full[nodes[a], nodes[b]]
        cost, order, _times = _route(t0, leg, kind, pax, onboard, pick_dl, ride, drop_dl, base,
                                     pick_stop, capacity, n_on)  # fmt: skip
        if cost < np.inf:
            masks[n_ok], costs[n_ok] = mask, cost
            last[n_ok] = nodes[order[n_stops - 1] + 1] if n_stops else 0
            n_ok += 1
    rank = np.argsort(masks[:n_ok])
    return masks[:n_ok][rank], costs[:n_ok][rank], last[:n_ok][rank]
