"""The co-simulation: SUMO meso with taxis and background traffic, dispatched every epoch.

Before the first epoch SUMO runs the background traffic alone for
`traffic.warmup_s`; then the fleet enters, sampled from trip origins, and
every `dispatch.epoch_s` the loop runs these phases, in this order:

1. **persons**: the requests of the coming epoch become SUMO persons that ask
   for a taxi at their request time;
2. **advance**: SUMO runs to the epoch's end; pickups and dropoffs are
   recorded as SUMO reports them, with the taxi's odometer;
3. **read**: the fleet (link, position, passengers), the open reservations
   (new requests join the pool) and the link speeds (smoothed);
4. **oracle**: `travel_times = "dynamic"` plans on SUMO's current smoothed
   speeds; `"static"` (the paper's assumption) on the smoothed speeds at the
   end of the warm-up, never updated;
5. **snapshot**: vehicles with their passengers and committed requests, and
   the pool;
6. **policy**: plans, rejections and the epoch record;
7. **apply**: each plan with new pickups goes to SUMO (`dispatchTaxi`); a
   refusal is logged and its requests stay in the pool; a rejected request's
   person leaves SUMO;
8. **emit**: the epoch's row of epochs.csv and its events.

Once SUMO has a reservation in a taxi's plan it cannot take it back (1.28),
so a dispatched request is committed to its taxi; requests not yet dispatched
may go to any vehicle. With `dispatch.policy = "sumo:..."` SUMO's own
dispatcher runs instead of phases 4-7, on the same scenario, and requests
still waiting `dispatch.reject_after_s` after their request time are
rejected, as ours would be. Events stream to events.jsonl as they happen, so
a run that dies still leaves what it had.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from cosim._io import (
    atomic_path,
    ensure_output_dir,
    write_csv_atomic,
    write_json_atomic,
    write_text_atomic,
)
from cosim.config import Config, dumps
from cosim.demand.build import build_demand
from cosim.dispatch.model import Onboard, Request, Snapshot, Vehicle
from cosim.metrics import REQUEST_COLUMNS, Outcome, Reading, summarize, sumo_rides
from cosim.paths import TravelTimeOracle
from cosim.traffic.background import routed_background
from cosim.traffic.speeds import SpeedSampler
from cosim.traffic.sumo import SumoKernel, taxi_options, taxi_type_xml

EPOCH_COLUMNS = [
    "t",
    "n_new",
    "n_pool",
    "n_rv_edges",
    "n_trips",
    "ilp_s",
    "total_s",
    "objective",
    "n_assigned",
    "n_rebalanced",
]
NOT_PICKED_UP = "not picked up by the end of the run"
ON_BOARD_AT_END = "on board at the end of the run"
TIMED_OUT = "waited dispatch.reject_after_s without a pickup"
SAME_LINK = "origin and destination are the same link"


@dataclass
class Record:
    """One request through the run."""

    id: str
    t_request_s: float
    origin: int
    destination: int
    state: str = "future"  # future, waiting, committed, onboard, served, rejected
    direct_s: float = math.nan  # with SUMO's speeds when it joined the pool (metrics)
    plan_direct_s: float = math.nan  # with the policy's travel times (planning)
    latest_pickup_s: float = math.nan
    vehicle: str = ""
    t_pickup_s: float = math.nan
    t_dropoff_s: float = math.nan
    reason: str = ""


class CoSimulation:
    """One `cosim run` (see the module docstring)."""

    def __init__(
        self,
        config: Config,
        out_dir: str | Path,
        *,
        progress: bool = True,
        sumo_options: Sequence[str] = (),
    ) -> None:
        self.sumo_options = list(sumo_options)  # appended to ours (e.g. more additional files)
        self.config = config
        self.out = ensure_output_dir(out_dir)
        self.progress = progress
        self._by_vehicle: dict[str, list[Record]] = {}

    # ------------------------------------------------------------------ run
    def run(self) -> dict[str, Any]:
        cfg = self.config
        started = time.perf_counter()
        demand = build_demand(cfg)
        graph = demand.graph
        sim, disp = cfg.sim, cfg.dispatch
        begin, end = sim.begin_s, sim.begin_s + sim.duration_s
        req = demand.requests
        window = (req.t_s >= begin) & (req.t_s < end)
        self.records = {
            rid: Record(rid, float(t), int(o), int(d))
            for rid, t, o, d, inside in zip(
                req.ids, req.t_s, req.origin, req.destination, window, strict=True
            )
            if inside
        }
        for r in self.records.values():
            if r.origin == r.destination:  # no ride to give: never sent to SUMO
                r.state, r.reason, r.direct_s = "rejected", SAME_LINK, 0.0
        routes, _ = routed_background(demand.trips, graph, demand.net_path, progress=self.progress)
        # Both plan on link times as SUMO meso realizes them (segments of whole steps).
        self.truth = TravelTimeOracle(graph, meso=True)
        self.plan_oracle = (
            self.truth if disp.travel_times == "dynamic" else TravelTimeOracle(graph, meso=True)
        )
        builtin = disp.policy.startswith("sumo:")
        policy = None if builtin else self._policy(demand)
        link_index = {lid: i for i, lid in enumerate(graph.link_ids)}
        self.length_m = graph.length_m
        sumo_dir = ensure_output_dir(self.out / "sumo")
        vtype = sumo_dir / "fleet.add.xml"
        write_text_atomic(vtype, taxi_type_xml(cfg.fleet.capacity))
        extra = list(self.sumo_options)
        additional = [str(vtype)]
        if "--additional-files" in extra:  # merged with ours: SUMO reads one list
            k = extra.index("--additional-files")
            additional.append(extra[k + 1])
            del extra[k : k + 2]
        options = [
            *taxi_options(disp.policy[5:] if builtin else "traci", period_s=disp.epoch_s),
            "--additional-files",
            ",".join(additional),
            "--tripinfo-output",
            str(sumo_dir / "tripinfo.xml"),
            "--tripinfo-output.write-unfinished",
            "true",
            "--personinfo-output",
            str(sumo_dir / "personinfo.xml"),
            *extra,
        ]
        kernel = SumoKernel(
            demand.net_path,
            graph.link_ids,
            route_files=[routes],
            begin_s=begin - cfg.traffic.warmup_s,
            end_s=end + 1,
            scale=cfg.traffic.background_scale,
            seed=sim.seed,
            extra_options=options,
        )
        sampler = SpeedSampler(graph.speed_limit_mps, smoothing=cfg.traffic.speed_smoothing)
        rng = np.random.default_rng(sim.seed)
        origins = demand.trips.origin
        taxi_ids = [f"taxi{i}" for i in range(cfg.fleet.size)]
        # Odometers start at 0 when the taxis enter, at the first epoch.
        self.log: dict[str, list[Reading]] = {t: [Reading(begin, 0.0, 0)] for t in taxi_ids}
        self.watch: set[str] = set()
        self.riding: dict[str, str] = {}
        epochs_rows: list[list[Any]] = []
        dispatch_times: list[float] = []
        occupancy: list[float] = []
        n_epochs = math.ceil(sim.duration_s / disp.epoch_s - 1e-9)
        with (
            open(self.out / "events.jsonl", "w", buffering=1) as events,
            kernel,
            tqdm(
                total=sim.duration_s,
                unit="sim s",
                desc=f"run {disp.policy}",
                disable=not self.progress,
            ) as bar,
        ):
            self.events = events
            t = begin - cfg.traffic.warmup_s
            while t < begin:  # warm-up: background traffic alone
                t = min(t + cfg.traffic.speed_sample_s, begin)
                kernel.step_to(t)
                sampler.update(t, *kernel.link_states())
            if self.plan_oracle is not self.truth:  # static: the warm-up's speeds, held fixed
                self.plan_oracle.set_speeds(sampler.speeds_mps)
            for taxi, link in zip(taxi_ids, rng.choice(origins, size=len(taxi_ids)), strict=True):
                kernel.add_taxi(taxi, graph.link_ids[int(link)])
            self._emit("fleet", t=begin, taxis=len(taxi_ids))
            pending = sorted(
                (r for r in self.records.values() if r.state == "future"),
                key=lambda r: r.t_request_s,
            )
            next_person = 0
            for k in range(1, n_epochs + 1):
                t_end = min(begin + k * disp.epoch_s, end)
                # 1. persons
                while next_person < len(pending) and pending[next_person].t_request_s < t_end:
                    r = pending[next_person]
                    kernel.add_person(
                        r.id, graph.link_ids[r.origin], graph.link_ids[r.destination], r.t_request_s
                    )
                    self.watch.add(r.id)
                    next_person += 1
                # 2. advance
                for ev in kernel.advance(t_end, self.watch, self.riding):
                    self._person_event(ev.kind, ev.person, ev.taxi, ev.t_s, ev.odometer_m)
                bar.update(t_end - bar.n - begin)
                if k == n_epochs:
                    break
                # 3. read
                sampler.update(t_end, *kernel.link_states())
                self.truth.set_speeds(sampler.speeds_mps)
                taxis = kernel.taxis(taxi_ids)
                if k == 1 and len(taxis) < len(taxi_ids):
                    self._emit("fleet_lost", t=t_end, present=len(taxis), expected=len(taxi_ids))
                # SUMO's own dispatchers: no reservations are read (see SumoKernel.advance).
                open_res = {} if policy is None else {r.person: r for r in kernel.reservations()}
                n_new = self._join_pool(open_res, t_end, all_due=policy is None)
                self._release_orphans({tx.id for tx in taxis}, t_end)
                self._index_committed()
                operating = [tx for tx in taxis if tx.persons or self._committed(tx.id)]
                planned = sum(len(tx.persons) + len(self._committed(tx.id)) for tx in operating)
                occupancy.append(planned / len(operating) if operating else 0.0)
                if policy is None:
                    self._time_out(kernel, t_end)
                    epochs_rows.append([t_end, n_new, self._n_waiting()] + [""] * 7)
                    continue
                # 4-5. oracle (the dynamic one is the truth oracle) and snapshot
                snapshot = self._snapshot(taxis, link_index, t_end)
                # 6. policy
                result = policy(snapshot)
                rec = result.record
                dispatch_times.append(rec.total_s)
                # 7. apply
                self._apply(kernel, result, open_res, t_end)
                # 8. emit
                epochs_rows.append(
                    [
                        t_end,
                        n_new,
                        rec.n_pool,
                        rec.n_rv_edges,
                        rec.n_trips,
                        round(rec.ilp_s, 4),
                        round(rec.total_s, 4),
                        round(rec.objective, 2),
                        rec.n_assigned,
                        rec.n_rebalanced,
                    ]
                )
                self._emit(
                    "epoch",
                    t=t_end,
                    **{
                        k2: getattr(rec, k2)
                        for k2 in (
                            "n_pool",
                            "n_rv_edges",
                            "n_trips",
                            "n_assigned",
                            "n_rebalanced",
                            "n_rejected",
                            "n_reroute_failed",
                            "total_s",
                        )
                    },
                    occupancy=occupancy[-1],
                )
            final_taxis = kernel.taxis(taxi_ids)
        for tx in final_taxis:  # close every odometer log at the end of the run
            self.log[tx.id].append(Reading(end, tx.odometer_m, len(tx.persons)))
        # SUMO's own record of each finished ride is the one scored; the events saw the
        # same rides a step or two late (a person is seen in the taxi after boarding).
        for person, (board, alight, taxi) in sumo_rides(sumo_dir / "personinfo.xml").items():
            ride = self.records.get(person)
            if ride is not None and ride.state == "served":
                ride.t_pickup_s, ride.t_dropoff_s, ride.vehicle = board, alight, taxi
        outcomes = self._outcomes(graph.link_ids)
        summary = summarize(
            outcomes,
            self.log,
            max_wait_s=disp.max_wait_s,
            max_delay_s=disp.max_delay_s,
            dispatch_times_s=dispatch_times,
            customers_per_vehicle=occupancy,
            fleet_size=cfg.fleet.size,
            epochs=len(epochs_rows),
            sim_time_s=sim.duration_s,
            wall_time_s=time.perf_counter() - started,
            policy=disp.policy,
            travel_times=disp.travel_times,
            network=str(demand.net_path),
            seed=sim.seed,
        )
        summary["teleports"] = kernel.stats.teleports
        self._write(outcomes, epochs_rows, summary, occupancy)
        return summary

    # ------------------------------------------------------------ phases
    def _policy(self, demand: Any) -> Any:
        from cosim.demand.od import training_q
        from cosim.dispatch.policies import make_policy
        from cosim.partition.pipeline import link_regions

        cfg = self.config
        if cfg.dispatch.policy == "reactive":
            return make_policy("reactive", self.plan_oracle, cfg.dispatch)
        regions = link_regions(cfg, demand.net_path, demand.graph, progress=self.progress)
        n_regions = int(regions.max()) + 1
        q = training_q(demand.graph, demand.clusters, cfg.demand, regions, n_regions=n_regions)
        return make_policy("dpgmm", self.plan_oracle, cfg.dispatch, link_region=regions, q=q.at)

    def _join_pool(self, open_res: dict[str, Any], t_s: float, *, all_due: bool) -> int:
        """Requests SUMO now lists (or, with `all_due`, all those due by now) join the
        pool; their direct times are taken now."""
        new = [
            r
            for r in self.records.values()
            if (r.state == "future" and (r.id in open_res or (all_due and r.t_request_s <= t_s)))
            # picked up within the epoch of its request (SUMO's own dispatchers can be that quick)
            or (r.state in ("onboard", "served") and math.isnan(r.direct_s))
        ]
        if not new:
            return 0
        origins = [r.origin for r in new]
        truth = self.truth.from_links(origins)
        plan = truth if self.plan_oracle is self.truth else self.plan_oracle.from_links(origins)
        graph = self.truth.graph
        truth_link = graph.link_time_s(self.truth.speeds_mps, meso=True)
        plan_link = graph.link_time_s(self.plan_oracle.speeds_mps, meso=True)
        joined = 0
        for i, r in enumerate(new):
            if r.state == "future":
                r.state = "waiting"
                joined += 1
            # The customer waits at the start of the origin link; the graph measures from
            # its end. The ride covers the origin link too, so the direct time does; the
            # planner, picking up at the link's end, gets the link's time to do so.
            r.direct_s = float(truth_link[r.origin] + truth[i, r.destination])
            r.plan_direct_s = float(plan[i, r.destination])
            r.latest_pickup_s = (
                r.t_request_s + self.config.dispatch.max_wait_s + float(plan_link[r.origin])
            )
            self._emit("request", t=t_s, request=r.id, t_request=r.t_request_s)
        return joined

    def _committed(self, taxi: str) -> list[Record]:
        return self._by_vehicle.get(taxi, [])

    def _release_orphans(self, present: set[str], t_s: float) -> None:
        """Committed requests whose taxi has left SUMO go back to the pool."""
        for r in self.records.values():
            if r.state == "committed" and r.vehicle not in present:
                self._emit("vehicle_lost", t=t_s, request=r.id, vehicle=r.vehicle)
                r.state, r.vehicle = "waiting", ""

    def _index_committed(self) -> None:
        self._by_vehicle = {}
        for r in self.records.values():
            if r.state == "committed":
                self._by_vehicle.setdefault(r.vehicle, []).append(r)

    def _request(self, r: Record) -> Request:
        return Request(
            r.id,
            r.t_request_s,
            r.origin,
            r.destination,
            r.plan_direct_s,
            r.latest_pickup_s,
            r.plan_direct_s + self.config.dispatch.max_delay_s,
        )

    def _snapshot(self, taxis: list[Any], link_index: dict[str, int], t_s: float) -> Snapshot:
        link_time = self.plan_oracle.graph.link_time_s(self.plan_oracle.speeds_mps, meso=True)
        vehicles = []
        for tx in taxis:
            link = link_index.get(tx.edge)
            if link is None:
                continue  # off the link graph this step (it will be back next epoch)
            frac = min(max(tx.pos_m / max(self.length_m[link], 1e-9), 0.0), 1.0)
            onboard = tuple(
                Onboard(self._request(self.records[p]), self.records[p].t_pickup_s)
                for p in tx.persons
                if p in self.records
            )
            committed = tuple(self._request(r) for r in self._committed(tx.id))
            vehicles.append(
                Vehicle(
                    tx.id,
                    link,
                    (1.0 - frac) * float(link_time[link]),
                    self.config.fleet.capacity,
                    onboard,
                    committed,
                )
            )
        pool = tuple(self._request(r) for r in self.records.values() if r.state == "waiting")
        return Snapshot(t_s, tuple(vehicles), pool)

    def _apply(self, kernel: SumoKernel, result: Any, open_res: dict[str, Any], t_s: float) -> None:
        for rid, reason in result.rejected.items():
            r = self.records[rid]
            r.state, r.reason = "rejected", reason
            kernel.remove_person(rid)
            self.watch.discard(rid)
            self._emit("reject", t=t_s, request=rid, reason=reason)
        for vid, plan in result.plans.items():
            if not plan.pickups:
                continue  # nothing new for this taxi: SUMO keeps its plan
            stops = [s.request_id for s in plan.stops]
            if any(p not in open_res for p in stops):
                self._emit(
                    "dispatch_skipped", t=t_s, vehicle=vid, reason="a stop has no open reservation"
                )
                continue
            next_person = kernel.next_customer_stop(vid)
            if not dispatch_is_safe(kernel.taxi_state(vid), next_person, open_res):
                state = self.records[next_person].state if next_person in self.records else "?"
                self._emit(
                    "dispatch_skipped",
                    t=t_s,
                    vehicle=vid,
                    reason="a stop is in progress",
                    person=next_person,
                    person_state=state,
                )
                continue
            error = kernel.dispatch(vid, [open_res[p].id for p in stops])
            if error is not None:
                self._emit("dispatch_refused", t=t_s, vehicle=vid, error=error)
                continue
            for rid in plan.pickups:
                r = self.records[rid]
                r.state, r.vehicle = "committed", vid
                if rid in result.latest_pickup_s:  # a late vehicle is on its way
                    r.latest_pickup_s = result.latest_pickup_s[rid]
            self._emit("dispatch", t=t_s, vehicle=vid, stops=stops, rebalanced=plan.rebalanced)

    def _time_out(self, kernel: SumoKernel, t_s: float) -> None:
        """SUMO's dispatchers: requests waiting too long are rejected, as ours would be."""
        limit = self.config.dispatch.reject_after_s
        for r in self.records.values():
            if r.state == "waiting" and t_s > r.t_request_s + limit:
                r.state, r.reason = "rejected", TIMED_OUT
                kernel.remove_person(r.id)
                self.watch.discard(r.id)
                self._emit("reject", t=t_s, request=r.id, reason=TIMED_OUT)

    def _n_waiting(self) -> int:
        return sum(r.state == "waiting" for r in self.records.values())

    def _person_event(self, kind: str, person: str, taxi: str, t_s: float, odo: float) -> None:
        r = self.records.get(person)
        if r is None:
            return
        if kind == "pickup":
            r.state, r.vehicle, r.t_pickup_s = "onboard", taxi, t_s
        else:
            r.state, r.t_dropoff_s = "served", t_s
        log = self.log.setdefault(taxi, [Reading(self.config.sim.begin_s, 0.0, 0)])
        aboard = log[-1].passengers + (1 if kind == "pickup" else -1)
        if math.isfinite(odo):
            log.append(Reading(t_s, odo, max(aboard, 0)))
        self._emit(kind, t=t_s, request=person, vehicle=taxi, odometer_m=odo)

    def _emit(self, kind: str, **fields: Any) -> None:
        self.events.write(json.dumps({"event": kind, **fields}) + "\n")

    # ------------------------------------------------------------ outputs
    def _outcomes(self, link_ids: list[str]) -> list[Outcome]:
        out = []
        for r in sorted(self.records.values(), key=lambda r: (r.t_request_s, r.id)):
            if r.state == "served":
                status, reason = "served", ""
            elif r.state == "rejected":
                status, reason = "rejected", r.reason
            else:
                status = "unfinished"
                reason = ON_BOARD_AT_END if r.state == "onboard" else NOT_PICKED_UP
            out.append(
                Outcome(
                    r.id,
                    r.t_request_s,
                    link_ids[r.origin],
                    link_ids[r.destination],
                    status,
                    r.vehicle,
                    r.t_pickup_s,
                    r.t_dropoff_s,
                    r.direct_s,
                    reason,
                )
            )
        return out

    def _write(
        self,
        outcomes: list[Outcome],
        epochs_rows: list[list[Any]],
        summary: dict[str, Any],
        occupancy: list[float],
    ) -> None:
        from cosim import plots

        write_csv_atomic(self.out / "requests.csv", REQUEST_COLUMNS, [o.row() for o in outcomes])
        write_csv_atomic(self.out / "epochs.csv", EPOCH_COLUMNS, epochs_rows)
        write_json_atomic(self.out / "summary.json", summary)
        write_text_atomic(self.out / "config.toml", dumps(self.config))
        figures = ensure_output_dir(self.out / "figures")
        begin, epoch = self.config.sim.begin_s, self.config.dispatch.epoch_s
        times = [begin + (k + 1) * epoch for k in range(len(occupancy))]
        drawings = plots.run_figures(
            outcomes,
            self.log,
            times,
            occupancy,
            max_wait_s=self.config.dispatch.max_wait_s,
            max_delay_s=self.config.dispatch.max_delay_s,
        )
        for name, (fig, _) in drawings.items():
            with atomic_path(figures / name) as tmp:
                fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")


def dispatch_is_safe(
    taxi_state: int, next_stop_person: str | None, open_res: dict[str, Any]
) -> bool:
    """Whether re-dispatching a taxi now is safe (DESIGN.md 4b).

    Re-dispatching while a pickup or dropoff stop is in progress can crash
    SUMO meso. A busy taxi (state 1-3) whose next customer stop belongs to a
    person with no open reservation any more is at such a stop. An idle taxi
    (state 0) still lists the dropoff it idles at, which is harmless.
    """
    return taxi_state == 0 or next_stop_person is None or next_stop_person in open_res
