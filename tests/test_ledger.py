"""The event log and the request ledger, without SUMO."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cosim.events import (
    Dispatched,
    DroppedOff,
    Ended,
    EpochDone,
    EventLog,
    Fault,
    Joined,
    Known,
    Odometers,
    PickedUp,
    Rejected,
    Released,
    Started,
    from_json,
    read_events,
    to_json,
)
from cosim.ledger import TRANSITIONS, Ledger, LedgerError, State
from cosim.metrics import RunEvents, outcomes, summarize_run

START = Started(0.0, 0.0, 600.0, 30.0, 2, 4, "reactive", "dynamic", "net", 0)


def known(rid: str, t: float = 10.0) -> Known:
    return Known(0.0, rid, t, "a", "b")


def test_every_kind_round_trips_through_json_with_nan_kept() -> None:
    events = [
        START, known("r1"), Joined(30.0, "r1", 100.0, math.nan, 130.0),
        Dispatched(30.0, "t0", ["r1", "r1"], ["r1"], [40.0, math.nan], relaxed={"r1": 150.0}),
        PickedUp(41.0, "r1", "t0", 12.5), DroppedOff(90.0, "r1", "t0", math.nan),
        Rejected(30.0, "r2", "why"), Released(60.0, "r3", "taxi left", "r3#1"),
        Fault(60.0, "vehicle_lost", vehicle="t1"), EpochDone(30.0, 1, 2, ilp_status="optimal"),
        Odometers(600.0, {"t0": (10.0, 1)}), Ended(600.0, "complete", 1.5),
    ]  # fmt: skip
    for e in events:
        back = from_json(to_json(e))
        assert type(back) is type(e)
        for name, value in vars(e).items():
            got = getattr(back, name)
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(got)
            elif name == "planned_s":
                assert [x if x == x else None for x in got] == [
                    x if x == x else None for x in value
                ]
            elif name == "taxis":
                assert {k: tuple(v) for k, v in got.items()} == value
            else:
                assert got == value


def test_a_log_cut_mid_line_reads_up_to_the_cut(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    with EventLog(path) as log:
        log.write(START)
        log.write(known("r1"))
    with open(path, "a") as stream:
        stream.write('{"event":"known","t":0,"requ')  # the process died mid-write
    assert [e.kind for e in read_events(path)] == ["started", "known"]
    path.write_text(path.read_text().replace('"known"', '"nonsense"', 1))
    with pytest.raises(ValueError, match="line 2"):
        list(read_events(path))


def test_a_served_request_goes_through_every_state() -> None:
    ledger = Ledger([known("r1")])
    assert ledger["r1"].state is State.FUTURE
    ledger.apply(Joined(30.0, "r1", 100.0, 90.0, 130.0))
    ledger.apply(Dispatched(30.0, "t0", ["r1", "r1"], ["r1"], [40.0, 140.0]))
    assert (ledger["r1"].state, ledger["r1"].vehicle) == (State.COMMITTED, "t0")
    ledger.apply(Released(60.0, "r1", "its taxi left", "r1#1"))
    assert (ledger["r1"].state, ledger["r1"].vehicle, ledger["r1"].person) == (
        State.WAITING, "", "r1#1")  # fmt: skip
    ledger.apply(PickedUp(70.0, "r1", "t1", 0.0))
    ledger.apply(DroppedOff(170.0, "r1", "t1", 900.0))
    assert ledger["r1"].state is State.SERVED and ledger["r1"].t_pickup_s == 70.0


@pytest.mark.parametrize(
    ("history", "illegal"),
    [
        ([], DroppedOff(5.0, "r1", "t0", 0.0)),  # future -> served
        ([Rejected(1.0, "r1", "x")], Joined(2.0, "r1", 1.0, 1.0, 1.0)),  # rejected is final
        ([PickedUp(1.0, "r1", "t0", 0.0)], PickedUp(2.0, "r1", "t1", 0.0)),  # twice
        ([Joined(1.0, "r1", 1.0, 1.0, 1.0)], Released(2.0, "r1", "x")),  # never committed
        ([], Rejected(1.0, "nobody", "x")),  # unknown request
    ],
)
def test_illegal_transitions_are_errors(history: list, illegal: object) -> None:
    ledger = Ledger([known("r1"), *history])
    with pytest.raises(LedgerError):
        ledger.apply(illegal)  # type: ignore[arg-type]


def test_a_request_is_made_known_once() -> None:
    with pytest.raises(LedgerError, match="twice"):
        Ledger([known("r1"), known("r1")])


def test_terminal_states_stay_terminal_and_every_other_can_still_end() -> None:
    for s in (State.SERVED, State.REJECTED):
        assert not TRANSITIONS[s]
    for s in set(State) - {State.SERVED, State.REJECTED}:
        assert State.REJECTED in TRANSITIONS[s]  # a request can always be given up on


def test_every_request_gets_one_status_whatever_the_run_became() -> None:
    events = [START, known("r1"), known("r2"), known("r3"), known("r4", 500.0),
              Joined(30.0, "r1", 100.0, 90.0, 130.0), Joined(30.0, "r2", 50.0, 50.0, 130.0),
              Joined(30.0, "r3", 50.0, 50.0, 130.0),
              Dispatched(30.0, "t0", ["r1", "r2", "r1", "r2"], ["r1", "r2"], [1.0] * 4),
              PickedUp(40.0, "r1", "t0", 100.0), DroppedOff(160.0, "r1", "t0", 1100.0),
              PickedUp(50.0, "r2", "t0", 200.0), Rejected(60.0, "r3", "too far")]  # fmt: skip
    run = RunEvents.replay(events)
    for status in ("complete", "interrupted", "crashed"):
        results, summary = summarize_run(run, status=status, max_wait_s=120, max_delay_s=240,
                                         wall_time_s=1.0)  # fmt: skip
        by_id = {o.request_id: o for o in results}
        assert [by_id[r].status for r in ("r1", "r2", "r3", "r4")] == [
            "served", "unfinished", "rejected", "unfinished"]  # fmt: skip
        assert summary["status"] == status and summary["requests_total"] == 4
        assert by_id["r2"].reason.startswith("on board")
    crashed = {o.request_id: o.reason for o in outcomes(run.ledger, status="crashed")}
    assert crashed["r4"] == "its request time was not reached when SUMO crashed"
    rides = {"r1": (41.0, 161.0, "t0")}  # SUMO's own record wins for finished rides
    served = outcomes(run.ledger, rides=rides)[0]
    assert (served.t_pickup, served.t_dropoff) == (41.0, 161.0)


@pytest.mark.parametrize("seed", range(4))
def test_listing_by_state_is_a_pass_over_every_record(seed: int) -> None:
    """Requests moved at random along the allowed transitions, some of them refused
    (illegal): each state's listing, and any mix of states, is the records in those
    states in the order they became known, as a pass over all of them finds them."""
    import contextlib
    import itertools

    import numpy as np

    rng = np.random.default_rng(seed)
    ledger = Ledger()

    def step(rid: str, to: State) -> object:
        back = ledger[rid].state is State.COMMITTED  # to the pool again
        return {
            State.WAITING: Released(1.0, rid, "x") if back else Joined(1.0, rid, 1.0, 1.0, 1.0),
            State.COMMITTED: Dispatched(1.0, f"t{rng.integers(3)}", [rid], [rid], [1.0]),
            State.ONBOARD: PickedUp(1.0, rid, "t0", 0.0),
            State.SERVED: DroppedOff(1.0, rid, "t0", 0.0),
            State.REJECTED: Rejected(1.0, rid, "x"),
        }[to]

    ids: list[str] = []
    for k in range(600):
        if k < 30 or rng.random() < 0.2:
            ids.append(f"r{k}")
            ledger.apply(known(ids[-1]))
            continue
        rid = ids[rng.integers(len(ids))]
        to = State(rng.choice([s.value for s in State if s is not State.FUTURE]))
        with contextlib.suppress(LedgerError):  # an illegal move changes nothing
            ledger.apply(step(rid, to))
        everyone = list(ledger.records.values())
        for n in (1, 2, 3):
            for states in itertools.combinations(State, n):
                assert ledger.in_state(*states) == [r for r in everyone if r.state in states]
        committed: dict[str, list] = {}
        for r in everyone:
            if r.state is State.COMMITTED:
                committed.setdefault(r.vehicle, []).append(r)
        assert ledger.committed_to() == committed
    assert len({r.state for r in ledger.records.values()}) == len(State)
