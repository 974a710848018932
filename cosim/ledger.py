"""The request ledger: every request's state, changed only by events, only along
the allowed transitions.

A request is `future` until SUMO lists its reservation, then `waiting` in the
pool, `committed` once dispatched to a taxi (SUMO 1.28 cannot take it back),
`onboard`, and finally `served` or `rejected`. The loop applies each event to
its ledger as it writes it; the outputs replay the same events into a fresh
ledger. So "no request is ever lost" is enforced in one place: an event that
would move a request along a transition not listed here is an error.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from enum import StrEnum

from cosim.events import (
    Dispatched,
    DroppedOff,
    Event,
    Joined,
    Known,
    PickedUp,
    Rejected,
    Released,
)


class State(StrEnum):
    FUTURE = "future"
    WAITING = "waiting"
    COMMITTED = "committed"
    ONBOARD = "onboard"
    SERVED = "served"
    REJECTED = "rejected"


S = State
TRANSITIONS: dict[State, frozenset[State]] = {
    # SUMO's own dispatchers can pick a customer up within the epoch of the request,
    # before the loop has seen the reservation: future -> onboard.
    S.FUTURE: frozenset({S.WAITING, S.ONBOARD, S.REJECTED}),
    S.WAITING: frozenset({S.COMMITTED, S.ONBOARD, S.REJECTED}),
    S.COMMITTED: frozenset({S.WAITING, S.ONBOARD, S.REJECTED}),
    S.ONBOARD: frozenset({S.SERVED, S.REJECTED}),
    S.SERVED: frozenset(),
    S.REJECTED: frozenset(),
}


class LedgerError(RuntimeError):
    """An event that breaks the ledger's rules (a bug, never bad input)."""


@dataclass
class Record:
    """One request through the run."""

    id: str
    t_request_s: float
    origin: str  # link ids
    destination: str
    state: State = S.FUTURE
    person: str = ""  # its person in SUMO (changes if it has to be added again)
    direct_s: float = math.nan  # over SUMO's link times when it joined the pool (metrics)
    plan_direct_s: float = math.nan  # over the policy's travel times (planning)
    latest_pickup_s: float = math.nan
    vehicle: str = ""
    t_pickup_s: float = math.nan
    t_dropoff_s: float = math.nan
    reason: str = ""  # why it was rejected, or last released


class Ledger:
    """Records by request id, in the order they became known."""

    def __init__(self, events: Iterable[Event] = ()) -> None:
        self.records: dict[str, Record] = {}
        # The records in the order they became known, and per state its records' places
        # there: `in_state` lists a state without a pass over every request (the loop
        # asks a dozen times an epoch, of thousands of requests).
        self._known: list[Record] = []
        self._in: dict[State, dict[str, int]] = {state: {} for state in State}
        for event in events:
            self.apply(event)

    def __getitem__(self, request: str) -> Record:
        return self.records[request]

    def __contains__(self, request: object) -> bool:
        return request in self.records

    def in_state(self, *states: State) -> list[Record]:
        """The records in any of `states`, in the order they became known."""
        places = sorted(p for state in dict.fromkeys(states) for p in self._in[state].values())
        known = self._known
        return [known[p] for p in places]

    def committed_to(self) -> dict[str, list[Record]]:
        """vehicle -> its committed requests."""
        out: dict[str, list[Record]] = {}
        for r in self.in_state(S.COMMITTED):
            out.setdefault(r.vehicle, []).append(r)
        return out

    def _move(self, r: Record, to: State, event: Event) -> None:
        if to not in TRANSITIONS[r.state]:
            raise LedgerError(
                f"request {r.id}: {r.state} -> {to} is not allowed (event {event.kind} "
                f"at t={event.t})"
            )
        self._in[to][r.id] = self._in[r.state].pop(r.id)
        r.state = to

    def apply(self, event: Event) -> None:
        """Apply one event (events that concern no request are ignored)."""
        if isinstance(event, Known):
            if event.request in self.records:
                raise LedgerError(f"request {event.request} made known twice")
            record = Record(event.request, event.t_request, event.origin, event.destination,
                            person=event.request)  # fmt: skip
            self.records[event.request] = record
            self._in[record.state][record.id] = len(self._known)
            self._known.append(record)
            return
        request = getattr(event, "request", None)
        if isinstance(event, Dispatched):
            for rid in event.pickups:
                r = self._record(rid, event)
                self._move(r, S.COMMITTED, event)
                r.vehicle = event.vehicle
            for rid, limit in event.relaxed.items():
                self._record(rid, event).latest_pickup_s = limit
        elif isinstance(event, Joined):
            r = self._record(event.request, event)
            if r.state is S.FUTURE:
                self._move(r, S.WAITING, event)
            elif r.state not in (S.ONBOARD, S.SERVED):  # picked up before it was seen
                raise LedgerError(f"request {r.id} joined the pool while {r.state}")
            r.direct_s, r.plan_direct_s = event.direct_s, event.plan_direct_s
            r.latest_pickup_s = event.latest_pickup_s
        elif isinstance(event, PickedUp):
            r = self._record(event.request, event)
            self._move(r, S.ONBOARD, event)
            r.vehicle, r.t_pickup_s = event.vehicle, event.t
        elif isinstance(event, DroppedOff):
            r = self._record(event.request, event)
            self._move(r, S.SERVED, event)
            r.t_dropoff_s = event.t
        elif isinstance(event, Rejected):
            r = self._record(event.request, event)
            self._move(r, S.REJECTED, event)
            r.reason = event.reason
        elif isinstance(event, Released):
            r = self._record(event.request, event)
            self._move(r, S.WAITING, event)
            r.vehicle, r.reason = "", event.reason
            r.person = event.person or r.person
        elif request is not None and request and request not in self.records:
            raise LedgerError(f"{event.kind} event for unknown request {request}")

    def _record(self, request: str, event: Event) -> Record:
        try:
            return self.records[request]
        except KeyError:
            raise LedgerError(f"{event.kind} event for unknown request {request}") from None
