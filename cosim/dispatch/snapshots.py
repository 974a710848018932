"""Synthetic dispatch snapshots, for the benchmark and the invariant tests.

Vehicles stand on links drawn from trip origins, part way along them. A share
of them carry 1 to 3 passengers bound for trip destinations at most 10 minutes
away, with limits that leave each passenger up to half the delay limit of
slack over a nearest-first delivery plan. The pool holds the epoch's new
requests and some carried over from the last two epochs, all drawn from the
given trip ends; half of the carried-over ones are committed to the nearest
vehicle with room (dispatched in SUMO, so they cannot move).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from cosim.dispatch.model import Onboard, Request, Snapshot, Vehicle
from cosim.paths import TravelTimeOracle


def synthetic_snapshot(
    oracle: TravelTimeOracle,
    origins: NDArray[np.int64],
    destinations: NDArray[np.int64],
    *,
    n_vehicles: int,
    n_new: int,
    t_s: float = 62_100.0,
    capacity: int = 4,
    carrying_share: float = 0.4,
    carried_over: float = 0.5,
    committed_share: float = 0.5,
    max_wait_s: float = 120.0,
    max_delay_s: float = 240.0,
    seed: int = 0,
) -> Snapshot:
    """A snapshot at `t_s`; trip ends are drawn from the paired `origins`/`destinations`."""
    rng = np.random.default_rng(seed)
    link_time = oracle.graph.link_time_s(oracle.speeds_mps)
    v_links = rng.choice(origins, size=n_vehicles)
    carrying = np.flatnonzero(rng.random(n_vehicles) < carrying_share)
    to_dest = oracle.from_links(v_links[carrying]) if carrying.size else np.zeros((0, 0))
    vehicles = []
    k = 0
    for i, link in enumerate(v_links.tolist()):
        remaining_s = float(rng.uniform(0, link_time[link]))
        onboard: list[Onboard] = []
        if k < carrying.size and carrying[k] == i:
            row = to_dest[k]
            k += 1
            near = destinations[row[destinations] <= 600.0]  # plausible for one shared ride
            n_on = int(rng.integers(1, min(3, capacity) + 1)) if near.size else 0
            dests = sorted({int(d) for d in rng.choice(near, n_on)}, key=lambda d: row[d])
            # The vehicle's current plan: nearest destination first. Each passenger's limit
            # leaves some slack over that plan, as an earlier epoch's plan would have.
            t = t_s + remaining_s
            prev_row = row
            for j, dest in enumerate(dests):
                t += float(prev_row[dest])
                prev_row = oracle.from_links([dest])[0] if j + 1 < len(dests) else prev_row
                direct = float(rng.uniform(0, 400)) + float(row[dest])
                deadline = t + float(rng.uniform(0, max_delay_s / 2))
                t_pick = min(deadline - direct - max_delay_s, t_s - 1.0)
                r = Request(f"on{i}.{j}", t_pick - rng.uniform(0, max_wait_s), -1, dest,
                            direct, t_pick, direct + max_delay_s)  # fmt: skip
                onboard.append(Onboard(r, t_pick))
        vehicles.append(Vehicle(f"v{i}", link, remaining_s, capacity, tuple(onboard)))
    n_old = round(n_new * carried_over)
    pick = rng.choice(origins.size, size=n_new + n_old, replace=False)
    direct_s = oracle.from_links(origins[pick])[np.arange(pick.size), destinations[pick]]
    t_req = np.concatenate([t_s - rng.uniform(0, 30, n_new), t_s - rng.uniform(30, 90, n_old)])
    requests = [
        Request.make(
            f"r{j}",
            float(t_req[j]),
            int(origins[p]),
            int(destinations[p]),
            float(direct_s[j]),
            max_wait_s=max_wait_s,
            max_delay_s=max_delay_s,
        )
        for j, p in enumerate(pick.tolist())
        if origins[p] != destinations[p]
    ]
    # Some carried-over requests were dispatched last epoch: committed to the nearest
    # vehicle that had room for them (which may not make it in time any more).
    pool: list[Request] = []
    links = np.array([v.link for v in vehicles], dtype=np.int64)
    taken: set[int] = set()
    for r in requests:
        if r.t_request_s >= t_s - 30 or rng.random() >= committed_share:
            pool.append(r)
            continue
        arrive = oracle.to_links([r.origin], limit_s=max_wait_s)[0][links]
        order = [int(v) for v in np.argsort(arrive) if np.isfinite(arrive[v]) and v not in taken]
        room = [v for v in order if vehicles[v].free_seats > 0]
        if not room:
            pool.append(r)
            continue
        taken.add(room[0])
        vehicles[room[0]] = replace(vehicles[room[0]], committed=(r,))
    return Snapshot(t_s, tuple(vehicles), tuple(pool))
