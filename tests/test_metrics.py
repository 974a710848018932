"""Metrics as pure functions, on hand-made records."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cosim.metrics import Outcome, Reading, distances_m, summarize
from cosim.traffic.outputs import personinfo_rides as sumo_rides


def outcome(
    rid: str, status: str, t_req: float, pick: float, drop: float, direct: float
) -> Outcome:
    return Outcome(rid, t_req, "a", "b", status, "taxi0" if status == "served" else "", pick, drop,
                   direct)  # fmt: skip


def test_distances_count_empty_stretches_and_used_vehicles() -> None:
    log = {
        # 0-500 m empty, pickup, 500-1500 loaded, dropoff, 1500-1700 empty
        "t0": [Reading(0, 0, 0), Reading(10, 500, 1), Reading(50, 1500, 0), Reading(60, 1700, 0)],
        "t1": [Reading(0, 0, 0), Reading(60, 300, 0)],  # drove 300 m empty, nobody aboard
    }
    total, empty, used = distances_m(log)
    assert (total, empty, used) == (2000, 500 + 200 + 300, 1)


def test_summary_definitions() -> None:
    outcomes = [
        outcome("a", "served", 0, 60, 400, 300),  # wait 60, delay 40: on time
        outcome("b", "served", 0, 130, 500, 300),  # wait 130 > 120: late
        outcome("c", "served", 0, 30, 600, 300),  # delay 270 > 240: late
        outcome("d", "rejected", 0, math.nan, math.nan, 200),
        outcome("e", "unfinished", 0, 50, math.nan, 200),
    ]
    log = {"taxi0": [Reading(0, 0, 0), Reading(10, 1000, 1), Reading(20, 4000, 0)]}
    s = summarize(outcomes, log, max_wait_s=120, max_delay_s=240, dispatch_times_s=[0.1, 0.3],
                  customers_per_vehicle=[1.0, 2.0], fleet_size=2, epochs=2, sim_time_s=60,
                  wall_time_s=1, policy="reactive", travel_times="dynamic", network="n",
                  seed=0)  # fmt: skip
    assert (s["requests_served"], s["requests_rejected"], s["requests_unfinished"]) == (3, 1, 1)
    assert s["ontime_rate"] == pytest.approx(1 / 4)  # of served + rejected
    assert s["ontime_share_of_requests"] == pytest.approx(1 / 5)
    assert s["wait_mean_s"] == pytest.approx((60 + 130 + 30) / 3, abs=1e-3)  # rounded to ms
    assert s["delay_mean_s"] == pytest.approx((40 + 70 + 270) / 3, abs=1e-3)
    assert s["vkt_km"] == 4.0 and s["empty_km"] == 1.0
    assert s["distance_per_served_km"] == pytest.approx(4 / 3, abs=1e-3)
    assert s["customers_per_vehicle_mean"] == 1.5
    assert s["rejected_reasons"] == {"": 1}


def test_sumo_rides_reads_finished_rides_only(tmp_path: Path) -> None:
    path = tmp_path / "personinfo.xml"
    path.write_text(
        "<tripinfos>"
        '<personinfo id="p1" depart="10"><ride vehicle="taxi3" depart="70.00" arrival="130.00"/>'
        "</personinfo>"
        '<personinfo id="p2" depart="20"><ride vehicle="" depart="-1" arrival="-1"/></personinfo>'
        "</tripinfos>"
    )
    assert sumo_rides(path) == {"p1": (70.0, 130.0, "taxi3")}
    assert sumo_rides(tmp_path / "missing.xml") == {}


def test_driven_log_counts_the_links_left_by_each_reading() -> None:
    from cosim.metrics import Reading, distances_m, driven_log

    log = {"t": [Reading(0, 0, 0), Reading(50, 999, 1), Reading(120, 5000, 0),
                 Reading(300, 9999, 0)],
           "idle": [Reading(0, 0, 0), Reading(300, 50, 0)]}  # fmt: skip
    traversals = {"t": [("a", 0, 20), ("b", 20, 50), ("c", 50, 100), ("d", 100, float("nan"))]}
    length_m = {"a": 100.0, "b": 200.0, "c": 300.0, "d": 400.0}
    driven = driven_log(log, traversals, length_m)
    # left by 50 s: a and b (b at 50 s exactly); by 120 s: c too; d never left.
    assert [r.odometer_m for r in driven["t"]] == [0.0, 300.0, 600.0, 600.0]
    assert [r.passengers for r in driven["t"]] == [0, 1, 0, 0]
    assert [r.odometer_m for r in driven["idle"]] == [0.0, 0.0]
    total, empty, used = distances_m(driven)
    assert (total, empty, used) == (600.0, 300.0, 1)


def test_results_pause_the_collector_only_while_they_work(tmp_path: Path) -> None:
    """Replaying and writing results pause Python's cyclic collector, and leave it on
    afterwards, after an error too, and off if it was off."""
    import gc

    from cosim.results import _gc_paused

    seen: list[bool] = []

    @_gc_paused
    def work(fail: bool) -> None:
        seen.append(gc.isenabled())
        if fail:
            raise ValueError("bad input")

    assert gc.isenabled()
    work(False)
    with pytest.raises(ValueError):
        work(True)
    assert seen == [False, False] and gc.isenabled()
    gc.disable()
    try:
        work(False)
        assert not gc.isenabled()
    finally:
        gc.enable()
