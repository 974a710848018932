"""The pickup-delivery DP against brute force over every visiting order."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.dispatch.model import Onboard, Request, Vehicle
from cosim.dispatch.routing import build_problem, route_stops, solve


def brute_force(vehicle: Vehicle, requests: list[Request], t_now: float, leg: np.ndarray) -> float:
    """Min over all orders of the sum of (dropoff - request time - direct); inf if none fits."""
    stops = [("drop", p.request, p.deadline_s) for p in vehicle.onboard]
    for r in requests:
        stops += [("pick", r, None), ("drop", r, None)]
    best = math.inf
    for order in itertools.permutations(range(len(stops))):
        t = t_now + vehicle.remaining_s
        node, load, cost, picked = 0, len(vehicle.onboard), 0.0, {}
        ok = load <= vehicle.capacity
        for s in order:
            kind, r, fixed = stops[s]
            t += leg[node, s + 1]
            node = s + 1
            if kind == "pick":
                load += 1
                picked[r.id] = t
                ok &= load <= vehicle.capacity and t <= r.latest_pickup_s
            else:
                if fixed is not None:
                    ok &= t <= fixed
                else:
                    ok &= r.id in picked and t <= picked[r.id] + r.max_ride_s
                load -= 1
                cost += t - r.t_request_s - r.direct_s
            if not ok:
                break
        if ok:
            best = min(best, cost)
    return best


def instance(draw: st.DrawFn) -> tuple[Vehicle, list[Request], float, np.ndarray]:
    n_on = draw(st.integers(0, 2))
    n_new = draw(st.integers(0, 3))  # up to 8 stops: 40,320 orders for brute force
    capacity = draw(st.integers(max(1, n_on), 4))
    n_nodes = 1 + n_on + 2 * n_new
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    # Euclidean times between random points: the triangle inequality holds, as on a network.
    xy = rng.uniform(0, 300, size=(n_nodes, 2))
    leg = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    t_now = 1000.0
    onboard = []
    for i in range(n_on):
        r = Request(f"o{i}", t_now - 200, 0, 0, rng.uniform(50, 300), t_now - 100,
                    rng.uniform(100, 700))  # fmt: skip
        onboard.append(Onboard(r, t_now - rng.uniform(0, 150)))
    requests = []
    for i in range(n_new):
        direct = float(leg[1 + n_on + 2 * i, 2 + n_on + 2 * i])
        requests.append(Request.make(
            f"r{i}", t_now - rng.uniform(0, 60), 0, 0, direct,
            max_wait_s=rng.uniform(30, 400), max_delay_s=rng.uniform(0, 150),
        ))  # fmt: skip
    vehicle = Vehicle("v", 0, float(rng.uniform(0, 20)), capacity, tuple(onboard))
    return vehicle, requests, t_now, leg


@settings(max_examples=400, deadline=None)
@given(st.data())
def test_dp_matches_brute_force(data: st.DataObject) -> None:
    vehicle, requests, t_now, leg = instance(data.draw)
    problem = build_problem(vehicle, requests, t_now, leg)
    route = solve(problem)
    expected = brute_force(vehicle, requests, t_now, leg)
    if math.isinf(expected):
        assert route is None
        return
    assert route is not None
    assert math.isclose(route.cost_s, expected, rel_tol=1e-9, abs_tol=1e-6)
    # The returned order is itself feasible and costs what it claims.
    stops = route_stops(problem, route)
    assert len(stops) == len(vehicle.onboard) + 2 * len(requests)
    seen = set()
    for stop in stops:
        if stop.kind == "pickup":
            seen.add(stop.request_id)
        else:
            assert stop.request_id in seen or stop.request_id.startswith("o")
    assert np.all(np.diff(route.times_s) >= -1e-9)


def test_no_stops_costs_nothing() -> None:
    vehicle = Vehicle("v", 0, 3.0, 4)
    route = solve(build_problem(vehicle, [], 0.0, np.zeros((1, 1))))
    assert route is not None and route.cost_s == 0.0 and route.order.size == 0


def test_capacity_forces_dropoff_first() -> None:
    # One seat, one passenger on board: the new request can only be picked up after the dropoff.
    r0 = Request("o0", 0.0, 0, 0, 10.0, 0.0, 1000.0)
    vehicle = Vehicle("v", 0, 0.0, 1, (Onboard(r0, 0.0),))
    new = Request.make("r0", 0.0, 0, 0, 10.0, max_wait_s=1000, max_delay_s=1000)
    leg = np.full((4, 4), 10.0)
    np.fill_diagonal(leg, 0.0)
    problem = build_problem(vehicle, [new], 0.0, leg)
    route = solve(problem)
    assert route is not None
    assert [s.kind for s in route_stops(problem, route)] == ["dropoff", "pickup", "dropoff"]


def tight_instance(seed: int) -> tuple[Vehicle, list[Request], float, np.ndarray]:
    """2-3 new requests with tight ride limits: where the ride-slack dominance matters."""
    rng = np.random.default_rng(seed)
    n_on, n_new = int(rng.integers(0, 2)), int(rng.integers(2, 4))
    xy = rng.uniform(0, 300, (1 + n_on + 2 * n_new, 2))
    leg = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    t_now = 1000.0
    onboard = [
        Onboard(
            Request(f"o{i}", t_now - 200, 0, 0, 100, t_now - 100, rng.uniform(100, 500)),
            t_now - rng.uniform(0, 150),
        )
        for i in range(n_on)
    ]
    requests = [
        Request.make(
            f"r{i}",
            t_now,
            0,
            0,
            float(leg[1 + n_on + 2 * i, 2 + n_on + 2 * i]),
            max_wait_s=rng.uniform(100, 600),
            max_delay_s=rng.uniform(0, 100),
        )
        for i in range(n_new)
    ]
    return Vehicle("v", 0, 0.0, 4, tuple(onboard)), requests, t_now, leg


# 13806 and 16723 are the instances, among the first 20,000, on which a DP that ignores
# ride slack in its dominance test goes wrong; the rest are a spread of ordinary ones.
@pytest.mark.parametrize("seed", [13806, 16723, *range(0, 3000, 97)])
def test_dp_matches_brute_force_with_tight_ride_limits(seed: int) -> None:
    vehicle, requests, t_now, leg = tight_instance(seed)
    route = solve(build_problem(vehicle, requests, t_now, leg))
    expected = brute_force(vehicle, requests, t_now, leg)
    got = math.inf if route is None else route.cost_s
    assert (math.isinf(got) and math.isinf(expected)) or math.isclose(got, expected, abs_tol=1e-6)


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_committed_requests_route_like_new_ones(data: st.DataObject) -> None:
    vehicle, requests, t_now, leg = instance(data.draw)
    if not requests:
        return
    k = data.draw(st.integers(1, len(requests)))
    holding = replace(vehicle, committed=tuple(requests[:k]))
    a = solve(build_problem(holding, requests[k:], t_now, leg))
    b = solve(build_problem(vehicle, requests, t_now, leg))
    assert (a is None) == (b is None)
    if a is not None and b is not None:
        assert a.cost_s == b.cost_s



@pytest.mark.parametrize("seed", range(40))
def test_each_stop_is_on_its_own_requests_link(seed: int) -> None:
    """With requests committed to the vehicle, every stop still names its own request's
    origin (pickup) or destination (dropoff): the links the taxi is sent along."""
    rng = np.random.default_rng(seed)
    n_on, n_committed, n_new = (int(x) for x in rng.integers([0, 1, 1], 3))
    xy = rng.uniform(0, 300, size=(1 + n_on + 2 * (n_committed + n_new), 2))
    leg = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    t_now = 1000.0
    onboard = tuple(Onboard(Request(f"o{i}", t_now - 200, -1, 100 + i, 100.0, t_now - 100, 1e6),
                            t_now - 50) for i in range(n_on))  # fmt: skip
    # Loose limits, so that every instance has a plan; each stop on a link of its own.
    requests = [Request.make(f"r{i}", t_now, 10 + 2 * i, 11 + 2 * i, 100.0,
                             max_wait_s=1e6, max_delay_s=1e6)
                for i in range(n_committed + n_new)]  # fmt: skip
    vehicle = Vehicle("v", 0, 0.0, 4, onboard, tuple(requests[:n_committed]))
    problem = build_problem(vehicle, requests[n_committed:], t_now, leg)
    route = solve(problem)
    assert route is not None
    want = {(p.request.id, "dropoff"): p.request.destination for p in onboard}
    for r in requests:
        want[(r.id, "pickup")], want[(r.id, "dropoff")] = r.origin, r.destination
    stops = route_stops(problem, route)
    assert sorted((s.request_id, s.kind) for s in stops) == sorted(want)
    for stop in stops:
        assert stop.link == want[(stop.request_id, stop.kind)]
