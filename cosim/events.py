"""The run's events: typed records, streamed to events.jsonl as they happen.

The epoch loop (in the supervised child) writes them; everything the run's
outputs say is computed from them (`cosim.ledger`, `cosim.metrics`,
`cosim.results`), so a finished run and one whose SUMO crashed go through the
same code. Each event is one JSON object per line with an "event" key naming
its kind; a reader tolerates a last line cut short by a crash.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, ClassVar


@dataclass(frozen=True)
class Event:
    kind: ClassVar[str] = ""
    t: float  # simulated time (s)


@dataclass(frozen=True)
class Started(Event):
    """The run began: what a reader needs to make sense of the rest."""

    kind: ClassVar[str] = "started"
    begin_s: float
    end_s: float
    epoch_s: float
    fleet_size: int
    capacity: int
    policy: str
    travel_times: str
    network: str
    seed: int
    drain_s: float = 0.0  # at most this long after end_s without new requests


@dataclass(frozen=True)
class Known(Event):
    """A request of the run's window, before SUMO has seen it."""

    kind: ClassVar[str] = "known"
    request: str
    t_request: float
    origin: str  # link ids
    destination: str


@dataclass(frozen=True)
class Phase(Event):
    """The loop entered a phase of an epoch (a crash names the last one)."""

    kind: ClassVar[str] = "phase"
    epoch: int
    phase: str


@dataclass(frozen=True)
class Fleet(Event):
    kind: ClassVar[str] = "fleet"
    taxis: int


@dataclass(frozen=True)
class Joined(Event):
    """A request joined the pool; its direct times were taken then."""

    kind: ClassVar[str] = "pool"
    request: str
    direct_s: float  # over the link times SUMO realized then (the metrics' ruler)
    plan_direct_s: float  # over the policy's travel times
    latest_pickup_s: float


@dataclass(frozen=True)
class Dispatched(Event):
    """A taxi was sent through these stops (request ids in order; SUMO accepted)."""

    kind: ClassVar[str] = "dispatch"
    vehicle: str
    stops: list[str]
    pickups: list[str]  # the requests newly committed to this taxi
    # When the plan has the taxi make each stop: a pickup at the start of the customer's
    # link, a dropoff at the end of theirs (nan for SUMO's dispatchers and repairs).
    planned_s: list[float]
    rebalanced: bool = False
    relaxed: dict[str, float] = field(default_factory=dict)  # request -> later pickup limit
    repair: str = ""  # why the taxi was sent again through its own stops, if it was
    route: list[str] = field(default_factory=list)  # the planner's links through the stops
    follows_route: bool = False  # the taxi was set to drive `route` (else SUMO's own)
    # Per pickup in the plan, the planned time of its link, which `planned_s` takes off: the plan
    # reaches the end of the link that much later (where a direct time starts).
    pickup_link_s: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Skipped(Event):
    """A plan was not sent to SUMO this epoch; its new requests stay in the pool."""

    kind: ClassVar[str] = "dispatch_skipped"
    vehicle: str
    reason: str


@dataclass(frozen=True)
class PickedUp(Event):
    kind: ClassVar[str] = "pickup"
    request: str
    vehicle: str
    odometer_m: float  # the taxi's, at that step


@dataclass(frozen=True)
class DroppedOff(Event):
    kind: ClassVar[str] = "dropoff"
    request: str
    vehicle: str
    odometer_m: float


@dataclass(frozen=True)
class Rejected(Event):
    kind: ClassVar[str] = "reject"
    request: str
    reason: str


@dataclass(frozen=True)
class Released(Event):
    """A committed request went back to the pool (its taxi can no longer serve it)."""

    kind: ClassVar[str] = "release"
    request: str
    reason: str
    person: str = ""  # the request's new person in SUMO, if it had to be added again


@dataclass(frozen=True)
class Fault(Event):
    """Something went wrong that the run survived; counted by kind in summary.json."""

    kind: ClassVar[str] = "fault"
    fault: str  # dispatch_refused, vehicle_lost, teleport, stop_missed, ...
    vehicle: str = ""
    request: str = ""
    detail: str = ""


@dataclass(frozen=True)
class EpochDone(Event):
    """One dispatch epoch: the row of epochs.csv and what else the metrics need."""

    kind: ClassVar[str] = "epoch"
    n_new: int
    n_pool: int
    n_rv_edges: int | None = None
    n_trips: int | None = None
    ilp_s: float | None = None
    total_s: float | None = None
    objective: float | None = None
    n_assigned: int | None = None
    n_rebalanced: int | None = None
    n_rejected: int = 0
    n_reroute_failed: int = 0
    n_skipped: int = 0
    ilp_status: str = ""  # "optimal", or why the greedy start was used instead
    occupancy: float = 0.0  # planned customers per operating vehicle
    idle_share: float = 0.0  # of the taxis in SUMO, those with nobody on board or due


@dataclass(frozen=True)
class Odometers(Event):
    """Each taxi still in SUMO at the end: odometer (m) and passengers on board."""

    kind: ClassVar[str] = "odometers"
    taxis: dict[str, tuple[float, int]]


@dataclass(frozen=True)
class JamCleared(Event):
    """Background vehicles stuck on one link for traffic.jam_clear_s left SUMO."""

    kind: ClassVar[str] = "jam_cleared"
    vehicles: int
    links: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Ended(Event):
    """The loop ended on its own terms ("complete" or "interrupted")."""

    kind: ClassVar[str] = "ended"
    status: str
    wall_s: float
    teleports: int = 0
    # Of the loop's wall time, that inside SUMO's own start, steps and link-state
    # readings (`KernelStats.sumo_wall_s`); nan in logs written before it was kept.
    sumo_wall_s: float = math.nan


KINDS: dict[str, type[Event]] = {
    cls.kind: cls
    for cls in (Started, Known, Phase, Fleet, Joined, Dispatched, Skipped, PickedUp,
                DroppedOff, Rejected, Released, Fault, EpochDone, Odometers, JamCleared,
                Ended)
}  # fmt: skip


def _plain(value: Any) -> Any:
    # JSON has no NaN: unknown numbers are written as null and read back as nan.
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def to_json(event: Event) -> str:
    data = {"event": event.kind}
    data.update({f.name: _plain(getattr(event, f.name)) for f in dataclasses.fields(event)})
    return json.dumps(data, separators=(",", ":"))


def from_json(line: str) -> Event:
    """The event of one line (ValueError if it is not one)."""
    data = json.loads(line)
    cls = KINDS.get(data.pop("event", None))
    if cls is None:
        raise ValueError(f"not a cosim event: {line[:80]!r}")
    kinds = {f.name: f for f in dataclasses.fields(cls)}
    args = {}
    for name, value in data.items():
        if name not in kinds:
            continue  # a field a later version added
        kind = kinds[name].type  # a string: the module uses postponed annotations
        if value is None and kind == "float":
            value = math.nan
        elif kind == "list[float]":
            value = [math.nan if v is None else v for v in value]
        args[name] = value
    return cls(**args)


class EventLog:
    """Appends events to a file, each line flushed to the OS as it is written, so a
    process that dies leaves every event before its death."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        # Closed by close() or the with block: the log outlives any one call.
        self._stream: IO[str] = open(self.path, "w", buffering=1, encoding="utf-8")  # noqa: SIM115

    def write(self, event: Event) -> None:
        self._stream.write(to_json(event) + "\n")

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> EventLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_events(path: str | os.PathLike[str]) -> Iterator[Event]:
    """The events of `path`, in order; a last line cut short (a crash mid-write) is
    skipped, a malformed line elsewhere is an error."""
    with open(path, encoding="utf-8") as stream:
        lines = stream.read().split("\n")
    complete = lines[:-1]  # the text after the last newline was never finished
    for number, line in enumerate(complete, 1):
        if not line:
            continue
        try:
            yield from_json(line)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{path}: line {number}: {exc}") from exc
