"""The SUMO kernel: the only module that imports libsumo. (The recording's compiled
reads, `cosim.traffic.native`, call libsumo's C++ API from C++, for this module.)

One `SumoKernel` wraps one mesoscopic SUMO run: start, advance, read link
states in one batch, close. libsumo holds a single simulation per process,
so kernels are used one at a time (the class refuses a second while one runs).

The fleet are taxis (SUMO's taxi device) of one vehicle type with zero pickup
and dropoff durations: re-dispatching a taxi while one of those stops is in
progress kills the process in meso (DESIGN.md 4b), and a zero duration leaves
no such window open. Each taxi starts with a 1 s stop at the end of its start
link, without which a taxi on a one-link route leaves the network before its
idle behaviour begins. Requests are persons with one taxi ride.

What else SUMO 1.28 needs from its caller to stay alive is in
`docs/sumo-notes.md`: above all, a taxi must never leave the simulation while
it holds reservations, and reservations that SUMO still lists for a person it
has removed must never be read.
"""

from __future__ import annotations

import contextlib
import functools
import math
import re
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import libsumo
import numpy as np
from numpy.typing import NDArray

from cosim.errors import CosimError
from cosim.graph import MESO_SEGMENT_M
from cosim.network.netconvert import sumo_binary
from cosim.traffic import native
from cosim.traffic.traversals import TraversalRecorder

MESO_OPTIONS = [
    "--mesosim", "true",
    # Lights and priority junctions hold vehicles only where links saturate:
    # with full junction control this network jams at a third of the traffic.
    "--meso-junction-control", "true",
    "--meso-junction-control.limited", "true",
    "--time-to-teleport", "300",
    "--ignore-route-errors", "true",
    "--no-step-log", "true",
    "--no-warnings", "true",
    "--duration-log.disable", "true",
]  # fmt: skip


TAXI_TYPE = "cosim_taxi"


def _stock(name: str) -> bool:
    """Whether libsumo's vehicle getter `name` is libsumo's own (not replaced by a test
    counting calls, say)."""
    wrapper = getattr(libsumo.vehicle, name)
    return getattr(wrapper, "__module__", None) == libsumo.vehicle.__module__


def _compiled(name: str) -> Callable[[str], Any]:
    """libsumo's compiled vehicle getter `name`, without the Python wrapper around it
    (the recording calls two of them some three million times a run). Where there is
    none, or the wrapper has been replaced, the getter that `libsumo.vehicle` has."""
    fast = getattr(getattr(libsumo, "_libsumo", None), f"vehicle_{name}", None)
    return fast if fast is not None and _stock(name) else getattr(libsumo.vehicle, name)


_STOP_ACTS = re.compile(r"(pickup|dropOff) (\S+) \(([^)]*)\)")  # in a stop's actType


def taxi_type_xml(capacity: int, *, speed_dev: float = 0.1) -> str:
    """An additional file with the fleet's vehicle type; each taxi draws its speed
    factor (its speed over the limit at free flow) around 1 with `speed_dev`."""
    return (
        "<additional>\n"
        f'  <vType id="{TAXI_TYPE}" vClass="passenger" personCapacity="{int(capacity)}" '
        f'speedDev="{float(speed_dev)!r}">\n'
        '    <param key="has.taxi.device" value="true"/>\n'
        '    <param key="device.taxi.pickUpDuration" value="0"/>\n'
        '    <param key="device.taxi.dropOffDuration" value="0"/>\n'
        "  </vType>\n"
        "</additional>\n"
    )


def taxi_options(dispatcher: str, *, period_s: float) -> list[str]:
    """SUMO options for the fleet: `dispatcher` is "traci" (ours) or a built-in one."""
    return [
        "--device.taxi.dispatch-algorithm", dispatcher,
        "--device.taxi.dispatch-period", repr(float(period_s)),
        "--device.taxi.idle-algorithm", "stop",
        "--device.taxi.vclasses", "passenger",
    ]  # fmt: skip


def routing_options(*, weights: str, algorithm: str) -> list[str]:
    """SUMO options for its own routing of taxis: `weights` "adapted" (SUMO's default,
    averaged link speeds) or "free_flow", and its --routing-algorithm."""
    options = ["--routing-algorithm", algorithm]
    if weights == "free_flow":  # an interval of 0 turns the averaging off
        options += ["--device.rerouting.adaptation-interval", "0"]
    return options


def fleet_run_options(
    out_dir: Path, *, dispatcher: str, period_s: float, capacity: int,
    speed_dev: float = 0.1, extra: Sequence[str] = (),
) -> list[str]:  # fmt: skip
    """SUMO options for a co-simulation writing into `out_dir`: the fleet's vehicle
    type (written there), the taxi device, and SUMO's trip and person records.
    `extra` options are appended; its --additional-files are merged with ours."""
    vtype = out_dir / "fleet.add.xml"
    vtype.write_text(taxi_type_xml(capacity, speed_dev=speed_dev), encoding="utf-8")
    extra = list(extra)
    additional = [str(vtype)]
    if "--additional-files" in extra:  # SUMO reads one list
        k = extra.index("--additional-files")
        additional.append(extra[k + 1])
        del extra[k : k + 2]
    return [
        *taxi_options(dispatcher, period_s=period_s),
        "--additional-files", ",".join(additional),
        "--tripinfo-output", str(out_dir / "tripinfo.xml"),
        "--tripinfo-output.write-unfinished", "true",
        "--personinfo-output", str(out_dir / "personinfo.xml"),
        *extra,
    ]  # fmt: skip


@dataclass(frozen=True)
class Reservation:
    id: str
    person: str
    from_edge: str
    to_edge: str
    state: int  # 1 new, 2 retrieved, 4 assigned, 8 picked up


@dataclass(frozen=True)
class Taxi:
    id: str
    edge: str
    pos_m: float
    persons: tuple[str, ...]
    odometer_m: float


@dataclass(frozen=True)
class StepEvent:
    """What `SumoKernel.advance` saw happen at one step."""

    t_s: float
    kind: str  # "pickup", "dropoff" (person, taxi), "taxi_gone", "teleport" (taxi)
    person: str
    taxi: str
    odometer_m: float  # the taxi's, at that step (nan if it is gone)


@dataclass(frozen=True)
class Stop:
    """One pickup or dropoff among a taxi's remaining stops."""

    edge: str
    pos_m: float
    act: str  # "pickup" or "dropOff"
    person: str
    reservation: str


@dataclass(frozen=True)
class _StopSpec:
    """A stop as `SumoKernel._set_stops` sets it again (SUMO's own fields, in metres)."""

    lane: str
    start_m: float
    end_m: float
    duration_s: float
    flags: int
    act_type: str

    @property
    def edge(self) -> str:
        return self.lane.rsplit("_", 1)[0]

    @staticmethod
    def of(x: libsumo.TraCINextStopData) -> _StopSpec:
        """The stop SUMO lists; of its flags only triggered and parking are kept (the
        others are SUMO's own: reached, and the like)."""
        flags = x.stopFlags & (libsumo.STOP_TRIGGERED | libsumo.STOP_PARKING)
        return _StopSpec(x.lane, float(x.startPos), float(x.endPos), float(x.duration),
                         int(flags), str(x.actType))  # fmt: skip

    def joined(self, later: _StopSpec) -> _StopSpec:
        """One stop over this one and a `later` one further along the same lane."""
        return _StopSpec(self.lane, min(self.start_m, later.start_m), later.end_m,
                         max(self.duration_s, later.duration_s), self.flags | later.flags,
                         f"{self.act_type},{later.act_type}")  # fmt: skip


@dataclass
class KernelStats:
    """Counts over the run so far."""

    loaded: int = 0
    inserted: int = 0
    arrived: int = 0
    teleports: int = 0
    # Wall time spent inside SUMO's own start, steps and link-state readings (s): the
    # work a run of SUMO alone on the same traffic does too, timed in the same moments.
    sumo_wall_s: float = 0.0


class SumoKernel:
    """A mesoscopic SUMO run on `net_path` with the given route files.

    Parameters
    ----------
    link_ids : the link graph's links; link states are read in this order.
    scale : SUMO's demand scale for the route files (0 = no vehicles).
    """

    _active: SumoKernel | None = None
    read_every_vehicle = False  # see __init__
    # Whether a meso run's lazy reads run compiled (`cosim.traffic.native`) where they
    # can be built; a test sets it off to compare them with the Python reads.
    native_reads = True
    # Whether leaving the kernel on an error closes SUMO. SUMO's clean-up can crash
    # (with customers in taxis, docs/sumo-notes.md) and would hide the error; the
    # supervised child, which dies after reporting the error anyway, turns this off.
    close_after_error = True

    def __init__(
        self,
        net_path: str | Path,
        link_ids: Sequence[str],
        *,
        route_files: Sequence[str | Path] = (),
        begin_s: float = 0.0,
        end_s: float | None = None,
        scale: float = 1.0,
        seed: int = 0,
        extra_options: Sequence[str] = (),
    ) -> None:
        self.link_ids = list(link_ids)
        self.stats = KernelStats()
        options = _pairs(MESO_OPTIONS)
        options.update(
            {"--net-file": str(net_path), "--begin": repr(float(begin_s)), "--seed": str(seed),
             "--scale": repr(float(scale))}
        )  # fmt: skip
        if end_s is not None:
            options["--end"] = repr(float(end_s))
        if route_files:
            options["--route-files"] = ",".join(str(p) for p in route_files)
        options.update(_pairs(extra_options))  # the caller's value wins over ours
        self._cmd = [str(sumo_binary("sumo"))] + [x for kv in options.items() for x in kv]
        self._meso = options["--mesosim"] == "true"
        self._started = False
        self._present = set()
        self.fleet: set[str] = set()  # taxis added and not yet seen leaving
        self.recorder: TraversalRecorder | None = None  # given every vehicle's link each step
        # Work that needs no SUMO, run while SUMO loads (`start`).
        self.meanwhile: Callable[[], None] | None = None
        self.reservation_of: dict[str, str] = {}  # person -> reservation id, once seen
        self._person_of: dict[str, str] = {}  # reservation id -> person
        self.taxi_of: dict[str, str] = {}  # person -> the taxi last dispatched to it
        # The recorder needs each vehicle's link the step it changes. A vehicle that has
        # just entered a link cannot leave it sooner than the link takes at its fastest
        # lane's limit times the vehicle's speed factor, so its road is read again only
        # from then on (`_record`). A taxi on the last link of its route (an idle one,
        # parked) cannot leave it until we give it another route (`_rerouted`), so it is
        # not read until then. (SUMO meso reports no stop for parked taxis.) In meso a
        # vehicle that could have left its link and has not is read again only once it
        # can move on: from its next event time, or when the one ahead of it on its
        # segment is seen leaving (`_wait_for_events`).
        # `read_every_vehicle` reads every vehicle every step (the reference); it is a
        # class attribute so that a test can set it for a whole run. In meso the same
        # lazy reads run compiled where they can (`_native`, from the first step
        # recorded on), their state kept there instead of in the attributes below.
        self._native: Any = None
        self._polled: set[str] = set()  # vehicles whose road is read each step
        self._route_end: dict[str, str] = {}  # taxi -> its route's last link, if only once
        # taxi -> its route's last link: where it parks, so the traversal there holds a stop
        self._route_last: dict[str, str] = {}
        # step number (time over the step length) -> vehicles polled from then on
        self._due: dict[int, list[str]] = {}
        self._step_number = 0  # of the step last recorded
        self._speed_factor: dict[str, float] = {}
        self._segment: dict[str, str] = {}  # vehicle -> its meso segment when last read
        # segment -> its edge, its index on it, and the road a vehicle on it is on
        self._place: dict[str, tuple[str, int, str]] = {}
        self._waiting: dict[str, set[str]] = {}  # last segment -> vehicles queued on it
        self._n_segments = np.zeros(0, np.int64)  # per link, its meso segments
        self._fastest_s: NDArray[np.float64] | None = None  # per link, at its fastest lane
        # The same two as lists, for the recording's lookups one vehicle at a time.
        self._fastest_list: list[float] = []
        self._n_segments_list: list[int] = []
        self._segment_len_m = MESO_SEGMENT_M  # SUMO's own, read at `start`
        self._step_s = 1.0
        self._empty_mps: NDArray[np.float64] | None = None  # per link, SUMO's speed when empty
        # Whether link_states may read only the recorder's links: its link indices are
        # the kernel's, and nothing changes a speed limit.
        self._read_occupied = False

    @property
    def command(self) -> list[str]:
        """The SUMO command line this kernel starts (for a peer run on the same options)."""
        return list(self._cmd)

    def start(self) -> SumoKernel:
        """Start SUMO, and run `meanwhile` (if set) as it loads: on another thread where
        the compiled module can start SUMO without holding the interpreter's lock (so on
        the other core), else after SUMO has started. Its error, if any, is raised
        with SUMO stopped again."""
        if SumoKernel._active is not None:
            raise RuntimeError("a SUMO kernel is already running in this process")
        meanwhile, self.meanwhile = self.meanwhile, None
        compiled = native.load() if meanwhile is not None and self.native_reads else None
        failed: list[BaseException] = []
        worker = None
        if meanwhile is not None and compiled is not None:
            def run() -> None:
                try:
                    meanwhile()
                except BaseException as exc:  # re-raised on the caller's thread
                    failed.append(exc)

            worker = threading.Thread(target=run, name="cosim-meanwhile")
            worker.start()
        started = time.perf_counter()
        try:
            if compiled is not None:
                compiled.start(self._cmd, libsumo.TraCIException)
            else:
                libsumo.start(self._cmd)
        except libsumo.TraCIException as exc:
            raise CosimError(f"SUMO refused to start: {exc}") from exc
        finally:
            self.stats.sumo_wall_s += time.perf_counter() - started
            if worker is not None:
                worker.join()
        SumoKernel._active = self
        self._started = True
        try:
            if failed:
                raise failed[0]
            if meanwhile is not None and worker is None:
                meanwhile()
        except BaseException:
            self.close()  # `with` calls no __exit__ when __enter__ raises
            raise
        # The meso segment length SUMO was given (the caller may set it).
        if self._meso:
            self._segment_len_m = float(libsumo.simulation.getOption("meso-edgelength"))
        return self

    def close(self) -> None:
        if self._started:
            libsumo.close()
            self._started = False
            SumoKernel._active = None

    def __enter__(self) -> SumoKernel:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is not None and not SumoKernel.close_after_error:
            self._started = False
            SumoKernel._active = None
            return
        self.close()

    @property
    def running(self) -> bool:
        return self._started

    def time_s(self) -> float:
        """SUMO's simulated time now."""
        return float(libsumo.simulation.getTime())

    def step_to(self, t_s: float) -> None:
        """Advance one second at a time up to `t_s`, counting insertions and teleports."""
        sim = libsumo.simulation
        while sim.getTime() < t_s - 1e-9:
            self._step()
            self._count()
            self._record(sim.getTime(), sim.getArrivedIDList())

    def _step(self) -> None:
        """One simulation step, its wall time counted in `stats.sumo_wall_s`."""
        started = time.perf_counter()
        libsumo.simulationStep()
        self.stats.sumo_wall_s += time.perf_counter() - started

    def _record(self, now: float, arrived: Sequence[str]) -> None:
        """Give the recorder the roads of the vehicles that may have changed link."""
        recorder = self.recorder
        if recorder is None:
            return
        v = libsumo.vehicle
        sim = libsumo.simulation
        departed = sim.getDepartedIDList()
        ends = {x: self._last_links(x) for x in departed if x in self.fleet}
        route_last = self._route_last
        for x, (last, _) in ends.items():
            route_last[x] = last
        for x in arrived:
            route_last.pop(x, None)
        if self.read_every_vehicle:
            ids = v.getIDList()
            self._mark_parked(recorder.observe(now, ids, [v.getRoadID(x) for x in ids],
                                               arrived))  # fmt: skip
            return
        polled, due, factor = self._polled, self._due, self._speed_factor
        if self._fastest_s is None:  # the first step recorded: every vehicle is read
            self._fastest_s = self._fastest_link_s(recorder.link_index)
            self._fastest_list = self._fastest_s.tolist()
            self._n_segments_list = self._n_segments.tolist()
            self._step_number = round(now / self._step_s) - 1
            self._native = self._compiled_reads()
            if self._native is not None:
                self._native.reset(recorder.link_index, self._fastest_list,
                                   self._n_segments_list, self._step_s, self._step_number)
                self._native.departed(v.getIDList(), {})
            else:
                for x in v.getIDList():
                    polled.add(x)
                    factor[x] = v.getSpeedFactor(x)
        if self._native is not None:  # the same reads as below, compiled
            self._native.departed(departed, {x: once for x, (_, once) in ends.items()})
            ids, roads = self._native.step(now, sim.getEndingTeleportIDList(),
                                           sim.getStartingTeleportIDList(), arrived,
                                           recorder.current)
            moved = recorder.observe(now, ids, roads, arrived)
            self._mark_parked(moved)
            self._native.settle(now, moved, recorder.current)
            return
        route_end = self._route_end
        for x in departed:
            polled.add(x)
            factor[x] = v.getSpeedFactor(x)
            if x in ends:
                route_end[x] = ends[x][1]
        polled.update(sim.getEndingTeleportIDList())  # a teleport jumps links
        number = round(now / self._step_s)
        for k in range(self._step_number + 1, number + 1):
            polled.update(due.pop(k, ()))
        self._step_number = number
        # A vehicle that leaves its segment lets the one queued behind it move on, this
        # same step: those waiting there are read now.
        freed = self._left_segments(sim.getStartingTeleportIDList())
        for x in arrived:
            polled.discard(x)
            factor.pop(x, None)
            route_end.pop(x, None)
        freed |= self._left_segments(arrived)
        ids, roads, same = self._read_roads(now, polled, freed.difference(arrived))
        moved = recorder.observe(now, ids, roads, arrived)
        self._mark_parked(moved)
        # A vehicle seen on a new link entered it after the last step at the earliest.
        step_s = self._step_s
        current, fastest, began_s = recorder.current, self._fastest_list, now - step_s
        ceil, first = math.ceil, self._step_number + 1
        for x, road in moved:
            state = current.get(x)
            if state is None:  # arrived this step
                continue
            if route_end.get(x) == road:
                polled.discard(x)  # parked for good, until `_rerouted`
            elif state[2]:
                polled.discard(x)
                # `_read_from`, inlined (half a million calls a run)
                leave_s = began_s + fastest[state[0]] / factor.get(x, 2.0)
                step = max(ceil(leave_s / step_s - 1e-6), first)
                if (queue := due.get(step)) is None:
                    due[step] = [x]
                else:
                    queue.append(x)
        if self._meso:
            if len(moved) < len(ids):
                seg_now, place = self._segment, self._place
                for x in set(ids).difference(x for x, _ in moved):
                    if place[seg_now[x]][0].startswith(":"):
                        # Just onto a junction's internal edge: most are on their next
                        # link by the next step (516,000 of 544,000 in the default run),
                        # so it is read again then, its event time unasked.
                        polled.add(x)
                    else:
                        same.append(x)
            self._wait_for_events(now, same)

    def _compiled_reads(self) -> Any:
        """The compiled reads (`cosim.traffic.native`: the recording's, and `taxis` and
        `next_edges`), or None: in micro, where they cannot be built, or where a getter
        they would bypass has been replaced (a test counting calls, say)."""
        if not (self._meso and self.native_reads):
            return None
        getters = ("getSegmentID", "getLastActionTime", "getRoadID", "getSpeedFactor",
                   "getIDList", "getLanePosition", "getPersonIDList", "getDistance",
                   "getRoute", "getRouteIndex")  # fmt: skip
        if not all(map(_stock, getters)):
            return None
        return native.load()

    def _read_roads(
        self, now: float, polled: set[str], freed: set[str]
    ) -> tuple[list[str], list[str], list[str]]:
        """Reads the `polled` vehicles and those `freed` to move on this step (and those
        freed by any of them leaving its segment), each once: the vehicles seen first
        or on another segment (road in micro) than before, their roads, and the
        vehicles seen where they were (on their road still, which the recorder need
        not be told).

        In meso each vehicle's segment is read, and its road is the segment's. A
        freed vehicle whose event time has passed has not moved (a move sets the
        time it may leave its new segment, after this step's start): it queues again
        where it waited, its segment unread."""
        meso, seg_now, place, waiting = self._meso, self._segment, self._place, self._waiting
        read_of = _compiled("getSegmentID" if meso else "getRoadID")
        event_s = _compiled("getLastActionTime")
        held_by_s = now - self._step_s
        ids: list[str] = []
        roads: list[str] = []
        same: list[str] = []
        held: list[str] = []  # freed and still queued
        batch, read = polled | freed, set()
        while batch:
            gone: list[str] = []
            changed: list[tuple[str, str]] = []
            left: list[str] = []  # those gone from a segment where others wait
            only_freed = freed - polled if meso else set()
            for x in batch:
                if x in only_freed:
                    try:
                        if event_s(x) <= held_by_s:
                            held.append(x)
                            continue
                    except libsumo.TraCIException:  # removed: the segment read says so
                        pass
                try:
                    seg = read_of(x)
                except libsumo.TraCIException:  # removed from the simulation
                    gone.append(x)
                    continue
                if not meso:
                    road = seg
                elif (at := place.get(seg)) is not None:
                    road = at[2]
                else:  # "edge:index"; "" while teleporting
                    edge, _, k = seg.rpartition(":")
                    # On an internal edge (at a junction) the road is `getRoadID`'s: the
                    # link the junction is entered from, which may have been crossed
                    # within the step.
                    road = libsumo.vehicle.getRoadID(x) if edge.startswith(":") else edge
                    place[seg] = (edge, int(k) if edge else -1, road)
                if (was := seg_now.get(x)) != seg:
                    changed.append((x, seg))
                    ids.append(x)
                    roads.append(road)
                    if was in waiting:
                        left.append(x)
                else:
                    same.append(x)
            polled.difference_update(gone)
            read |= batch
            freed = self._left_segments(gone) | self._left_segments(left)
            seg_now.update(changed)
            batch = freed - read
        # Queued again only now: one leaving its segment later this step frees it no more.
        for x in held:
            waiting.setdefault(seg_now[x], set()).add(x)
        return ids, roads, same

    def _left_segments(self, vehicles: Iterable[str]) -> set[str]:
        """The vehicles queued on the segments these vehicles were last seen on (they
        have left them)."""
        freed: set[str] = set()
        seg_now, waiting = self._segment, self._waiting
        for x in vehicles:
            seg = seg_now.pop(x, None)
            if seg is not None and (queued := waiting.pop(seg, None)):
                queued.discard(x)
                freed |= queued
        return freed

    def _wait_for_events(self, now: float, still: Iterable[str]) -> None:
        """Read these vehicles, still on their link, again only once they can move on.

        Meso moves a vehicle on from its segment only at its event time (libsumo's
        `getLastActionTime` in meso) or later, if it is blocked then; the move shows
        one step after that time at the earliest. A vehicle whose event time has
        passed is queued behind one that has not (SUMO sets a blocked leader's
        event time anew, and a new leader's when the one ahead leaves). One on its
        edge's last segment is read again when a vehicle is seen leaving that
        segment (`_left_segments`): the one ahead of it is read from the step it can
        move (by its event time, or its link's time at the speed limit from when
        it entered). One on an earlier segment cannot leave its link before it has
        driven the segments after it. Nothing but our own commands to a taxi, which
        read it again (`_rerouted`), brings a vehicle's move forward.
        """
        assert self.recorder is not None and self._fastest_s is not None
        polled, step_s = self._polled, self._step_s
        index, seg_now, place = self.recorder.link_index, self._segment, self._place
        due, first = self._due, self._step_number + 1
        event_s, ceil, began_s = _compiled("getLastActionTime"), math.ceil, now - step_s
        fastest, n_segments = self._fastest_list, self._n_segments_list
        for x in still:
            then_s = event_s(x)
            if then_s > began_s:  # its next event is still to come
                polled.discard(x)
                # `_read_from(then_s + step_s, x)`, inlined: this is most of the calls
                number = max(ceil(then_s / step_s + 1.0 - 1e-6), first)
                if (queue := due.get(number)) is None:
                    due[number] = [x]
                else:
                    queue.append(x)
                continue
            seg = seg_now[x]
            edge, k, _ = place[seg]
            link = index.get(edge)
            # An internal edge (at a junction) has one segment.
            n = int(edge.startswith(":")) if link is None else n_segments[link]
            after = n - 1 - k
            if after == 0:
                polled.discard(x)
                self._waiting.setdefault(seg, set()).add(x)
            elif after > 0 and link is not None:
                polled.discard(x)
                leave_s = (now - step_s
                           + after * fastest[link] / n / self._speed_factor.get(x, 2.0))
                step = max(ceil(leave_s / step_s - 1e-6), first)  # `_read_from`, inlined
                if (queue := due.get(step)) is None:
                    due[step] = [x]
                else:
                    queue.append(x)
            else:  # not a segment we can count from: read it every step
                polled.add(x)

    def _read_from(self, t_s: float, vehicle: str) -> None:
        """Read the vehicle's road again from the first step that ends at `t_s` or later
        (the next step at the earliest), and not before."""
        number = max(math.ceil(t_s / self._step_s - 1e-6), self._step_number + 1)
        self._due.setdefault(number, []).append(vehicle)

    def _fastest_link_s(self, link_index: dict[str, int]) -> NDArray[np.float64]:
        """Each link's length over the speed limit of its fastest lane (s), by index; counts
        each link's meso segments on the way."""
        lane = libsumo.lane
        out = np.zeros(max(link_index.values(), default=-1) + 1)
        # A wrong segment count costs reads, not traversals: a queued vehicle waits on the
        # segment it is read on, whichever that is.
        self._n_segments = np.ones(out.size, np.int64)
        segment_m = self._segment_len_m if self._meso else math.inf
        for e, i in link_index.items():
            lanes = [f"{e}_{k}" for k in range(libsumo.edge.getLaneNumber(e))]
            length_m = lane.getLength(lanes[0])
            out[i] = length_m / max(lane.getMaxSpeed(x) for x in lanes)
            self._n_segments[i] = _segment_count(length_m, segment_m)
        self._step_s = float(libsumo.simulation.getDeltaT())
        return out

    # ------------------------------------------------------------------ fleet
    def add_vehicle(self, vehicle_id: str, edges: Sequence[str], depart_s: float) -> None:
        """A plain passenger car (no taxi device) driving `edges` from `depart_s`."""
        route = f"_route_{vehicle_id}"
        libsumo.route.add(route, list(edges))
        libsumo.vehicle.add(vehicle_id, route, depart=repr(float(depart_s)))

    def add_taxi(self, taxi_id: str, edge: str) -> None:
        """A taxi of TAXI_TYPE entering now at the start of `edge`."""
        route = f"_start_{taxi_id}"
        libsumo.route.add(route, [edge])
        libsumo.vehicle.add(taxi_id, route, typeID=TAXI_TYPE, depart="now")
        # The stop must be on a lane the taxi may use: lane 0 is often a sidewalk.
        lane = self._passenger_lane(edge)
        length = libsumo.lane.getLength(f"{edge}_{lane}")
        libsumo.vehicle.setStop(taxi_id, edge, pos=length, laneIndex=lane, duration=1.0)
        self.fleet.add(taxi_id)

    @staticmethod
    def _passenger_lane(edge: str) -> int:
        """The rightmost lane of `edge` that allows passenger cars."""
        for i in range(libsumo.edge.getLaneNumber(edge)):
            lane = f"{edge}_{i}"
            allowed = libsumo.lane.getAllowed(lane)
            if (not allowed or "passenger" in allowed) and "passenger" not in (
                libsumo.lane.getDisallowed(lane)
            ):
                return i
        return 0

    _present: set[str]  # persons SUMO has inserted (a person asked about before errs)

    def add_person(self, person_id: str, from_edge: str, to_edge: str, depart_s: float) -> None:
        """A customer appearing at `depart_s` at the start of `from_edge`, asking for a
        taxi ride to the end of `to_edge`.

        (With customers waiting at the end of their edge instead, SUMO 1.28 failed
        mid-run at full scale, whether the ride was appended as a driving stage or
        as a TraCIStage with its own arrivalPos.)
        """
        libsumo.person.add(person_id, from_edge, pos=0.0, depart=depart_s)
        libsumo.person.appendDrivingStage(person_id, to_edge, lines="taxi")

    def remove_person(self, person_id: str) -> None:
        with contextlib.suppress(libsumo.TraCIException):  # gone already
            libsumo.person.remove(person_id)
        self._present.discard(person_id)

    def remove_vehicle(self, vehicle_id: str) -> None:
        """Take a (background) vehicle out of the simulation now."""
        with contextlib.suppress(libsumo.TraCIException):  # gone already
            libsumo.vehicle.remove(vehicle_id)
        if self._native is not None:
            self._native.removed(vehicle_id)
        else:
            self._polled |= self._left_segments([vehicle_id])  # those queued behind it move on

    def new_reservations(self) -> list[Reservation]:
        """The reservations no taxi holds yet (states new and retrieved).

        Only these are listed: SUMO 1.28 also lists the reservations taxis hold,
        including those of persons it removed with a vanished taxi, and reading
        those crashes it (`std::bad_alloc` or a segmentation fault). Each
        person's reservation id is remembered in `reservation_of`.
        """
        out = [
            Reservation(r.id, r.persons[0] if r.persons else "", r.fromEdge, r.toEdge, r.state)
            for r in libsumo.person.getTaxiReservations(1 | 2)
        ]
        for r in out:
            self.reservation_of[r.person] = r.id
            self._person_of[r.id] = r.person
        return out

    def speed_factor(self, vehicle_id: str) -> float:
        """The vehicle's speed factor (its speed over the limit at free flow)."""
        return float(libsumo.vehicle.getSpeedFactor(vehicle_id))

    def taxis(self, taxi_ids: Sequence[str]) -> list[Taxi]:
        """Position, passengers and odometer of each taxi still in the simulation."""
        if self._native is not None:
            return [Taxi(*row) for row in self._native.taxis(taxi_ids)]
        v = libsumo.vehicle
        present = set(v.getIDList())
        return [
            Taxi(
                t,
                v.getRoadID(t),
                v.getLanePosition(t),
                tuple(v.getPersonIDList(t)),
                v.getDistance(t),
            )
            for t in taxi_ids
            if t in present
        ]

    def vanished(self) -> list[str]:
        """Taxis of the fleet no longer in SUMO that `advance` did not see arrive (removed
        through TraCI, say); they leave `fleet`. Taxis still waiting to enter are kept."""
        here = set(libsumo.vehicle.getIDList()) | set(libsumo.simulation.getPendingVehicles())
        gone = sorted(self.fleet - here)
        self.fleet -= set(gone)
        return gone

    def taxi_state(self, taxi_id: str) -> int:
        """SUMO's taxi state: 0 idle, 1 to a pickup, 2 occupied, 3 both."""
        try:
            return int(libsumo.vehicle.getParameter(taxi_id, "device.taxi.state"))
        except (libsumo.TraCIException, ValueError):
            return -1

    def stops(self, taxi_id: str) -> list[Stop]:
        """The taxi's remaining customer stops, one per pickup or dropoff, in order.

        SUMO names a stop's actions in its actType: "pickup p0 (12)", or several
        joined by commas where customers board and alight at the same place.
        """
        out = []
        for s in libsumo.vehicle.getStops(taxi_id):
            edge = s.lane.rsplit("_", 1)[0]
            for act, person, reservation in _STOP_ACTS.findall(s.actType):
                out.append(Stop(edge, float(s.endPos), act, person, reservation))
        return out

    def stop_is_behind(self, taxi_id: str, stop: Stop) -> bool:
        """Whether the taxi cannot reach `stop` on its current route: the stop's edge is
        not ahead on the route, or it is the current edge and the taxi is past it."""
        if self._native is not None:
            return bool(self._native.stop_is_behind(taxi_id, stop.edge, stop.pos_m,
                                                    libsumo.TraCIException))  # fmt: skip
        v = libsumo.vehicle
        route = v.getRoute(taxi_id)
        index = v.getRouteIndex(taxi_id)
        ahead = route[index + 1 :] if index >= 0 else route
        if stop.edge in ahead:
            return False
        return not (stop.edge == v.getRoadID(taxi_id) and stop.pos_m > v.getLanePosition(taxi_id))

    def segment_m(self, edge: str) -> float:
        """The length of the meso segments of `edge`."""
        length, n = self._segments(edge)
        return length / n

    def next_stop(self, taxi_id: str) -> tuple[str | None, bool]:
        """The person of the taxi's next stop if it is a pickup or dropoff (else None), and
        whether the taxi has reached that stop and not left it (SUMO sets a stop's arrival
        when it is reached; meso's `isStopped` does not say)."""
        stops = libsumo.vehicle.getStops(taxi_id, 1)
        if not stops:
            return None, False
        acts = _STOP_ACTS.findall(stops[0].actType)
        return (str(acts[0][1]) if acts else None), stops[0].arrival >= 0

    def dispatch(self, taxi_id: str, reservation_ids: Sequence[str]) -> str | None:
        """Send the taxi through the reservations in order; None, or why SUMO refused."""
        try:
            libsumo.vehicle.dispatchTaxi(taxi_id, list(reservation_ids))
        except libsumo.TraCIException as exc:
            return str(exc)
        finally:
            self._rerouted(taxi_id)
        for reservation in reservation_ids:
            if reservation in self._person_of:
                self.taxi_of[self._person_of[reservation]] = taxi_id
        return None

    def _mark_parked(self, moved: Sequence[tuple[str, str]]) -> None:
        """A taxi that has just entered its route's last link will park there (the
        taxi device's idle stop): that traversal holds a stop."""
        last, recorder = self._route_last, self.recorder
        assert recorder is not None
        for x, road in moved:
            if last.get(x) == road:
                recorder.mark_stopped(x)

    def _rerouted(self, taxi_id: str) -> None:
        """The taxi's route may have changed: read its road every step again."""
        last, once = self._last_links(taxi_id)
        self._route_last[taxi_id] = last
        if self._fastest_s is None:  # recording has not begun: every vehicle is read
            return
        if self._native is not None:
            self._native.rerouted(taxi_id, once)
            return
        self._polled.add(taxi_id)
        self._route_end[taxi_id] = once

    @staticmethod
    def _last_links(vehicle_id: str) -> tuple[str, str]:
        """The last link of the vehicle's route ("" if it has none), and that link again
        if the route has it only once, else "" (a route that loops back to it may still
        leave it)."""
        try:
            route = libsumo.vehicle.getRoute(vehicle_id)
        except libsumo.TraCIException:
            return "", ""
        if not route:
            return "", ""
        return route[-1], (route[-1] if route.count(route[-1]) == 1 else "")

    def next_edges(self, vehicle_ids: Sequence[str]) -> list[str]:
        """Each vehicle's next edge on its route ("" at its last edge, or if it is gone)."""
        if self._native is not None:
            return list(self._native.next_edges(vehicle_ids))
        v = libsumo.vehicle
        out = []
        for x in vehicle_ids:
            try:
                route, k = v.getRoute(x), v.getRouteIndex(x)
            except libsumo.TraCIException:
                out.append("")
                continue
            out.append(route[k + 1] if 0 <= k < len(route) - 1 else "")
        return out

    def route_ahead(self, taxi_id: str) -> list[str]:
        """The taxi's route from its current edge on."""
        v = libsumo.vehicle
        return list(v.getRoute(taxi_id))[max(v.getRouteIndex(taxi_id), 0) :]

    def drive(self, taxi_id: str, edges: Sequence[str]) -> str | None:
        """Make a dispatched taxi drive `edges` (its current edge first, then through the
        edges of its stops in their order); None, or why it could not.

        In meso `setRoute` treats the taxi as just inserted (SUMO 1.28): it keeps the
        new route but drops the stops `dispatchTaxi` made and brings back any stop
        ever set with `setStop` whose edge is on the route. So the unreached stops
        are read first, the ones SUMO brought back removed, and ours set again in
        order with their pickup and dropoff labels; a stop already reached is left
        as it is. If they do not come back exactly, the caller dispatches the taxi
        again, which restores SUMO's own route and stops (docs/sumo-notes.md).
        """
        try:
            return self._drive(taxi_id, edges)
        finally:
            self._rerouted(taxi_id)

    def _drive(self, taxi_id: str, edges: Sequence[str]) -> str | None:
        """`drive`, without the bookkeeping of the route's change."""
        v = libsumo.vehicle
        before = [_StopSpec.of(x) for x in v.getStops(taxi_id) if x.arrival < 0]
        try:
            v.setRoute(taxi_id, list(edges))
            if not v.isRouteValid(taxi_id):  # a link closed to taxis, say: SUMO's router knows
                return "the route is not valid for the taxi"
        except libsumo.TraCIException as exc:
            return str(exc)
        return self._set_stops(taxi_id, before)

    def _set_stops(self, taxi_id: str, wanted: Sequence[_StopSpec]) -> str | None:
        """Make `wanted` the taxi's unreached stops, in order; None, or what went wrong.
        Every unreached stop is removed first (SUMO's `setRoute` brings back old ones),
        then ours are set one by one with their pickup and dropoff labels."""
        v = libsumo.vehicle
        try:
            self._remove_stops(taxi_id, [_StopSpec.of(x) for x in v.getStops(taxi_id)
                                         if x.arrival < 0])  # fmt: skip
            for x in wanted:
                if (why := self._add_stop(taxi_id, x)) is not None:
                    return why
        except libsumo.TraCIException as exc:
            return str(exc)
        return self._check_stops(taxi_id, wanted)

    @staticmethod
    def _remove_stops(taxi_id: str, stops: Sequence[_StopSpec]) -> None:
        """Remove these unreached stops (`setStop` with duration 0 removes the stop it
        names by lane and end), last first."""
        for x in reversed(stops):
            edge, lane = x.lane.rsplit("_", 1)
            libsumo.vehicle.setStop(taxi_id, edge, pos=x.end_m, laneIndex=int(lane), duration=0)

    @staticmethod
    def _add_stop(taxi_id: str, x: _StopSpec) -> str | None:
        """Set one stop with its pickup and dropoff labels; None, or what went wrong.
        (SUMO puts it on the first pass over its edge after the taxi, among the others.)"""
        v = libsumo.vehicle
        edge, lane = x.lane.rsplit("_", 1)
        n = len(v.getStops(taxi_id))
        v.setStop(taxi_id, edge, pos=x.end_m, laneIndex=int(lane), duration=x.duration_s,
                  flags=x.flags, startPos=x.start_m)  # fmt: skip
        after = v.getStops(taxi_id)
        new = [i for i, y in enumerate(after)
               if not y.actType and (y.lane, y.endPos) == (x.lane, x.end_m)]  # fmt: skip
        if len(after) != n + 1 or len(new) != 1:
            return f"stop {x.act_type or x.lane} did not come back once"
        v.setStopParameter(taxi_id, new[0], "actType", x.act_type)
        picks = [person for act, person, _ in _STOP_ACTS.findall(x.act_type) if act == "pickup"]
        if picks:
            v.setStopParameter(taxi_id, new[0], "permitted", " ".join(picks))
        return None

    @staticmethod
    def _check_stops(taxi_id: str, wanted: Sequence[_StopSpec]) -> str | None:
        """None if the taxi's unreached stops are `wanted`, in order."""
        got = [(y.lane, y.endPos, y.actType) for y in libsumo.vehicle.getStops(taxi_id)
               if y.arrival < 0]  # fmt: skip
        if got != [(x.lane, x.end_m, x.act_type) for x in wanted]:
            return "the stops came back in another order"
        return None

    def join_stops(self, taxi_id: str) -> tuple[str | None, str | None]:
        """Join the dispatched taxi's unreached customer stops that share a meso segment
        into one stop over all their positions. Returns why they could not be joined
        (or None), and why SUMO then refused to dispatch the taxi again on its own
        stops (or None): the taxi's stops are then SUMO's own, or, if both are set,
        only part of them.

        Meso makes every stop of a segment when the taxi enters it, but lets customers
        alight only where the first of them covers their arrival position: a pickup at
        the start of a short link followed by a dropoff at its end carried the dropped
        customer on, and the taxi left SUMO with it at the end of its route
        (docs/sumo-notes.md). SUMO joins stops at one place itself, as here. Only the
        joined stops are set again: SUMO puts a stop on the first pass over its edge,
        which for another stop may not be the pass it was on.
        """
        if not self._meso:
            return None, None
        v = libsumo.vehicle
        unreached = [_StopSpec.of(x) for x in v.getStops(taxi_id) if x.arrival < 0]
        groups: list[list[_StopSpec]] = []
        for x in unreached:
            if groups and self._one_segment(groups[-1][-1], x):
                groups[-1].append(x)
            else:
                groups.append([x])
        if len(groups) == len(unreached):
            return None, None
        wanted = [functools.reduce(_StopSpec.joined, g) for g in groups]
        why = None
        try:
            for g, x in zip(reversed(groups), reversed(wanted), strict=True):
                if len(g) > 1:
                    self._remove_stops(taxi_id, g)
                    if (why := self._add_stop(taxi_id, x)) is not None:
                        break
        except libsumo.TraCIException as exc:
            why = str(exc)
        why = why or self._check_stops(taxi_id, wanted)
        if why is None:
            return None, None
        # SUMO's own stops again (and its route, read as a new one).
        reservations = [r for x in unreached for _, _, r in _STOP_ACTS.findall(x.act_type)]
        return why, self.dispatch(taxi_id, reservations)

    def _one_segment(self, first: _StopSpec, then: _StopSpec) -> bool:
        """Whether customer stop `then` follows `first` on the same meso segment (further
        along it: SUMO puts a stop behind the last on its edge on a later pass)."""
        customers = bool(_STOP_ACTS.search(first.act_type) and _STOP_ACTS.search(then.act_type))
        return customers and then.edge == first.edge and (
            first.end_m < then.end_m
        ) and self._segment_of(then.edge, then.end_m) == self._segment_of(first.edge, first.end_m)

    def _segments(self, edge: str) -> tuple[float, int]:
        """The length of `edge` and its number of meso segments (SUMO splits an edge into
        round(length / its segment length) equal segments, at least one)."""
        length = float(libsumo.lane.getLength(f"{edge}_0"))
        return length, _segment_count(length, self._segment_len_m)

    def _segment_of(self, edge: str, pos_m: float) -> int:
        """The index of the meso segment of `edge` that holds a stop ending at `pos_m`
        (SUMO's `MELoop::getSegmentForEdge`: the first segment reaching that far)."""
        length, n = self._segments(edge)
        return min(n - 1, max(0, math.ceil(pos_m / (length / n)) - 1))

    def advance(
        self, t_s: float, watch: set[str], riding: dict[str, str], *,
        stop: Callable[[], bool] = lambda: False,
    ) -> list[StepEvent]:  # fmt: skip
        """`step_to(t_s)`, reporting pickups of the `watch`ed persons, dropoffs, and
        taxis that teleport or leave the simulation; `stop()` true ends it early.

        A pickup is seen the step a watched person is in a vehicle (it moves from
        `watch` to `riding`, person -> taxi); a dropoff the step a riding person
        arrives (the ride is its last stage). Each event carries the taxi's
        odometer at that step. (Listing the reservations every step instead
        crashed SUMO 1.28 under its greedyShared dispatcher.) A taxi that leaves
        takes its passengers with it: they leave `riding` with its event.
        """
        sim = libsumo.simulation
        events: list[StepEvent] = []
        while sim.getTime() < t_s - 1e-9 and not stop():
            self._step()
            now = sim.getTime()
            self._count()
            # A customer picked up and set down within this one step has left SUMO before
            # its pickup is seen, and asking for its vehicle would raise: its pickup is
            # this step too, in the taxi it was dispatched to ("" under SUMO's own
            # dispatchers, which we do not see).
            arrived_persons = sim.getArrivedPersonIDList()
            delivered = set(arrived_persons)
            stopping: set[str] = set()  # taxis that pick up or drop off this step
            for person in [p for p in watch if p in self._present]:
                if person in delivered:
                    taxi = self.taxi_of.get(person, "")
                else:
                    taxi = libsumo.person.getVehicle(person)
                if taxi or person in delivered:
                    watch.discard(person)
                    riding[person] = taxi
                    events.append(StepEvent(now, "pickup", person, taxi, self._odo(taxi)))
                    stopping.add(taxi)
            self._present.update(sim.getDepartedPersonIDList())
            arrived = sim.getArrivedIDList()
            # The stop is on the link the taxi was on at the last step or is on now (it
            # may have entered or left the stop's link this step): both are marked.
            stopping.update(riding[p] for p in arrived_persons if p in riding)
            self._stopped(stopping)
            self._record(now, arrived)
            self._stopped(stopping)
            for person in arrived_persons:
                self._present.discard(person)
                if person in riding:
                    taxi = riding.pop(person)
                    events.append(StepEvent(now, "dropoff", person, taxi, self._odo(taxi)))
            for taxi in sim.getStartingTeleportIDList():
                if taxi in self.fleet:
                    events.append(StepEvent(now, "teleport", "", taxi, self._odo(taxi)))
                    self._stopped([taxi])  # its time on the link is not the link's
            for taxi in arrived:
                if taxi in self.fleet:
                    self.fleet.discard(taxi)
                    events.append(StepEvent(now, "taxi_gone", "", taxi, float("nan")))
                    for person in [p for p, tx in riding.items() if tx == taxi]:
                        del riding[person]
                        self._present.discard(person)
        return events

    def _stopped(self, taxi_ids: Iterable[str]) -> None:
        """These taxis stop on the link the recorder has them on (none can have left it
        unseen: its road is read from the earliest step it could)."""
        if self.recorder is not None:
            for taxi in taxi_ids:
                if taxi:
                    self.recorder.mark_stopped(taxi)

    def _odo(self, taxi_id: str) -> float:
        try:
            return float(libsumo.vehicle.getDistance(taxi_id))
        except libsumo.TraCIException:
            return float("nan")

    def _count(self) -> None:
        sim = libsumo.simulation
        self.stats.loaded += sim.getLoadedNumber()
        self.stats.inserted += sim.getDepartedNumber()
        self.stats.arrived += sim.getArrivedNumber()
        self.stats.teleports += sim.getStartingTeleportNumber()

    def link_states(self) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Mean speed (m/s) and vehicle count of every link, in `link_ids` order.

        On a link without vehicles SUMO's mean speed is its speed limit. Once the
        recorder has every vehicle's link (`_record` keeps it right at every step),
        only the links it has vehicles on are read: the others hold none, and their
        speed is what SUMO gave when they were last read empty (every link is read
        the first time, and a link never yet read empty is read). Where variable
        speed signs or calibrators may change a speed limit, every link is read.
        """
        started = time.perf_counter()
        try:
            return self._link_states()
        finally:
            self.stats.sumo_wall_s += time.perf_counter() - started

    def _link_states(self) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """`link_states`, untimed."""
        edge = libsumo.edge
        recorder = self.recorder
        index = np.arange(len(self.link_ids))
        if recorder is not None and self._fastest_s is not None:
            if self._empty_mps is None:
                self._empty_mps = np.full(index.size, np.nan)
                # The recorder's link indices are the kernel's (the loop builds both so).
                self._read_occupied = (
                    recorder.link_index == {e: i for i, e in enumerate(self.link_ids)}
                    and libsumo.variablespeedsign.getIDCount() == 0
                    and libsumo.calibrator.getIDCount() == 0
                )
            if self._read_occupied:
                wanted = np.isnan(self._empty_mps)
                wanted[[state[0] for state in recorder.current.values()]] = True
                index = np.flatnonzero(wanted)
        ids = self.link_ids
        speeds = np.fromiter((edge.getLastStepMeanSpeed(ids[i]) for i in index.tolist()),
                             np.float64, index.size)  # fmt: skip
        counts = np.fromiter((edge.getLastStepVehicleNumber(ids[i]) for i in index.tolist()),
                             np.int64, index.size)  # fmt: skip
        if self._empty_mps is None or not self._read_occupied:
            return speeds, counts
        empty = counts == 0
        self._empty_mps[index[empty]] = speeds[empty]
        all_speeds = self._empty_mps.copy()
        all_speeds[index] = speeds
        all_counts = np.zeros(len(ids), np.int64)
        all_counts[index] = counts
        return all_speeds, all_counts


def _segment_count(length_m: float, segment_m: float) -> int:
    """How many meso segments SUMO splits an edge into (as its MELoop::numSegmentsFor:
    the length over the segment length, rounded, and at least one)."""
    return max(1, int(length_m / segment_m + 0.5))


def _pairs(options: Sequence[str]) -> dict[str, str]:
    """``["--opt", "value", ...]`` as a dict; every option must have a value."""
    if len(options) % 2:
        raise ValueError(f"SUMO options must come in --option value pairs: {list(options)}")
    return dict(zip(options[::2], options[1::2], strict=True))
