"""Plan adherence from hand-made events: the plans kept per request, solo rides, the
driven links and the summary keys, each worked out by hand."""

from __future__ import annotations

import math

import pytest

from cosim.adherence import Adherence, adherence_summary, driven_links, follows
from cosim.events import Dispatched, DroppedOff, Known, PickedUp


def events() -> list:
    """Taxi t0 is planned for a (o1 -> d1) and later re-planned; it carries a alone.
    Taxi t1 carries b and c together for part of the way."""
    return [
        Known(0, "a", 5, "o1", "d1"),
        Known(0, "b", 5, "o2", "d2"),
        Known(0, "c", 5, "o3", "d3"),
        Dispatched(30, "t0", ["a", "a"], ["a"], [100.0, 300.0], route=["x", "o1", "m", "d1"]),
        # re-planned with the same stops, later times: the last plan before the pickup counts
        Dispatched(60, "t0", ["a", "a"], [], [110.0, 320.0], route=["y", "o1", "n", "d1"]),
        Dispatched(
            30,
            "t1",
            ["b", "c", "b", "c"],
            ["b", "c"],
            [50.0, 80.0, 200.0, 260.0],
            route=["o2", "k", "o3", "d2", "d3"],
        ),
        PickedUp(115, "a", "t0", 0.0),
        # after the pickup, only the dropoff is re-planned
        Dispatched(150, "t0", ["a"], [], [330.0], route=["n", "d1"]),
        PickedUp(55, "b", "t1", 0.0),
        PickedUp(90, "c", "t1", 0.0),
        DroppedOff(210, "b", "t1", 0.0),
        DroppedOff(270, "c", "t1", 0.0),
        DroppedOff(350, "a", "t0", 0.0),
        # a repair resends stops with no times: it is not a plan
        Dispatched(200, "t0", ["a"], [], [math.nan], repair="stop_dropped"),
    ]


def test_plans_kept_per_request() -> None:
    adh = Adherence.replay(events())
    a = adh.rides["a"]
    assert (a.first_pickup_s, a.first_dropoff_s) == (100.0, 300.0)
    assert (a.pickup_s, a.dropoff_s, a.ride_s) == (110.0, 330.0, 210.0)
    assert a.path == ["o1", "n", "d1"] and a.solo and a.vehicle == "t0"
    b, c = adh.rides["b"], adh.rides["c"]
    assert b.path == ["o2", "k", "o3", "d2"] and c.path == ["o3", "d2", "d3"]
    assert not b.solo and not c.solo


def test_summary_keys_by_hand() -> None:
    adh = Adherence.replay(events())
    served = {"a": (115.0, 350.0), "b": (55.0, 210.0), "c": (90.0, 270.0)}
    traversals = {"t0": [("y", 60.0, 100.0), ("o1", 100.0, 130.0), ("n", 130.0, 300.0),
                         ("d1", 300.0, 352.0), ("z", 352.0, math.nan)]}  # fmt: skip
    out = adherence_summary(adh, served, traversals)
    assert out["ride_ratio_solo_p50"] == pytest.approx(235 / 210, abs=1e-3)  # a only
    assert out["route_match_share"] == 1.0 and out["solo_rides_planned"] == 1
    # pickup errors |115-110|, |55-50|, |90-80|; dropoff |350-330|, |210-200|, |270-260|
    assert out["plan_error_pickup_p90_s"] == pytest.approx(9.0)
    assert out["plan_error_dropoff_p90_s"] == pytest.approx(18.0)
    detour = {"t0": [("o1", 100.0, 130.0), ("w", 130.0, 300.0), ("d1", 300.0, 352.0)]}
    assert adherence_summary(adh, served, detour)["route_match_share"] == 0.0
    assert adherence_summary(adh, served, None)["route_match_share"] is None


def test_driven_links_and_follows() -> None:
    rows = [("p", 0.0, 10.0), ("o", 10.0, 20.0), ("m", 20.0, 40.0), ("d", 40.0, 60.0),
            ("q", 60.0, math.nan)]  # fmt: skip
    # the pickup a step before the taxi shows on its link, the dropoff a step after it left
    assert driven_links(rows, 9.0, 61.0, "o", "d") == ["o", "m", "d"]
    assert driven_links(rows, 9.0, 61.0, "o", "x") == []
    assert follows(["o", "d"], ["o", "short", "d"])  # a link crossed within a step
    assert not follows(["o", "m", "d"], ["o", "d"])
    assert not follows(["d", "o"], ["o", "d"])
    assert not follows([], ["o"])
