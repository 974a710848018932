"""Dispatch core: the ILP against exhaustive search, trip enumeration against brute force,
the KL term against eq. 19 by hand, and invariants over synthetic snapshots."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from cosim.config import DispatchConfig
from cosim.dispatch.assignment import assign, kl_costs
from cosim.dispatch.legs import LegTimes
from cosim.dispatch.model import Snapshot
from cosim.dispatch.policies import make_policy
from cosim.dispatch.routing import stop_links
from cosim.dispatch.shareability import (
    candidates_by_vehicle,
    reachable_vehicles,
    request_pairs,
    require_onboard_legs,
    require_pool_legs,
)
from cosim.dispatch.snapshots import synthetic_snapshot
from cosim.dispatch.trips import Trip, enumerate_trips, route_trip
from cosim.paths import TravelTimeOracle


def exhaustive(trips: list[Trip], n_req: int, cost: np.ndarray, penalty: np.ndarray) -> float:
    """Min over every choice of one trip per vehicle with disjoint requests."""
    by_vehicle: dict[int, list[int]] = {}
    for i, t in enumerate(trips):
        by_vehicle.setdefault(t.vehicle, []).append(i)
    best = math.inf
    for choice in itertools.product(*by_vehicle.values()):
        served = [r for i in choice for r in trips[i].requests]
        if len(served) != len(set(served)):
            continue
        value = (
            cost[list(choice)].sum() + penalty[[r for r in range(n_req) if r not in served]].sum()
        )
        best = min(best, float(value))
    return best


def random_trips(rng: np.random.Generator, n_veh: int, n_req: int) -> list[Trip]:
    trips = []
    for v in range(n_veh):
        trips.append(Trip(v, (), float(rng.uniform(0, 50)), 0))
        for size in (1, 2, 3):
            for combo in itertools.combinations(range(n_req), size):
                if rng.random() < 0.35:
                    trips.append(Trip(v, combo, float(rng.uniform(0, 400) * size), 0))
    return trips


@pytest.mark.parametrize("seed", range(25))
def test_ilp_matches_exhaustive_search(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_veh, n_req = int(rng.integers(1, 4)), int(rng.integers(1, 6))
    trips = random_trips(rng, n_veh, n_req)
    penalty = rng.uniform(100, 900, n_req)
    result = assign(trips, n_req, penalty=penalty)
    cost = np.array([t.cost_s for t in trips])
    assert result.objective == pytest.approx(exhaustive(trips, n_req, cost, penalty), abs=1e-6)
    # The solution is one: a trip per vehicle, no request twice, every request accounted for.
    vehicles = [trips[i].vehicle for i in result.chosen]
    assert sorted(vehicles) == sorted({t.vehicle for t in trips})
    served = [r for i in result.chosen for r in trips[i].requests]
    assert len(served) == len(set(served))
    assert sorted(served + result.unassigned) == list(range(n_req))


def test_ilp_where_the_lp_relaxation_is_fractional() -> None:
    """Three vehicles, each able to take one of the three pairs of three requests: the
    relaxation takes every pair at one half (scipy's linprog says so) and beats any
    integral choice, so `assign` must not stop at the LP."""
    from scipy.optimize import linprog

    trips = [Trip(v, (), 0.0, 0) for v in range(3)]
    trips += [Trip(0, (0, 1), 100.0, 0), Trip(1, (1, 2), 100.0, 0), Trip(2, (0, 2), 100.0, 0)]
    penalty = np.full(3, 80.0)
    cost = np.array([t.cost_s for t in trips])
    # Columns: the six trips, then "unassigned" per request; rows: vehicles, then requests.
    a_eq = np.zeros((6, 9))
    for k, t in enumerate(trips):
        a_eq[t.vehicle, k] = 1.0
        for r in t.requests:
            a_eq[3 + r, k] = 1.0
    a_eq[3:, 6:] = np.eye(3)
    relaxed = linprog(np.concatenate([cost, penalty]), A_eq=a_eq, b_eq=np.ones(6),
                      bounds=(0, 1))  # fmt: skip
    best = exhaustive(trips, 3, cost, penalty)
    assert relaxed.status == 0 and relaxed.fun < best - 1.0
    result = assign(trips, 3, penalty=penalty)
    assert result.objective == pytest.approx(best) and result.status == "optimal"
    assert result.gap <= 1e-4


def test_kl_term_equals_eq_19_by_hand() -> None:
    # Two vehicles, capacity 4, three regions; vehicle 0 in region 0, vehicle 1 in region 2.
    link_region = np.array([0, 1, 2, 2])
    q = np.array([[0.30, 0.10, 0.00], [0.05, 0.20, 0.05], [0.10, 0.00, 0.20]])
    trips = [
        Trip(0, (), 0.0, 0),  # idle in region 0: od (0, 0), 4 seats
        Trip(0, (0,), 60.0, 1),  # ends on link 1, region 1: od (0, 1), 3 seats
        Trip(1, (), 0.0, 3),  # idle in region 2: od (2, 2), 4 seats
        Trip(1, (0,), 90.0, 0),  # ends in region 0: od (2, 0), 3 seats
    ]
    w_r = 2.0
    kl = kl_costs(trips, vehicle_links=np.array([0, 3]), capacities=np.array([4, 4]),
                  onboard=np.array([0, 0]), link_region=link_region, q=q, w_r=w_r)  # fmt: skip
    k2 = q.size
    expected = -w_r * k2 * np.array([q[0, 0] * math.log(4), q[0, 1] * math.log(3),
                                     q[2, 2] * math.log(4), q[2, 0] * math.log(3)])  # fmt: skip
    np.testing.assert_allclose(kl, expected)
    penalty = np.array([500.0])
    result = assign(trips, 1, costs=np.array([t.cost_s for t in trips]) + kl, penalty=penalty)
    # Eq. 19 for each of the feasible solutions, evaluated directly.
    solutions = {(0, 2): 500.0 + kl[0] + kl[2], (1, 2): 60.0 + kl[1] + kl[2],
                 (0, 3): 90.0 + kl[0] + kl[3]}  # fmt: skip
    best = min(solutions, key=lambda s: solutions[s])
    assert tuple(result.chosen) == best
    assert result.objective == pytest.approx(solutions[best])


@pytest.fixture(scope="module")
def oracle(style_graph) -> TravelTimeOracle:
    return TravelTimeOracle(style_graph)


@pytest.fixture(scope="module")
def trip_ends(style_graph, style_clusters):
    from cosim.config import DemandConfig
    from cosim.demand.synthetic import generate_trips

    trips = generate_trips(style_graph, style_clusters, DemandConfig(trips_per_hour=20_000))
    return trips.origin, trips.destination


def small_snapshot(oracle, trip_ends, seed: int, **kw) -> Snapshot:
    origins, destinations = trip_ends
    kw = {"n_vehicles": 80, "n_new": 12} | kw
    return synthetic_snapshot(oracle, origins, destinations, seed=seed, **kw)


def test_trip_enumeration_finds_every_feasible_trip(oracle, trip_ends) -> None:
    snap = small_snapshot(oracle, trip_ends, 3, n_vehicles=60, n_new=16)
    legs = LegTimes(oracle, snap.t_s)
    require_pool_legs(snap, legs)
    candidates = candidates_by_vehicle(reachable_vehicles(snap, legs))
    involved = sorted(candidates)
    require_onboard_legs(snap, involved, candidates, legs)
    pairs = request_pairs(snap, legs, capacity=4)
    trips, _ = enumerate_trips(snap, legs, involved, candidates, pairs)
    found = {(t.vehicle, t.requests) for t in trips if t.requests}
    # Brute force: every subset (up to 3) of the requests each vehicle can reach, routed.
    expected = set()
    for vi in involved:
        free = snap.vehicles[vi].capacity - len(snap.vehicles[vi].committed)
        for size in range(1, min(3, free) + 1):
            for combo in itertools.combinations(sorted(candidates[vi]), size):
                requests = [snap.pool[r] for r in combo]
                if route_trip(snap.vehicles[vi], requests, legs, snap.t_s) is not None:
                    expected.add((vi, combo))
    assert expected and {f for f in found if len(f[1]) <= 3} == expected
    assert any(snap.vehicles[v].committed for v, _ in expected)


@pytest.mark.parametrize("varying", [False, True])
def test_shareable_pairs_match_the_routing_dp_on_every_pair(style_graph, trip_ends, varying):
    """`request_pairs` decides all pairs at once; the reference routes each pair of the
    pool by the DP (`pair_feasible`), the prefilter skipped. With time-varying link
    times the legs need not obey the triangle inequality, so the look-ahead matters."""
    from cosim.dispatch.shareability import pair_feasible

    oracle = TravelTimeOracle(style_graph)
    if varying:
        rng = np.random.default_rng(7)
        base = oracle.link_time_s[:, None]
        oracle.set_time_dependent(base * rng.uniform(0.3, 3.0, (base.size, 12)),
                                  t0_s=61_800.0, bin_s=60.0)  # fmt: skip
    n_pairs = 0
    for seed in range(3):
        snap = small_snapshot(oracle, trip_ends, seed, n_vehicles=40, n_new=70)
        legs = LegTimes(oracle, snap.t_s)
        require_pool_legs(snap, legs)
        got = request_pairs(snap, legs, capacity=4)
        pool = snap.pool
        expected = {(i, j) for i in range(len(pool)) for j in range(i + 1, len(pool))
                    if pair_feasible(pool[i], pool[j], legs, snap.t_s, 4)}  # fmt: skip
        assert got == expected
        n_pairs += len(expected)
    assert n_pairs > 50, "the snapshots should hold shareable pairs"
    assert request_pairs(snap, legs, capacity=1) == set()


def test_pair_kernel_matches_the_dp_on_legs_without_the_triangle_inequality() -> None:
    """Random leg matrices (some infinite, no triangle inequality) and limits: the pair
    kernel against the routing DP from either origin, so the look-ahead is exercised."""
    from cosim.dispatch.model import Request, Vehicle
    from cosim.dispatch.routing import build_problem, solve
    from cosim.dispatch.shareability import _pairs_feasible

    rng = np.random.default_rng(3)
    n = 3000
    leg = rng.uniform(0.0, 100.0, (n, 4, 4))
    leg[rng.random((n, 4, 4)) < 0.05] = np.inf
    pick_dl = rng.uniform(0.0, 150.0, (n, 2))
    ride = rng.uniform(10.0, 150.0, (n, 2))
    got = _pairs_feasible(0.0, leg, pick_dl, ride)
    for k in range(n):
        reqs = [Request(f"r{p}", 0.0, 2 * p, 2 * p + 1, 0.0, pick_dl[k, p], ride[k, p])
                for p in (0, 1)]  # fmt: skip
        expected = False
        for start in (0, 2):
            full = np.full((5, 5), np.inf)
            full[1:, 1:] = leg[k]
            full[0, 1:] = leg[k, start]
            vehicle = Vehicle("v", start, 0.0, 4)
            expected |= solve(build_problem(vehicle, reqs, 0.0, full)) is not None
        assert got[k] == expected, k
    assert 0.1 < got.mean() < 0.9


@pytest.mark.parametrize("seed", range(6))
def test_epoch_invariants(oracle, trip_ends, seed: int) -> None:
    snap = small_snapshot(oracle, trip_ends, seed)
    cfg = DispatchConfig()
    result = make_policy("reactive", oracle, cfg)(snap)
    pool = {r.id: r for r in snap.pool} | {r.id: r for v in snap.vehicles for r in v.committed}
    vehicles = {v.id: v for v in snap.vehicles}
    picked = [rid for plan in result.plans.values() for rid in plan.pickups]
    assert len(picked) == len(set(picked)), "a request in two plans"
    committed = {r.id: v.id for v in snap.vehicles for r in v.committed}
    assert committed, "the snapshot should exercise committed requests"
    for vid, plan in result.plans.items():
        stops = {(s.request_id, s.kind) for s in plan.stops}
        for rid, owner in committed.items():
            if owner == vid:  # a vehicle keeps its committed requests, pickup and dropoff
                assert {(rid, "pickup"), (rid, "dropoff")} <= stops
            else:
                assert (rid, "pickup") not in stops
    # Every request ends the epoch in exactly one place.
    places = [set(picked), set(result.rejected), set(result.unassigned)]
    in_pool = {r.id for r in snap.pool}
    assert sum(len(p) for p in places) == len(in_pool)
    assert set().union(*places) == in_pool
    for vid, plan in result.plans.items():
        v = vehicles[vid]
        load = len(v.onboard)
        onboard = {p.request.id: p for p in v.onboard}
        dropped = {s.request_id for s in plan.stops if s.kind == "dropoff"}
        assert onboard.keys() <= dropped, "a passenger on board lost their dropoff"
        pickup_t: dict[str, float] = {}
        for stop in plan.stops:
            load += 1 if stop.kind == "pickup" else -1
            assert 0 <= load <= v.capacity
            assert stop.t_s >= snap.t_s
            if plan.rebalanced:
                continue
            if stop.kind == "pickup":
                pickup_t[stop.request_id] = stop.t_s
                assert stop.t_s <= pool[stop.request_id].latest_pickup_s + 1e-6
            elif stop.request_id in onboard:
                assert plan.late or stop.t_s <= onboard[stop.request_id].deadline_s + 1e-6
            else:
                r = pool[stop.request_id]
                assert stop.t_s <= pickup_t[r.id] + r.max_ride_s + 1e-6
    assert result.record.n_assigned + result.record.n_rebalanced > 0
    assert result.record.n_reroute_failed == 0


def test_zero_weight_is_exactly_reactive(oracle, trip_ends) -> None:
    snap = small_snapshot(oracle, trip_ends, 11)
    n_regions = 5
    link_region = np.arange(oracle.n_links) % n_regions
    q = np.full((n_regions, n_regions), 1 / n_regions**2)
    cfg = DispatchConfig(w_r=0.0)
    reactive = make_policy("reactive", oracle, cfg)(snap)
    zero = make_policy("dpgmm", oracle, cfg, link_region=link_region, q=q)(snap)
    assert reactive.plans == zero.plans
    assert reactive.record.objective == zero.record.objective
    # And a large weight changes the decisions on the same snapshot.
    heavy = DispatchConfig(w_r=500.0)
    skewed = np.zeros((n_regions, n_regions))
    skewed[0, 0] = 1.0
    kl = make_policy("dpgmm", oracle, heavy, link_region=link_region, q=skewed)(snap)
    assert kl.record.objective != reactive.record.objective


def _trips_cut_and_exact(snap: Snapshot, oracle: TravelTimeOracle):
    """The epoch's trips (with the rv count) from the onboard searches as cut by
    `require_onboard_legs`, and from the same rows searched in full to the same
    deadlines; with both legs, the candidates and the involved vehicles."""
    found = []
    for exact in (False, True):
        legs = LegTimes(oracle, snap.t_s)
        require_pool_legs(snap, legs)
        candidates = candidates_by_vehicle(reachable_vehicles(snap, legs))
        involved = sorted(candidates)
        if exact:  # the same rows to the same deadlines (they set the timed legs)
            mine = [snap.vehicles[vi] for vi in involved]
            own = [(p.request.destination, p.deadline_s) for v in mine for p in v.onboard]
            own += [x for v in mine for r in v.committed
                    for x in ((r.origin, r.latest_pickup_s),
                              (r.destination, r.latest_dropoff_s))]  # fmt: skip
            legs.require([link for link, _ in own], [dl for _, dl in own])
            full = legs
        else:
            require_onboard_legs(snap, involved, candidates, legs)
            cut = legs
        pairs = request_pairs(snap, legs, capacity=4)
        trips, n_rv = enumerate_trips(snap, legs, involved, candidates, pairs)
        found.append((sorted(trips, key=lambda t: (t.vehicle, t.requests)), n_rv))
    return found, cut, full, candidates, involved


@pytest.mark.parametrize("varying", [False, True])
def test_onboard_searches_cut_at_what_a_plan_can_use_give_the_same_trips(
    style_graph, trip_ends, varying
) -> None:
    """`require_onboard_legs` lets a search stop short of a candidate's stops that no
    plan could leave early enough to use; the trips, their costs and ends are those
    of the same epoch with every row searched in full (exact legs everywhere), also
    with time-varying link times, where the legs need not obey the triangle
    inequality. And the cut does leave legs that differ from the exact ones."""
    oracle = TravelTimeOracle(style_graph)
    if varying:
        rng = np.random.default_rng(9)
        base = oracle.link_time_s[:, None]
        oracle.set_time_dependent(base * rng.uniform(0.3, 3.0, (base.size, 12)),
                                  t0_s=61_800.0, bin_s=60.0)  # fmt: skip
    n_cut = n_trips = 0
    for seed in range(4):
        snap = small_snapshot(oracle, trip_ends, seed, n_vehicles=120, n_new=40)
        found, cut, full, candidates, involved = _trips_cut_and_exact(snap, oracle)
        assert found[0] == found[1]
        n_trips += len(found[0][0])
        for vi in involved:  # legs from the candidates' stops into the vehicle's stops
            v = snap.vehicles[vi]
            theirs = [x for r in candidates[vi] for x in (snap.pool[r].origin,
                                                          snap.pool[r].destination)]
            own_links = [p.request.destination for p in v.onboard]
            if theirs and own_links:
                a, b = cut.matrix(theirs, own_links), full.matrix(theirs, own_links)
                n_cut += int((a != b).sum())
                assert np.all(a >= b)
    assert n_trips > 200 and n_cut > 0


def _earliest_s(legs: LegTimes, nodes: np.ndarray, n_before: int) -> np.ndarray:
    """After the vehicle is free, no later than a plan reaches each node: 0 for the
    vehicle and its stops, then per request the shortest leg into its pickup from
    another node, and that plus the same into its dropoff. A full row's times beyond
    its limit are at least its limit; a node without a row bounds nothing."""
    _, row_of, cap = legs.lower_bounds()
    m = legs.matrix(nodes, nodes)
    out = np.zeros(nodes.size)
    for b in range(n_before, nodes.size):
        row = row_of[nodes[b]]
        best = 0.0 if row < 0 else min(min(np.delete(m[:, b], b)), cap[row])
        out[b] = best if (b - n_before) % 2 == 0 else out[b - 1] + best
    return out


def test_onboard_cut_after_a_pool_row_is_timed_anew(style_graph, trip_ends) -> None:
    """A passenger's dropoff on a candidate's pickup link, due after that pickup's
    deadline, searches the pool's row again to the later deadline. With link times
    that fall over the window the row's times fall with it, so the bounds the cut
    rests on are taken from the row as searched again: the trips are still those
    with every row in full, and every leg into a passenger's stop that a plan could
    use in time is exact."""
    oracle = TravelTimeOracle(style_graph)
    base = oracle.link_time_s[:, None]
    oracle.set_time_dependent(base * np.geomspace(4.0, 0.25, 12)[None, :],
                              t0_s=61_800.0, bin_s=60.0)  # fmt: skip
    n_moved = n_usable = 0
    # Seed 24 holds a leg that bounds taken before the row is timed anew cut short
    # (found by a search over seeds 0-29: it is rare, and changes no trip there).
    for seed in (0, 1, 24):
        snap = small_snapshot(oracle, trip_ends, seed, n_vehicles=200, n_new=60)
        legs = LegTimes(oracle, snap.t_s)
        require_pool_legs(snap, legs)
        vehicles = list(snap.vehicles)
        for vi, mine in candidates_by_vehicle(reachable_vehicles(snap, legs)).items():
            v = vehicles[vi]
            if not v.onboard:
                continue
            r, p = snap.pool[mine[-1]], v.onboard[0]
            due_s = r.latest_pickup_s + 240.0
            moved = dataclasses.replace(p.request, destination=r.origin,
                                        max_ride_s=due_s - p.t_pickup_s)  # fmt: skip
            vehicles[vi] = dataclasses.replace(
                v, onboard=(dataclasses.replace(p, request=moved), *v.onboard[1:])
            )
            n_moved += 1
        snap = dataclasses.replace(snap, vehicles=tuple(vehicles))
        found, cut, full, candidates, involved = _trips_cut_and_exact(snap, oracle)
        assert found[0] == found[1]
        # What the cut promises, against the full rows and the bounds they give: a leg
        # from a source into a stop that a plan could use in time is exact.
        ends = np.array([(r.origin, r.destination) for r in snap.pool]).reshape(-1, 2)
        for vi in involved:
            v = snap.vehicles[vi]
            own = stop_links(v, [])
            sources = np.concatenate([[v.link], own, ends[candidates[vi]].ravel()])
            ahead_s = _earliest_s(full, sources, 1 + own.size)
            for p in v.onboard:
                a = cut.times(sources, np.full(sources.size, p.request.destination))
                b = full.times(sources, np.full(sources.size, p.request.destination))
                usable = b <= p.deadline_s - snap.t_s - v.remaining_s - ahead_s
                assert np.array_equal(a[usable], b[usable]) and np.all(a >= b)
                n_usable += int(usable.sum())
    assert n_moved > 60 and n_usable > 1000


def test_leg_matrices_are_the_rows_read_directly() -> None:
    """`LegTimes.legs` against its definition, read off the rows and arcs one by one:
    random stop lists on a random graph, with stops on the vehicle's link and on one
    another's, and a slowness."""
    from cosim.graph import LinkGraph

    rng = np.random.default_rng(4)
    n = 30
    arcs = np.array([(i, j) for i in range(n) for j in range(n)
                     if i != j and rng.random() < 0.15])  # fmt: skip
    graph = LinkGraph.from_arcs(arcs, length_m=rng.uniform(10, 200, n),
                                speed_limit_mps=rng.uniform(5, 20, n))  # fmt: skip
    oracle = TravelTimeOracle(graph)
    legs = LegTimes(oracle, 0.0)
    required = rng.choice(n, 20, replace=False)
    legs.require(required, rng.uniform(50, 400, required.size))
    n_loops = 0
    for _ in range(300):
        n_on, n_req = int(rng.integers(0, 3)), int(rng.integers(0, 4))
        stops = rng.choice(6, n_on + 2 * n_req)  # few links: stops share them
        start = int(rng.choice(6))
        scale = float(rng.choice([1.0, 1.25]))
        got = legs.legs(start, stops, n_onboard=n_on, scale=scale)
        nodes = [start, *stops.tolist()]
        for a, x in enumerate(nodes):
            assert np.isinf(got[a, 0])
            for b, y in enumerate(nodes[1:], start=1):
                want = float(legs.into(y)[x])
                pickup = b - 1 >= n_on and (b - 1 - n_on) % 2 == 0
                before = a == 0 or a - 1 < n_on or (a - 1 - n_on) % 2 == 1
                if pickup and before and x == y:  # past the customer: round the loop
                    after, weights = oracle.arcs_from(y)
                    want = min((float(w) + float(legs.into(y)[h])
                                for h, w in zip(after, weights, strict=True)), default=np.inf)
                    n_loops += 1
                assert got[a, b] == want * scale
        assert np.array_equal(legs.legs(start, stops), legs.legs(start, stops, scale=1.0))
    assert n_loops > 50


def test_a_pickup_behind_the_vehicle_costs_the_loop_round() -> None:
    """A customer waits at the start of their link. A vehicle on that link, or one that
    just dropped someone off at its end, is past them and must go round: links
    0 -> 1 -> 2 -> 0 (10, 20, 30 s), plus a spur 0 -> 3 -> 0 (5, 5 s)."""
    from cosim.dispatch.legs import LegTimes
    from cosim.graph import LinkGraph
    from cosim.paths import TravelTimeOracle

    graph = LinkGraph.from_arcs(np.array([[0, 1], [1, 2], [2, 0], [0, 3], [3, 0]]),
                                length_m=np.array([10.0, 20.0, 30.0, 5.0]),
                                speed_limit_mps=np.ones(4))  # fmt: skip
    oracle = TravelTimeOracle(graph)
    legs = LegTimes(oracle, 0.0)
    legs.require([0, 1, 2], [1e9] * 3)
    loop = 5.0 + 10.0  # 0 -> 3 -> 0, from the end of 0 to its end again
    assert legs.loop_s(0) == loop
    assert oracle.loop_path(0) == [0, 3, 0]
    # One passenger on board bound for link 0; a request from link 0 to link 2.
    out = legs.legs(1, np.array([0, 0, 2]), n_onboard=1)
    assert out[1, 2] == loop  # dropoff at the end of 0, then the pickup at its start
    assert out[0, 2] == out[0, 1] == 40.0  # from link 1 the pickup comes first on the way
    # A vehicle on link 0 itself is past the start of it.
    own = legs.legs(0, np.array([0, 2]), n_onboard=0)
    assert own[0, 1] == loop and own[1, 2] == 50.0
    assert legs.legs(0, np.array([0, 2]))[0, 1] == 0.0  # without the stop kinds: as before


def test_a_late_vehicle_on_its_pickups_link_goes_round_the_loop() -> None:
    """A vehicle past the start of the link where its committed customer waits, whose
    pickup deadline has passed: the late plan's searches stop once the stops' links
    are settled, and must still know the loop round (on the city network a run
    stopped here: the leg read as unreachable). Links 0 -> 1 -> 2 -> 0 (10, 20, 30 s)."""
    from cosim.dispatch.legs import LegTimes
    from cosim.dispatch.model import Request, Vehicle
    from cosim.dispatch.trips import late_trips
    from cosim.graph import LinkGraph
    from cosim.paths import TravelTimeOracle

    graph = LinkGraph.from_arcs(np.array([[0, 1], [1, 2], [2, 0]]),
                                length_m=np.array([10.0, 20.0, 30.0]),
                                speed_limit_mps=np.ones(3))  # fmt: skip
    oracle = TravelTimeOracle(graph)
    legs = LegTimes(oracle, 1000.0)
    late = Request("r", 100.0, 0, 2, 50.0, latest_pickup_s=220.0, max_ride_s=120.0)
    taxi = Vehicle("taxi0", 0, 4.0, 4, committed=(late,))
    (trip,) = late_trips({0: taxi}, legs, 1000.0)
    # 4 s to the end of link 0 and round 1, 2, 0 (60 s): picked up at 1064 s, a wait of
    # 964 s; then 1 and 2 (50 s), the direct time, so no delay.
    assert trip.cost_s == 964.0 and trip.end_link == 2
    partial = LegTimes(oracle, 0.0)
    partial.require([0], [1e9], needed=[np.array([0])])
    assert partial.loop_s(0) == 60.0


def test_the_warm_up_compiles_the_kernels_an_epoch_times(tmp_path) -> None:
    """In a fresh process with an empty numba cache, `warm_up` compiles the kernels the
    trip budget's clock runs over (trip layers, shareable pairs) before any epoch."""
    import os
    import subprocess
    import sys

    code = (
        "from cosim.config import DispatchConfig\n"
        "from cosim.dispatch.policies import warm_up\n"
        "from cosim.dispatch.routing import route_layer\n"
        "from cosim.dispatch.shareability import _pairs_feasible\n"
        "from cosim.graph import load_link_graph\n"
        "from cosim.paths import TravelTimeOracle\n"
        "kernels = (route_layer, _pairs_feasible)\n"
        "before = [len(k.signatures) for k in kernels]\n"
        "oracle = TravelTimeOracle(load_link_graph('networks/annarbor/network.net.xml.gz'))\n"
        "warm_up(oracle, DispatchConfig(), t_s=62100.0)\n"
        "print(before, [len(k.signatures) for k in kernels])\n"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True,
                         text=True, timeout=600, check=True)  # fmt: skip
    assert out.stdout.split() == ["[0,", "0]", "[1,", "1]"], out.stdout


def test_a_slow_driver_is_planned_slower() -> None:
    """Vehicle.slowness stretches every leg: the same pickup is made later, and one that
    only a driver at the limit reaches in time is not planned for a slow one."""
    from dataclasses import replace

    from cosim.dispatch.legs import LegTimes
    from cosim.dispatch.model import Request, Vehicle
    from cosim.dispatch.trips import route_trip
    from cosim.graph import LinkGraph
    from cosim.paths import TravelTimeOracle

    graph = LinkGraph.from_arcs(np.array([[0, 1], [1, 2], [2, 0]]),
                                length_m=np.array([10.0, 20.0, 30.0]),
                                speed_limit_mps=np.ones(3))  # fmt: skip
    legs = LegTimes(TravelTimeOracle(graph), 0.0)
    legs.require([0, 1, 2], [1e9] * 3)
    request = Request.make("r", 0.0, 0, 1, 20.0, max_wait_s=45.0, max_delay_s=100.0)
    vehicle = Vehicle("v", 1, 0.0, 2)  # 1 -> 2 -> 0: at the pickup after 40 s
    _, stops = route_trip(vehicle, [request], legs, 0.0)
    assert [s.t_s for s in stops] == [40.0, 60.0]
    _, slow = route_trip(replace(vehicle, slowness=1.1), [request], legs, 0.0)
    assert [s.t_s for s in slow] == pytest.approx([44.0, 66.0])
    assert route_trip(replace(vehicle, slowness=1.2), [request], legs, 0.0) is None
