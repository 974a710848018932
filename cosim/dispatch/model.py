"""What the dispatcher sees and returns: requests, vehicles, stops, plans, snapshots.

Times are seconds on the simulation clock; links are indices into the link
graph. A vehicle's position is the downstream end of its current link, which
it reaches `remaining_s` after the snapshot: every leg of a plan starts there,
as the oracle's distances do.

A request's limits follow DESIGN.md: it must be picked up by `latest_pickup_s`
(request time + max wait) and, once on board, ride at most `max_ride_s`
(direct time + max delay). The cost of serving a passenger is wait + delay,
which is dropoff time - request time - direct time, so a plan's cost is the
sum of its passengers' dropoff times less constants.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

StopKind = Literal["pickup", "dropoff"]


@dataclass(frozen=True)
class Request:
    id: str
    t_request_s: float
    origin: int
    destination: int
    direct_s: float  # origin -> destination at request time
    latest_pickup_s: float
    max_ride_s: float  # direct_s + max delay

    @classmethod
    def make(
        cls, id: str, t_request_s: float, origin: int, destination: int, direct_s: float, *,
        max_wait_s: float, max_delay_s: float,
    ) -> Request:  # fmt: skip
        """A request with the wait and delay limits of the dispatch configuration."""
        return cls(id, t_request_s, origin, destination, direct_s,
                   t_request_s + max_wait_s, direct_s + max_delay_s)  # fmt: skip

    @property
    def latest_dropoff_s(self) -> float:
        """The dropoff deadline if picked up at the last moment."""
        return self.latest_pickup_s + self.max_ride_s

    @property
    def cost_base_s(self) -> float:
        """Dropoff time minus this is the passenger's wait + delay."""
        return self.t_request_s + self.direct_s


@dataclass(frozen=True)
class Onboard:
    """A passenger in the vehicle, picked up at `t_pickup_s`."""

    request: Request
    t_pickup_s: float

    @property
    def deadline_s(self) -> float:
        return self.t_pickup_s + self.request.max_ride_s


@dataclass(frozen=True)
class Stop:
    request_id: str
    kind: StopKind
    link: int
    t_s: float  # planned arrival


@dataclass(frozen=True)
class Vehicle:
    id: str
    link: int
    remaining_s: float  # until the downstream end of `link`
    capacity: int
    onboard: tuple[Onboard, ...] = ()
    # Requests given to this vehicle earlier and not yet picked up that it must keep: SUMO
    # (1.28) cannot take a dispatched reservation back from a taxi. Every plan serves them.
    committed: tuple[Request, ...] = ()
    # How much longer than the link times this vehicle takes: its driver's speed factor f
    # makes free-flow links take 1/f as long. Queues do not care, so only f < 1 counts
    # (1/f on every leg: on the safe side in a queue). At least 1: the onboard searches'
    # cut (`shareability.require_onboard_legs`) bounds the scaled legs by the unscaled.
    slowness: float = 1.0

    @property
    def free_seats(self) -> int:
        return self.capacity - len(self.onboard)


@dataclass(frozen=True)
class Plan:
    """The stops a vehicle is to make, in order, and their cost (wait + delay, seconds)."""

    vehicle_id: str
    stops: tuple[Stop, ...]
    cost_s: float
    pickups: tuple[str, ...] = ()  # requests this plan picks up
    rebalanced: bool = False  # sent by the rebalancing step, not by the ILP
    late: bool = False  # someone on board cannot arrive in time any more; deadlines dropped


@dataclass(frozen=True)
class Snapshot:
    """The fleet and the request pool at one dispatch instant."""

    t_s: float
    vehicles: tuple[Vehicle, ...]
    pool: tuple[Request, ...]  # new requests and those not yet picked up, except committed ones
    # Pool requests an earlier epoch gave to a vehicle, which may still move to another one:
    # request -> vehicle. (Requests that may not move are the vehicles' `committed`.)
    assigned: Mapping[str, str] = field(default_factory=dict)
