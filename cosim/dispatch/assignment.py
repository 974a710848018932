"""The assignment ILP (paper eq. 12-14 and 18-19) on HiGHS, with the KL regularization.

Variables: one binary per trip (base trips included) and one per pool
request, "left unassigned". Each vehicle takes exactly one of its trips
(eq. 18: its base trip is the "no new requests" option); each request is in
exactly one chosen trip or unassigned (eq. 14). The cost is the trips' wait +
delay, plus a penalty per unassigned request (eq. 12), plus the KL term
(eq. 19, `kl_costs`).

Vehicles and requests fall apart into independent components (a vehicle and
the requests its trips could take, transitively); each is solved on its own:
a single vehicle by direct comparison, a larger one on HiGHS with the
matrix passed whole in CSC form and a greedy solution as the starting point.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass

import highspy
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from cosim.dispatch.trips import Trip


@dataclass(frozen=True)
class Assignment:
    chosen: list[int]  # indices into the trips, one per vehicle that has any trip
    unassigned: list[int]  # pool indices left out
    objective: float
    gap: float  # worst relative MIP gap over the components HiGHS solved
    components: int
    seconds: float
    # Per component HiGHS did not solve to optimality: what was used instead, and why.
    fallbacks: tuple[str, ...] = ()

    @property
    def status(self) -> str:
        """ "optimal", or the components' fallbacks (e.g. "time limit: greedy start")."""
        return "; ".join(sorted(set(self.fallbacks))) or "optimal"


def kl_costs(
    trips: list[Trip],
    *,
    vehicle_links: NDArray[np.int64],
    capacities: NDArray[np.int64],
    onboard: NDArray[np.int64],
    link_region: NDArray[np.int64],
    q: NDArray[np.float64],
    w_r: float,
) -> NDArray[np.float64]:
    """Per trip, the linear Jensen bound of the KL term (paper eq. 17, 19).

    A vehicle under a plan travels between the region of its current link and
    the region of its last stop (an idle vehicle: its own region twice) with
    s = capacity - passengers it carries under the plan free seats. Its term is
    -w_r * K^2 q[o, d] * log(s): q is scaled by the number of region pairs so
    that w_r is in seconds per nat at average demand (see docs/method.md).
    Vehicles with no free seat offer no space and get no term.
    """
    out = np.zeros(len(trips))
    if w_r == 0.0 or not trips:
        return out
    scale = float(q.size)
    for i, trip in enumerate(trips):
        v = trip.vehicle
        seats = int(capacities[v] - onboard[v] - len(trip.requests))
        if seats <= 0:
            continue
        o = link_region[vehicle_links[v]]
        d = link_region[trip.end_link]
        out[i] = -w_r * scale * q[o, d] * np.log(seats)
    return out


def assign(
    trips: list[Trip],
    n_requests: int,
    *,
    costs: NDArray[np.float64] | None = None,
    penalty: NDArray[np.float64],
    time_limit_s: float = 10.0,
    mip_gap: float = 1e-4,
) -> Assignment:
    """The cheapest choice of one trip per vehicle; `costs` default to the trips' own."""
    start = time.perf_counter()
    cost = np.array([t.cost_s for t in trips]) if costs is None else np.asarray(costs, float)
    vehicles = sorted({t.vehicle for t in trips})
    v_index = {v: i for i, v in enumerate(vehicles)}
    n_v = len(vehicles)
    # Bipartite graph vehicles (0..n_v) + requests (n_v..): connected components.
    rows, cols = [], []
    for t in trips:
        for r in t.requests:
            rows.append(v_index[t.vehicle])
            cols.append(n_v + r)
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_v + n_requests,) * 2)
    n_comp, label = connected_components(graph, directed=False)
    by_comp: dict[int, list[int]] = {}
    for i, t in enumerate(trips):
        by_comp.setdefault(int(label[v_index[t.vehicle]]), []).append(i)
    chosen: list[int] = []
    covered: set[int] = set()
    objective, gap = 0.0, 0.0
    fallbacks: list[str] = []
    for comp_trips in by_comp.values():
        comp_requests = sorted({r for i in comp_trips for r in trips[i].requests})
        if len({trips[i].vehicle for i in comp_trips}) == 1:
            pick = [
                min(comp_trips, key=lambda i: (cost[i] - penalty[list(trips[i].requests)].sum(), i))
            ]
            comp_gap = 0.0
        else:
            pick, comp_gap, fallback = _solve_ilp(trips, comp_trips, comp_requests, cost,
                                                  penalty, time_limit_s=time_limit_s,
                                                  mip_gap=mip_gap)  # fmt: skip
            if fallback:
                fallbacks.append(fallback)
        chosen += pick
        gap = max(gap, comp_gap)
        got = {r for i in pick for r in trips[i].requests}
        covered |= got
        objective += float(cost[pick].sum()) + float(
            penalty[[r for r in comp_requests if r not in got]].sum()
        )
    unassigned = [r for r in range(n_requests) if r not in covered]
    # Requests no trip could take are unassigned in every solution: their penalty is a constant.
    objective += float(penalty[[r for r in unassigned if label[n_v + r] not in by_comp]].sum())
    return Assignment(
        sorted(chosen),
        unassigned,
        objective,
        gap,
        n_comp,
        time.perf_counter() - start,
        tuple(fallbacks),
    )


def greedy(trips: list[Trip], trip_ids: list[int], cost: NDArray[np.float64]) -> list[int]:
    """Largest trips first, cheapest first among equals, while vehicle and requests are free."""
    taken_v: set[int] = set()
    taken_r: set[int] = set()
    pick = []
    for i in sorted(trip_ids, key=lambda i: (-len(trips[i].requests), cost[i], i)):
        t = trips[i]
        if t.vehicle in taken_v or taken_r.intersection(t.requests):
            continue
        if not t.requests:
            continue  # base trips fill in below, for the vehicles left over
        pick.append(i)
        taken_v.add(t.vehicle)
        taken_r.update(t.requests)
    for i in trip_ids:
        if not trips[i].requests and trips[i].vehicle not in taken_v:
            pick.append(i)
            taken_v.add(trips[i].vehicle)
    return pick


def _highs() -> highspy.Highs:
    """A Highs instance; the first one of a process prints a banner on fd 1, which is muted
    so that the JSON lines and tables on stdout stay clean."""
    global _BANNER_SHOWN
    if _BANNER_SHOWN:
        return highspy.Highs()
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            h = highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    _BANNER_SHOWN = True
    return h


_BANNER_SHOWN = False


def _solve_ilp(
    trips: list[Trip], trip_ids: list[int], requests: list[int], cost: NDArray[np.float64],
    penalty: NDArray[np.float64], *, time_limit_s: float, mip_gap: float,
) -> tuple[list[int], float, str]:  # fmt: skip
    """One component on HiGHS: the chosen trips, the MIP gap, and "" or what was used
    instead of an optimal solution and why.

    The LP relaxation comes first: where its optimal vertex is integral, as it mostly
    is for this set partitioning, it is the ILP's optimum too (no integral solution
    can beat the relaxation), and HiGHS's MIP machinery, several times slower on the
    same model, is skipped. Otherwise the MIP runs from a greedy start.
    """
    started = time.perf_counter()
    vehicles = sorted({trips[i].vehicle for i in trip_ids})
    v_row = {v: k for k, v in enumerate(vehicles)}
    r_row = {r: len(vehicles) + k for k, r in enumerate(requests)}
    n_t, n_r = len(trip_ids), len(requests)
    starts, index = [0], []
    for i in trip_ids:
        index += [v_row[trips[i].vehicle]] + [r_row[r] for r in trips[i].requests]
        starts.append(len(index))
    for r in requests:  # the "unassigned" column of each request
        index.append(r_row[r])
        starts.append(len(index))
    n_col, n_row = n_t + n_r, len(vehicles) + n_r
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n_col, n_row
    lp.col_cost_ = np.concatenate([cost[trip_ids], penalty[requests]])
    lp.col_lower_, lp.col_upper_ = np.zeros(n_col), np.ones(n_col)
    lp.row_lower_ = lp.row_upper_ = np.ones(n_row)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = np.array(starts, dtype=np.int32)
    lp.a_matrix_.index_ = np.array(index, dtype=np.int32)
    lp.a_matrix_.value_ = np.ones(len(index))

    relaxed = _run(lp, time_limit_s=time_limit_s, mip_gap=mip_gap)
    if isinstance(relaxed, np.ndarray) and np.all(np.abs(relaxed - np.round(relaxed)) <= 1e-9):
        return [trip_ids[k] for k in range(n_t) if relaxed[k] > 0.5], 0.0, ""

    start_pick = greedy(trips, trip_ids, cost)
    warm = np.zeros(n_col)
    position = {i: k for k, i in enumerate(trip_ids)}
    warm[[position[i] for i in start_pick]] = 1.0
    got = {r for i in start_pick for r in trips[i].requests}
    for k, r in enumerate(requests):
        warm[n_t + k] = 0.0 if r in got else 1.0
    lp.integrality_ = [highspy.HighsVarType.kInteger] * n_col
    left_s = max(time_limit_s - (time.perf_counter() - started), 0.0)
    solved = _run(lp, time_limit_s=left_s, mip_gap=mip_gap, start=warm)
    if isinstance(solved, str):
        return start_pick, float("inf"), f"{solved}: greedy start"
    values, gap, why = solved
    pick = [trip_ids[k] for k in range(n_t) if values[k] > 0.5]
    return pick, gap, why and f"{why}: best incumbent"


def _run(
    lp: highspy.HighsLp, *, time_limit_s: float, mip_gap: float,
    start: NDArray[np.float64] | None = None,
) -> NDArray[np.float64] | tuple[NDArray[np.float64], float, str] | str:  # fmt: skip
    """Solve `lp` on HiGHS. An LP (no integrality): its optimal values, or why there are
    none. A MIP: its values, gap and "" (optimal) or why not optimal, or why there is no
    usable incumbent."""
    h = _highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("time_limit", float(time_limit_s))
    h.setOptionValue("mip_rel_gap", float(mip_gap))
    h.setOptionValue("threads", 1)
    h.passModel(lp)
    if start is not None:
        solution = highspy.HighsSolution()
        solution.col_value = list(start)
        solution.value_valid = True
        h.setSolution(solution)
    try:
        h.run()
    except Exception as exc:  # HiGHS failing must not end the run: the caller has a start
        return f"HiGHS error ({exc})"
    status = h.getModelStatus()
    values = np.asarray(h.getSolution().col_value)
    optimal = status == highspy.HighsModelStatus.kOptimal
    why = (
        "time limit"
        if status == highspy.HighsModelStatus.kTimeLimit
        else (f"HiGHS {h.modelStatusToString(status)}")
    )
    if start is None:
        return values if optimal and values.size == lp.num_col_ else why
    feasible = h.getInfo().primal_solution_status == 2  # kSolutionStatusFeasible
    if values.size != lp.num_col_ or not (optimal or feasible):
        # No usable incumbent (a time limit hit early, or a solver failure): the greedy
        # start is a valid assignment, so the epoch goes on with it.
        return why
    return values, float(h.getInfo().mip_gap), "" if optimal else why
