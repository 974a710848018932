"""The co-simulation's epoch loop: SUMO meso with taxis and background traffic,
dispatched every epoch. It runs in the supervised child (`cosim.supervisor`).

Before the first epoch SUMO runs the background traffic alone for
`traffic.warmup_s`; then the fleet enters, sampled from trip origins, and
every `dispatch.epoch_s` the loop runs these phases, in this order (each
announced by a `phase` event, so a crash names the last one):

1. **persons**: the requests of the coming epoch become SUMO persons that ask
   for a taxi at their request time;
2. **advance**: SUMO runs to the epoch's end; pickups, dropoffs, taxi
   teleports and taxis leaving the simulation are recorded as SUMO reports
   them, with the taxi's odometer;
3. **read**: the link times (`cosim.traffic.traversals`), the fleet (link,
   position, passengers) and the new reservations (their requests join the
   pool); background vehicles stuck on one link for `traffic.jam_clear_s`
   leave SUMO (with jam teleports off, nothing else ends a gridlock);
4. **repair**: committed requests of a taxi that left SUMO get a new person
   and go back to the pool; a customer who left with the taxi is rejected;
   a taxi that passed a stop it still owes is sent through its stops again;
5. **oracle** (done within the read): `travel_times = "dynamic"` plans on the
   live link times, turn delays included; `"static"` (the paper's
   assumption) on the smoothed speeds at the end of the warm-up, never
   updated; `"predictive"` and `"oracle"` on the times 240 s ahead
   (`cosim.forecast`);
6. **snapshot**: vehicles with their passengers and committed requests, and
   the pool;
7. **policy**: plans, rejections and the epoch record (while SUMO starts, the
   dispatcher runs once on a small synthetic snapshot, so that compiling its
   kernels does not eat into the first epoch's wall-clock trip budget);
8. **apply**: each plan with new pickups goes to SUMO (`dispatchTaxi`) unless a
   guard finds it unsafe, and the taxi is set on the planner's route through
   its stops (`dispatch.follow_plan`); a refusal is a fault and its requests
   stay in the pool; a rejected request's person leaves SUMO;
9. **emit**: the epoch's record.

Requests arrive for `sim.duration_s`; then the epochs go on without new ones
(the drain) until none is open, for at most `sim.drain_s`.

Every change of a request's state is an event (`cosim.events`), written to
events.jsonl and applied to the loop's ledger (`cosim.ledger`) in one step:
the outputs are computed from the same events. Once SUMO has a reservation
in a taxi's plan it cannot take it back (1.28), so a dispatched request is
committed to its taxi. With a `sumo:...` policy SUMO's own dispatcher runs
instead of phases 4-8, on the same scenario, and requests still waiting
`dispatch.reject_after_s` after their request time are rejected, as ours
would be.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import math
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from cosim._io import ensure_output_dir
from cosim.config import Config
from cosim.demand.build import build_demand
from cosim.dispatch.model import Onboard, Request, Snapshot, Stop, Vehicle
from cosim.dispatch.policies import warm_up
from cosim.dispatch.registry import PolicySpec, policy_spec
from cosim.events import (
    Dispatched,
    DroppedOff,
    Ended,
    EpochDone,
    Event,
    EventLog,
    Fault,
    Fleet,
    JamCleared,
    Joined,
    Known,
    Odometers,
    Phase,
    PickedUp,
    Rejected,
    Released,
    Skipped,
    Started,
)
from cosim.forecast import (
    LOOKAHEAD_S,
    PROFILE_MODES,
    forecast_profile,
    load_profile,
    profile_path,
)
from cosim.ledger import Ledger, Record, State
from cosim.paths import TravelTimeOracle
from cosim.traffic.background import routed_background, user_background
from cosim.traffic.speeds import SpeedSampler
from cosim.traffic.sumo import SumoKernel, Taxi, fleet_run_options, routing_options
from cosim.traffic.traversals import (
    TRAVERSALS_FILE,
    TraversalRecorder,
    Traversals,
    append_traversals,
    movement_delays_s,
    queue_aware_link_times,
)

PHASES = ("persons", "advance", "read", "repair", "oracle", "snapshot", "policy", "apply",
          "emit")  # fmt: skip
LINK_TIME_WINDOW_S = 60.0  # exits this recent set the live link times (docs/method.md)
TURN_WAIT_S = 60.0  # background vehicles on a link this long are asked which turn they wait for
TIMED_OUT = "waited dispatch.reject_after_s without a pickup"
SAME_LINK = "origin and destination are the same link"
LOST_ON_BOARD = "its taxi left the simulation with the customer on board"
TAXI_LEFT = "its taxi left the simulation before the pickup"
IN_SEGMENT = "a stop lies in the taxi's meso segment or behind it"
IN_PROGRESS = "a stop is in progress"
NO_RESERVATION = "a stop has no open reservation"


class EpochLoop:
    """One co-simulation (see the module docstring). `stop()` true ends it early,
    at the next simulation step, as "interrupted"."""

    def __init__(
        self,
        config: Config,
        out_dir: str | Path,
        *,
        progress: bool = True,
        sumo_options: Sequence[str] = (),
        stop: Callable[[], bool] = lambda: False,
    ) -> None:
        self.config = config
        self.out = ensure_output_dir(out_dir)
        self.progress = progress
        self.sumo_options = list(sumo_options)  # appended to ours (e.g. more additional files)
        self.stop = stop
        self.ledger = Ledger()
        self.watch: set[str] = set()  # SUMO persons not yet picked up
        self.riding: dict[str, str] = {}  # SUMO person -> taxi
        self.request_of: dict[str, str] = {}  # SUMO person -> request id
        self.orphans: set[str] = set()  # persons whose reservation a vanished taxi held
        self._reported: set[tuple[str, str, str]] = set()  # repair faults already counted
        self.inject: Callable[[SumoKernel, int, float], None] | None = None  # tests' faults
        self._log: EventLog | None = None
        self.slowness: dict[str, float] = {}  # taxi -> Vehicle.slowness, from its speed factor

    # ------------------------------------------------------------------ events
    def emit(self, event: Event) -> None:
        """Write the event, then apply it to the ledger: the two never disagree."""
        assert self._log is not None
        self._log.write(event)
        self.ledger.apply(event)

    def _phase(self, t_s: float, epoch: int, name: str) -> None:
        self.emit(Phase(t_s, epoch, name))

    # ------------------------------------------------------------------ run
    def run(self) -> str:
        """Run to the end (or until `stop()`); returns "complete" or "interrupted"."""
        with EventLog(self.out / "events.jsonl") as log:
            self._log = log
            return self._run()

    def _run(self) -> str:
        cfg = self.config
        started = time.perf_counter()
        sim, disp = cfg.sim, cfg.dispatch
        spec = policy_spec(disp.policy)
        begin, end = sim.begin_s, sim.begin_s + sim.duration_s
        check = None
        if spec.kl_term:  # partition settings the network cannot carry fail before any work
            from cosim.partition.pipeline import check_partition_input

            def check(graph: Any, path: Path) -> None:
                check_partition_input(cfg, graph, path)

        demand = build_demand(cfg, window_s=(begin, end), check_network=check)
        graph = demand.graph
        self.emit(Started(
            begin, begin, end, disp.epoch_s, cfg.fleet.size, cfg.fleet.capacity, disp.policy,
            disp.travel_times, str(Path(demand.net_path).resolve()), sim.seed, sim.drain_s,
        ))  # fmt: skip
        req = demand.requests
        order = sorted(
            (float(t), rid, int(o), int(d))
            for rid, t, o, d in zip(req.ids, req.t_s, req.origin, req.destination, strict=True)
            if begin <= t < end
        )
        ids = graph.link_ids
        for t_req, rid, o, d in order:
            self.emit(Known(begin, rid, t_req, ids[o], ids[d]))
            self.request_of[rid] = rid
            if o == d:  # no ride to give: never sent to SUMO
                self.emit(Rejected(begin, rid, SAME_LINK))
        self.link_index = {lid: i for i, lid in enumerate(ids)}
        self._length_m: list[float] = graph.length_m.tolist()
        (self.out / TRAVERSALS_FILE).unlink(missing_ok=True)  # an earlier run's, appended to
        if cfg.traffic.route_files:  # the user's own scenario is the background
            routes = user_background(cfg.traffic.route_files, demand.net_path,
                                     window_s=(begin - cfg.traffic.warmup_s, end + sim.drain_s),
                                     progress=self.progress)  # fmt: skip
        else:
            routes = [routed_background(demand.trips, graph, demand.net_path,
                                        progress=self.progress)[0]]  # fmt: skip
        # Both plan on link times as SUMO meso realizes them (segments of whole steps).
        self.truth = TravelTimeOracle(graph, meso=True)
        self.plan_oracle = (
            self.truth if disp.travel_times == "dynamic" else TravelTimeOracle(graph, meso=True)
        )
        self.profile = None  # what oracle and predictive plan on (cosim.forecast)
        if disp.travel_times in PROFILE_MODES and not spec.builtin:
            self.profile = load_profile(profile_path(cfg), graph)
        policy = None if spec.builtin else self._policy(demand, spec)
        weights, algorithm = cfg.sumo_routing()
        options = fleet_run_options(
            ensure_output_dir(self.out / "sumo"), dispatcher=spec.sumo_algorithm,
            period_s=disp.epoch_s, capacity=cfg.fleet.capacity, speed_dev=cfg.fleet.speed_dev,
            extra=["--time-to-teleport", repr(cfg.traffic.teleport_after_s or -1.0),
                   *routing_options(weights=weights, algorithm=algorithm), *self.sumo_options],
        )  # fmt: skip
        kernel = SumoKernel(
            demand.net_path, ids, route_files=routes, begin_s=begin - cfg.traffic.warmup_s,
            end_s=end + sim.drain_s + 1, scale=cfg.traffic.background_scale, seed=sim.seed,
            extra_options=options,
        )  # fmt: skip
        sampler = SpeedSampler(graph.speed_limit_mps, smoothing=cfg.traffic.speed_smoothing)
        taxi_ids = fleet_ids(cfg.fleet.size)
        self.taxi_ids = taxi_ids
        # SUMO's own dispatchers route the taxis without telling us: none of their
        # traversals is known to be free of stops.
        self.recorder = TraversalRecorder(self.link_index, {t: i for i, t in enumerate(taxi_ids)},
                                          fleet_stops_known=not spec.builtin)  # fmt: skip
        kernel.recorder = self.recorder
        if policy is not None:
            # numba loads the dispatcher's compiled kernels from its cache while SUMO loads
            # (on the other core), before an epoch counts the trip budget (`warm_up`).
            kernel.meanwhile = functools.partial(self._warm_up, begin)
        self._recent = Traversals.empty()  # exits within the link-time window
        self.window_s = max(LINK_TIME_WINDOW_S, 2 * disp.epoch_s)
        # Epochs run to the end of the request window, then on through the drain while
        # any accepted request is still open.
        last_end = end + sim.drain_s
        status = "complete"
        with (
            _set_up_frozen(),
            kernel,
            tqdm(total=sim.duration_s, unit="sim s", desc=f"run {disp.policy}",
                 disable=not self.progress) as bar,
        ):  # fmt: skip
            t = begin - cfg.traffic.warmup_s
            while t < begin and not self.stop():  # warm-up: background traffic alone
                t = min(t + cfg.traffic.speed_sample_s, begin)
                kernel.step_to(t)
                self._read_links(kernel, sampler, t)
            if disp.travel_times == "static":  # the warm-up's speeds, held fixed
                self.plan_oracle.set_speeds(sampler.speeds_mps)
            rng = np.random.default_rng(sim.seed)
            starts = rng.choice(demand.trips.origin, size=len(taxi_ids))
            for taxi, link in zip(taxi_ids, starts, strict=True):
                kernel.add_taxi(taxi, ids[int(link)])
            self.emit(Fleet(begin, len(taxi_ids)))
            pending = self.ledger.in_state(State.FUTURE)
            next_person = 0
            k, t_end = 0, begin
            while True:
                k += 1
                if self.stop():
                    status = "interrupted"
                    break
                # The request window's last epoch ends at its end; the drain's follow.
                t_end = min(t_end + disp.epoch_s, end if t_end < end else last_end)
                self._phase(t_end, k, "persons")
                while next_person < len(pending) and pending[next_person].t_request_s < t_end:
                    r = pending[next_person]
                    kernel.add_person(r.person, r.origin, r.destination, r.t_request_s)
                    self.watch.add(r.person)
                    next_person += 1
                self._phase(t_end, k, "advance")
                for ev in kernel.advance(t_end, self.watch, self.riding, stop=self.stop):
                    self._step_event(ev.kind, ev.person, ev.taxi, ev.t_s, ev.odometer_m)
                if self.inject is not None:  # a test's fault; SUMO shows it from the next step
                    self.inject(kernel, k, t_end)
                if self.stop():
                    status = "interrupted"
                    break
                if t_end > end and bar.total < last_end - begin:  # the drain shows as it goes
                    bar.total = last_end - begin
                    bar.set_description(f"drain {disp.policy}")
                bar.update(t_end - begin - bar.n)
                if t_end >= last_end or (t_end >= end and not self._open_requests()):
                    break
                self._phase(t_end, k, "read")
                self._read_links(kernel, sampler, t_end)
                self._clear_jams(kernel, t_end)
                taxis = kernel.taxis(taxi_ids)
                for tx in taxis:  # SUMO draws each taxi's speed factor when it enters
                    if tx.id not in self.slowness:
                        self.slowness[tx.id] = max(1.0, 1.0 / kernel.speed_factor(tx.id))
                for taxi in kernel.vanished():
                    self._step_event("taxi_gone", "", taxi, t_end, math.nan)
                if k == 1 and len(kernel.fleet) < len(taxi_ids):  # DESIGN.md 4b's fleet check
                    gone = f"{len(taxi_ids) - len(kernel.fleet)} of {len(taxi_ids)} taxis gone"
                    self.emit(Fault(t_end, "fleet_lost", detail=gone))
                # SUMO's own dispatchers: no reservations are read (see SumoKernel.advance).
                if policy is not None:
                    kernel.new_reservations()
                n_new = self._join_pool(kernel.reservation_of, t_end, all_due=policy is None)
                occupancy, idle = self._occupancy(taxis), self._idle_share(taxis)
                if policy is None:
                    self._time_out(kernel, t_end)
                    self.emit(EpochDone(t_end, n_new, len(self.ledger.in_state(State.WAITING)),
                                        occupancy=occupancy, idle_share=idle))  # fmt: skip
                    continue
                self._phase(t_end, k, "repair")
                self._repair(kernel, taxis, t_end)
                self._phase(t_end, k, "snapshot")  # the oracle phase is done within the read
                snapshot = self._snapshot(taxis, t_end)
                self._phase(t_end, k, "policy")
                result = policy(snapshot)
                rec = result.record
                self._phase(t_end, k, "apply")
                skipped = self._apply(kernel, taxis, result, t_end)
                self._phase(t_end, k, "emit")
                self.emit(EpochDone(
                    t_end, n_new, rec.n_pool, rec.n_rv_edges, rec.n_trips, round(rec.ilp_s, 4),
                    round(rec.total_s, 4), round(rec.objective, 2), rec.n_assigned,
                    rec.n_rebalanced, rec.n_rejected, rec.n_reroute_failed, skipped,
                    rec.ilp_status, occupancy, idle,
                ))  # fmt: skip
                if rec.ilp_status != "optimal":
                    self.emit(Fault(t_end, "ilp_fallback", detail=rec.ilp_status))
            append_traversals(self.out / TRAVERSALS_FILE, self.recorder.take(),
                              graph.link_ids, taxi_ids)  # fmt: skip
            append_traversals(self.out / TRAVERSALS_FILE, self.recorder.open_fleet(),
                              graph.link_ids, taxi_ids)  # fmt: skip
            final = kernel.taxis(taxi_ids)
            odometers = {tx.id: (tx.odometer_m, len(tx.persons)) for tx in final}
            t_now = kernel_time(kernel, end)
            self.emit(Odometers(t_now, odometers))
            # Said before SUMO closes: what the run simulated is all in the events by now.
            self.emit(Ended(t_now, status, time.perf_counter() - started,
                            kernel.stats.teleports, kernel.stats.sumo_wall_s))  # fmt: skip
            self._phase(t_now, k, "close")
            # Customers still waiting leave SUMO before it closes: its clean-up crashed on
            # some of them otherwise (docs/sumo-notes.md). Their fate is already written.
            for r in self.ledger.in_state(State.WAITING, State.COMMITTED, State.FUTURE):
                if r.person not in self.orphans:
                    kernel.remove_person(r.person)
        return status

    # ------------------------------------------------------------ phases
    def _clear_jams(self, kernel: SumoKernel, t_s: float) -> None:
        """Background vehicles stuck on one link for traffic.jam_clear_s leave SUMO: with
        jam teleports off (they drop taxis) nothing else ends a gridlock."""
        limit = self.config.traffic.jam_clear_s
        if limit <= 0:
            return
        stuck = self.recorder.stuck(t_s, limit)
        if not stuck:
            return
        ids = self.truth.graph.link_ids
        links = sorted({ids[self.recorder.current[v][0]] for v in stuck})
        for v in stuck:
            kernel.remove_vehicle(v)
        self.recorder.forget(stuck)
        self.emit(JamCleared(t_s, len(stuck), links))

    def _read_links(self, kernel: SumoKernel, sampler: SpeedSampler, t_s: float) -> None:
        """SUMO's link speeds and the traversals since the last reading (written to
        traversals.csv.gz); the live link times follow from both (`cosim.traffic.traversals`)."""
        sampler.update(t_s, *kernel.link_states())
        chunk = self.recorder.take()
        append_traversals(self.out / TRAVERSALS_FILE, chunk, self.truth.graph.link_ids,
                          self.taxi_ids)  # fmt: skip
        old = self._recent
        self._recent = Traversals.concat([old.where(old.t_out_s > t_s - self.window_s), chunk])
        graph = self.truth.graph
        reading_s = graph.link_time_s(sampler.last_reading_mps, meso=True)
        live_s = queue_aware_link_times(t_s, reading_s, self._recent, self.recorder.on_links(),
                                        window_s=self.window_s)  # fmt: skip
        # Who waits long for which turn: only those vehicles' routes are asked for.
        lingering = self.recorder.lingering(t_s, TURN_WAIT_S)
        nexts = kernel.next_edges([v for v, _, _ in lingering])
        keep = [(link, self.link_index[n], t_in)
                for (_, link, t_in), n in zip(lingering, nexts, strict=True)
                if n in self.link_index]  # fmt: skip
        waiting = (np.array([w[0] for w in keep], np.int64),
                   np.array([w[1] for w in keep], np.int64),
                   np.array([w[2] for w in keep], np.float64))  # fmt: skip
        turn_s = movement_delays_s(t_s, live_s, graph.tails, graph.indices, self._recent,
                                   waiting, window_s=self.window_s)  # fmt: skip
        self.truth.set_link_times(live_s, turn_delay_s=turn_s)
        mode = self.config.dispatch.travel_times
        if self.profile is None:
            return
        # Legs and routes take each link when it is reached; the rest, LOOKAHEAD_S ahead.
        ahead = (self.profile if mode == "oracle"
                 else forecast_profile(live_s, self.profile, t_s))  # fmt: skip
        self.plan_oracle.set_time_dependent(ahead.times_s, t0_s=ahead.t0_s, bin_s=ahead.bin_s)
        self.plan_oracle.set_link_times(ahead.at(t_s + LOOKAHEAD_S))

    def _warm_up(self, t_s: float) -> None:
        """Compile (or load from numba's cache) the kernels the epochs run: the
        dispatcher's (`warm_up`) and the planned routes' (`TravelTimeOracle.timed_path`)."""
        warm_up(self.plan_oracle, self.config.dispatch, t_s=t_s)
        self.plan_oracle.timed_path(0, self.plan_oracle.n_links - 1, depart_s=t_s)

    def _policy(self, demand: Any, spec: PolicySpec) -> Any:
        from cosim.demand.od import training_q
        from cosim.dispatch.policies import make_policy
        from cosim.partition.pipeline import link_regions

        cfg = self.config
        if not spec.kl_term:
            return make_policy(spec.name, self.plan_oracle, cfg.dispatch)
        regions = link_regions(cfg, demand.net_path, demand.graph, progress=self.progress)
        n_regions = int(regions.max()) + 1
        q = training_q(demand.graph, demand.clusters, cfg.demand, regions, n_regions=n_regions)
        return make_policy(spec.name, self.plan_oracle, cfg.dispatch, link_region=regions,
                           q=q.at)  # fmt: skip

    def _step_event(self, kind: str, person: str, taxi: str, t_s: float, odo: float) -> None:
        rid = self.request_of.get(person, "")
        if kind == "pickup" and rid:
            self.emit(PickedUp(t_s, rid, taxi, odo))
        elif kind == "dropoff" and rid:
            self.emit(DroppedOff(t_s, rid, taxi, odo))
        elif kind == "teleport":
            self.emit(Fault(t_s, "teleport", vehicle=taxi))
        elif kind == "taxi_gone":
            self.emit(Fault(t_s, "vehicle_lost", vehicle=taxi))
            for person in [p for p, tx in self.riding.items() if tx == taxi]:
                del self.riding[person]
            # SUMO removed the customers on board with it (they never arrive).
            for r in self.ledger.in_state(State.ONBOARD):
                if r.vehicle == taxi:
                    self.emit(Fault(t_s, "customer_lost", vehicle=taxi, request=r.id))
                    self.emit(Rejected(t_s, r.id, LOST_ON_BOARD))

    def _join_pool(self, reservation_of: dict[str, str], t_s: float, *, all_due: bool) -> int:
        """Requests SUMO now lists (or, with `all_due`, all those due by now) join the
        pool; their direct times are taken now."""
        new = [
            r
            for r in self.ledger.records.values()
            if (r.state is State.FUTURE and (r.person in reservation_of
                                             or (all_due and r.t_request_s <= t_s)))
            # picked up within the epoch of its request (SUMO's own dispatchers can be quick)
            or (r.state in (State.ONBOARD, State.SERVED) and math.isnan(r.direct_s))
        ]  # fmt: skip
        if not new:
            return 0
        origins = [self.link_index[r.origin] for r in new]
        destinations = [self.link_index[r.destination] for r in new]
        # One reverse search per request, from its destination, stopped at its origin: a
        # full search from each origin took 2.7 of a default run's 58 s (py-spy), for one
        # entry each.
        truth = self.truth.paired(origins, destinations)
        plan = (truth if self.plan_oracle is self.truth
                else self.plan_oracle.paired(origins, destinations))  # fmt: skip
        truth_link = self.truth.link_time_s
        plan_link = self.plan_oracle.link_time_s
        joined = sum(r.state is State.FUTURE for r in new)
        for i, r in enumerate(new):
            o = origins[i]
            # The customer waits at the start of the origin link; the graph measures from
            # its end. The ride covers the origin link too, so the direct time does; the
            # planner, picking up at the link's end, gets the link's time to do so.
            self.emit(Joined(
                t_s, r.id, float(truth_link[o] + truth[i]), float(plan[i]),
                r.t_request_s + self.config.dispatch.max_wait_s + float(plan_link[o]),
            ))  # fmt: skip
        return joined

    def _occupancy(self, taxis: list[Taxi]) -> float:
        """Planned customers per operating vehicle (one with anyone on board or due)."""
        committed = self.ledger.committed_to()
        operating = [tx for tx in taxis if tx.persons or tx.id in committed]
        planned = sum(len(tx.persons) + len(committed.get(tx.id, ())) for tx in operating)
        return planned / len(operating) if operating else 0.0

    def _idle_share(self, taxis: list[Taxi]) -> float:
        """The share of the taxis in SUMO with nobody on board or due (the idle fleet)."""
        committed = self.ledger.committed_to()
        idle = sum(1 for tx in taxis if not tx.persons and tx.id not in committed)
        return idle / len(taxis) if taxis else 0.0

    def _repair(self, kernel: SumoKernel, taxis: list[Taxi], t_s: float) -> None:
        """Put right what SUMO did to the fleet since the last epoch (DESIGN.md 6)."""
        for r in self.ledger.in_state(State.COMMITTED):
            if r.vehicle not in kernel.fleet:
                # SUMO keeps the reservation, assigned to the vanished taxi. Another taxi
                # may be sent for it, but the person must never be removed: SUMO 1.28
                # crashes on that (docs/sumo-notes.md). If it is rejected, it stays.
                self.orphans.add(r.person)
                self.emit(Released(t_s, r.id, TAXI_LEFT))
        committed = self.ledger.committed_to()
        for tx in taxis:
            owed = committed.get(tx.id, [])
            if not owed and not tx.persons:
                continue
            pending = [s for s in kernel.stops(tx.id) if s.act and self._owed(s)]
            have_pickup = {s.person for s in pending if s.act == "pickup"}
            have_dropoff = {s.person for s in pending if s.act == "dropOff"}
            missing = []
            for r in owed:  # committed but SUMO lost the pickup: the whole ride at the end
                if r.person not in have_pickup:
                    missing += [r.person, r.person]
            lost_pickup = set(missing)
            for p in tx.persons:
                if p in self.request_of and p not in have_dropoff:
                    missing.append(p)
            # A dropoff kept without its pickup would name the customer three times.
            pending = [s for s in pending if s.person not in lost_pickup]
            sequence = [s.reservation for s in pending]
            behind = bool(pending) and kernel.stop_is_behind(tx.id, pending[0])
            if not missing and not behind:
                continue
            why = "stop_missed" if behind else "stop_dropped"
            person = pending[0].person if behind else missing[0]
            if (why, tx.id, person) not in self._reported:  # once, however long it lasts
                self._reported.add((why, tx.id, person))
                self.emit(Fault(t_s, why, vehicle=tx.id, request=self.request_of.get(person, "")))
            missing = [p for p in missing if p in kernel.reservation_of]
            res = sequence + [kernel.reservation_of[p] for p in missing]
            reason = self._unsafe(kernel, tx, [(s.edge, s.pos_m) for s in pending])
            next_person, at_stop = kernel.next_stop(tx.id)
            if not dispatch_is_safe(kernel.taxi_state(tx.id), next_person, self._open_persons(),
                                    at_stop=at_stop):  # fmt: skip
                reason = IN_PROGRESS
            if reason is not None or not res:
                continue  # tried again next epoch
            error = self._dispatch(kernel, tx.id, res, t_s)
            if error is not None:
                if ("dispatch_refused", tx.id, error) not in self._reported:
                    self._reported.add(("dispatch_refused", tx.id, error))
                    self.emit(Fault(t_s, "dispatch_refused", vehicle=tx.id, detail=error))
                continue
            persons = [s.person for s in pending] + missing
            self.emit(Dispatched(t_s, tx.id, [self.request_of.get(p, p) for p in persons], [],
                                 [math.nan] * len(persons), repair=why))  # fmt: skip

    def _owed(self, stop: Any) -> bool:
        """Whether a customer stop in SUMO's list is still to be made."""
        rid = self.request_of.get(stop.person)
        if rid is None or rid not in self.ledger:
            return False
        state = self.ledger[rid].state
        if stop.act == "pickup":
            return state is State.COMMITTED and self.ledger[rid].person == stop.person
        return state in (State.COMMITTED, State.ONBOARD)

    def _open_requests(self) -> bool:
        """Whether any request is still undecided (not served and not rejected)."""
        return bool(self.ledger.in_state(State.FUTURE, State.WAITING, State.COMMITTED,
                                         State.ONBOARD))  # fmt: skip

    def _open_persons(self) -> set[str]:
        """SUMO persons with a ride still open (waiting, committed or on board)."""
        return {r.person for r in self.ledger.in_state(State.WAITING, State.COMMITTED,
                                                       State.ONBOARD)}  # fmt: skip

    def _request(self, r: Record) -> Request:
        return Request(
            r.id,
            r.t_request_s,
            self.link_index[r.origin],
            self.link_index[r.destination],
            r.plan_direct_s,
            r.latest_pickup_s,
            r.plan_direct_s + self.config.dispatch.max_delay_s,
        )

    def _snapshot(self, taxis: list[Taxi], t_s: float) -> Snapshot:
        # Lists, not arrays: read one taxi at a time.
        length_m, link_time = self._length_m, self.plan_oracle.link_time_s.tolist()
        committed = self.ledger.committed_to()
        capacity, slowness, index = self.config.fleet.capacity, self.slowness, self.link_index
        vehicles = []
        for tx in taxis:
            link = index.get(tx.edge)
            if link is None:
                continue  # off the link graph this step (it will be back next epoch)
            frac = min(max(tx.pos_m / max(length_m[link], 1e-9), 0.0), 1.0)
            onboard = []
            for p in tx.persons:
                rid = self.request_of.get(p)
                if rid is not None and self.ledger[rid].state is State.ONBOARD:
                    r = self.ledger[rid]
                    onboard.append(Onboard(self._request(r), r.t_pickup_s))
            slow = slowness.get(tx.id, 1.0)
            vehicles.append(
                Vehicle(
                    tx.id,
                    link,
                    (1.0 - frac) * link_time[link] * slow,
                    capacity,
                    tuple(onboard),
                    tuple(self._request(r) for r in committed.get(tx.id, [])),
                    slow,
                )
            )
        pool = tuple(self._request(r) for r in self.ledger.in_state(State.WAITING))
        return Snapshot(t_s, tuple(vehicles), pool)

    def _unsafe(self, kernel: SumoKernel, taxi: Taxi, stops: list[tuple[str, float]]) -> str | None:
        """Why sending a moving taxi through `stops` (edge, position) now could lose a
        stop, or None. In meso a stop is made when the taxi enters the segment that
        holds it; one in its current segment, or behind it on its edge, is passed by,
        and the taxi then leaves the simulation at the end of its route. (An idle
        taxi is parked: SUMO routes it round a loop to such a stop.)"""
        if kernel.taxi_state(taxi.id) == 0:
            return None
        for edge, pos_m in stops:
            if edge != taxi.edge:
                return None  # only the stops before the taxi leaves its edge matter
            if pos_m < taxi.pos_m + kernel.segment_m(edge) + 1.0:
                return IN_SEGMENT
        return None

    def _apply(self, kernel: SumoKernel, taxis: list[Taxi], result: Any, t_s: float) -> int:
        """Send the plans to SUMO; returns how many were held back by a guard."""
        by_id = {tx.id: tx for tx in taxis}
        for rid, reason in result.rejected.items():
            self._remove(kernel, self.ledger[rid].person)
            self.emit(Rejected(t_s, rid, reason))
        skipped = 0
        open_now = self._open_persons()
        for vid, plan in result.plans.items():
            if not plan.pickups:
                continue  # nothing new for this taxi: SUMO keeps its plan
            persons = [self.ledger[s.request_id].person for s in plan.stops]
            reason = None
            if any(p not in kernel.reservation_of for p in persons):
                reason = NO_RESERVATION
            elif vid not in by_id or vid not in kernel.fleet:
                reason = "the taxi is gone"
            else:
                next_person, at_stop = kernel.next_stop(vid)
                if not dispatch_is_safe(kernel.taxi_state(vid), next_person, open_now,
                                        at_stop=at_stop):  # fmt: skip
                    reason = IN_PROGRESS
                else:
                    reason = self._unsafe(kernel, by_id[vid], [
                        (self.ledger[s.request_id].origin, 0.0) if s.kind == "pickup"
                        else (self.ledger[s.request_id].destination, math.inf)
                        for s in plan.stops
                    ])  # fmt: skip
            if reason is not None:
                self.emit(Skipped(t_s, vid, reason))
                skipped += 1
                continue
            reservations = [kernel.reservation_of[p] for p in persons]
            error = self._dispatch(kernel, vid, reservations, t_s)
            if error is not None:
                self.emit(Fault(t_s, "dispatch_refused", vehicle=vid, detail=error))
                continue
            # The plan's times are at the ends of the stops' links; SUMO picks up at the
            # start of the origin link, which it reaches that link's time earlier.
            link_s = self.plan_oracle.link_time_s * self.slowness.get(vid, 1.0)  # as planned
            planned = [float(s.t_s - (link_s[s.link] if s.kind == "pickup" else 0.0))
                       for s in plan.stops]  # fmt: skip
            ids = self.plan_oracle.graph.link_ids
            route = [
                ids[link]
                for link in self._planned_route(
                    self.link_index[by_id[vid].edge], plan.stops, depart_s=t_s
                )
            ]
            follows = self.config.dispatch.follow_plan and self._drive(
                kernel, vid, route, reservations, t_s)  # fmt: skip
            if follows is None:
                continue  # SUMO took neither our route nor its own again: its requests wait
            self.emit(Dispatched(
                t_s, vid, [s.request_id for s in plan.stops], list(plan.pickups), planned,
                plan.rebalanced,
                {rid: float(v) for rid, v in result.latest_pickup_s.items()
                 if rid in plan.pickups},
                route=route, follows_route=follows,
                pickup_link_s={s.request_id: float(link_s[s.link]) for s in plan.stops
                               if s.kind == "pickup"},
            ))  # fmt: skip
        return skipped

    def _dispatch(self, kernel: SumoKernel, vid: str, reservations: list[str],
                  t_s: float) -> str | None:  # fmt: skip
        """`kernel.dispatch`, then the taxi's stops on one meso segment joined (or SUMO
        would not set down a customer there); None, or why SUMO refused the dispatch
        (if it refused the dispatch that restores its own stops after a failed join,
        the taxi holds only part of them: the repair phase sends it again)."""
        error = kernel.dispatch(vid, reservations)
        if error is not None:
            return error
        why, error = kernel.join_stops(vid)
        if why is not None:
            self.emit(Fault(t_s, "stops_unjoined", vehicle=vid, detail=why))
        return error

    def _drive(self, kernel: SumoKernel, vid: str, route: list[str], reservations: list[str],
               t_s: float) -> bool | None:  # fmt: skip
        """Make the dispatched taxi drive the planner's route; whether it does. Should SUMO
        not keep its stops on it, the taxi is dispatched again on SUMO's own route; None
        if SUMO refused that too (the repair phase then sees the stops it lacks)."""
        if not route or kernel.route_ahead(vid) == route:
            return bool(route)
        why = kernel.drive(vid, route)
        if why is None:
            return True
        self.emit(Fault(t_s, "route_refused", vehicle=vid, detail=why))
        error = self._dispatch(kernel, vid, reservations, t_s)  # SUMO's route and stops again
        if error is not None:
            self.emit(Fault(t_s, "dispatch_refused", vehicle=vid, detail=error))
            return None
        return False

    def _planned_route(self, start: int, stops: Sequence[Stop], *, depart_s: float) -> list[int]:
        """The planner's links from the taxi's link through its stops' links, in order,
        each leg fastest under the plan's link times (time-dependent ones taken when each
        link is reached, from `depart_s` on). A stop on the link the route is on adds
        none, but a pickup there (the customer waits at the link's start, which the taxi
        has passed) goes round the loop back to it, as the planner's legs do."""
        route = [start]
        at_start = False  # whether the taxi is still at the start of route[-1]
        clock_s = depart_s
        for stop in stops:
            if stop.link != route[-1]:
                leg, clock_s = self.plan_oracle.timed_path(route[-1], stop.link,
                                                           depart_s=clock_s)  # fmt: skip
                at_start = True
            elif stop.kind == "pickup" and not at_start:
                leg = self.plan_oracle.loop_path(stop.link)
                clock_s += self.plan_oracle.path_cost_s(leg) if leg else 0.0
                at_start = True
            else:
                leg = [stop.link]
            if not leg:
                return []  # unreachable under the plan's times: SUMO routes it
            route += leg[1:]
            if stop.kind == "dropoff":
                at_start = False  # it drops off at the link's end
        return route

    def _time_out(self, kernel: SumoKernel, t_s: float) -> None:
        """SUMO's dispatchers: requests waiting too long are rejected, as ours would be."""
        limit = self.config.dispatch.reject_after_s
        for r in self.ledger.in_state(State.WAITING):
            if t_s > r.t_request_s + limit:
                self._remove(kernel, r.person)
                self.emit(Rejected(t_s, r.id, TIMED_OUT))

    def _remove(self, kernel: SumoKernel, person: str) -> None:
        """A rejected customer leaves SUMO, unless a vanished taxi held its reservation."""
        self.watch.discard(person)
        if person not in self.orphans:
            kernel.remove_person(person)


_YOUNG_PASS = 20_000  # net new objects between the collector's passes over the young


@contextlib.contextmanager
def _set_up_frozen() -> Iterator[None]:
    """While the epochs run, the collector leaves alone what the set-up built (the graph,
    the demand, the oracles): it lives to the end, and the collector's full passes over
    it took 0.38 of the default run's 38 s (0.10 frozen). It also passes over the young
    less often (every `_YOUNG_PASS` new objects net, not 700), when most of them are
    dead: its time in the default run's child fell from 0.44-0.70 s to 0.17 s."""
    gc.freeze()
    threshold = gc.get_threshold()
    gc.set_threshold(max(threshold[0], _YOUNG_PASS), *threshold[1:])
    try:
        yield
    finally:
        gc.set_threshold(*threshold)
        gc.unfreeze()


def fleet_ids(size: int) -> list[str]:
    """The fleet's SUMO vehicle ids, by taxi number."""
    return [f"taxi{i}" for i in range(size)]


def kernel_time(kernel: SumoKernel, default_s: float) -> float:
    """SUMO's current time (the run may have ended early)."""
    return kernel.time_s() if kernel.running else default_s


def dispatch_is_safe(taxi_state: int, next_stop_person: str | None, open_now: set[str], *,
                     at_stop: bool = False) -> bool:  # fmt: skip
    """Whether re-dispatching a taxi now is safe (DESIGN.md 4b).

    Re-dispatching while a pickup or dropoff stop is in progress can crash
    SUMO meso. A busy taxi (state 1-3) is at such a stop if it has reached its
    next stop (`at_stop`: waiting there for a customer still on the way, say;
    `dispatchTaxi` then segfaulted on the city network) or if that stop belongs
    to a person with no open ride (not waiting, committed or on board). An idle
    taxi (state 0) still lists the dropoff it idles at, which is harmless.
    """
    if taxi_state == 0:
        return True
    if at_stop:
        return False
    return next_stop_person is None or next_stop_person in open_now
