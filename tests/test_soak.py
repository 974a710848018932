"""The soak test (tools/soak.py): a few random scenarios through `cosim run` come out
clean, and its checkers catch what they are meant to on hand-made run folders."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOAK_SEED = 22  # four scenarios (reactive and dpgmm, capacity 3-4) in under a minute here


def _load_soak() -> ModuleType:
    spec = importlib.util.spec_from_file_location("soak", ROOT / "tools" / "soak.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["soak"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


soak = _load_soak()

HEADER = (
    "request_id,t_request,origin_link,dest_link,status,vehicle,t_pickup,t_dropoff,"
    "wait_s,delay_s,direct_s"
)


def personinfo(*persons: tuple[str, list[tuple[str, float, float]]]) -> str:
    """A personinfo file: (person, [(vehicle, depart, arrival), ...]) each."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<tripinfos>"]
    for person, rides in persons:
        lines.append(f'    <personinfo id="{person}" depart="0.00">')
        for vehicle, depart, arrival in rides:
            lines.append(
                f'        <ride vehicle="{vehicle}" depart="{depart:.2f}" '
                f'arrival="{arrival:.2f}" arrivalPos="0.00"/>'
            )
        lines.append("    </personinfo>")
    lines.append("</tripinfos>")
    return "\n".join(lines) + "\n"


def jsonl(*events: dict[str, object]) -> str:
    return "".join(json.dumps(e) + "\n" for e in events)


def known(rid: str, t_request: float = 100.0) -> dict[str, object]:
    return {
        "event": "known",
        "t": 0.0,
        "request": rid,
        "t_request": t_request,
        "origin": "a",
        "destination": "b",
    }


def pool(rid: str, latest: float, plan_direct: float = 50.0) -> dict[str, object]:
    return {
        "event": "pool",
        "t": 120.0,
        "request": rid,
        "direct_s": 60.0,
        "plan_direct_s": plan_direct,
        "latest_pickup_s": latest,
    }


def dispatch(
    stops: list[str],
    pickups: list[str],
    planned: list[float],
    *,
    t: float = 120.0,
    relaxed: dict[str, float] | None = None,
    repair: str = "",
) -> dict[str, object]:
    return {
        "event": "dispatch",
        "t": t,
        "vehicle": "taxi0",
        "stops": stops,
        "pickups": pickups,
        "planned_s": planned,
        "rebalanced": bool(relaxed),
        "relaxed": relaxed or {},
        "repair": repair,
    }


def make_run(
    folder: Path,
    *,
    rows: list[str],
    events: str,
    rides: str,
    capacity: int = 2,
    summary: dict[str, object] | None = None,
) -> Path:
    """A run folder as `cosim run` leaves it."""
    (folder / "sumo").mkdir(parents=True)
    (folder / "requests.csv").write_text("\n".join([HEADER, *rows]) + "\n")
    (folder / "events.jsonl").write_text(events)
    (folder / "sumo" / "personinfo.xml").write_text(rides)
    (folder / "config.toml").write_text(
        f"[fleet]\ncapacity = {capacity}\n\n[dispatch]\nmax_delay_s = 240.0\n"
    )
    statuses = [r.split(",")[4] for r in rows]
    counts = {s: statuses.count(s) for s in ("served", "rejected", "unfinished")}
    base = {"status": "complete", "requests_total": len(rows), "faults": {}}
    base |= {f"requests_{s}": n for s, n in counts.items()}
    (folder / "summary.json").write_text(json.dumps(base | (summary or {})))
    return folder


def good_run(folder: Path) -> Path:
    """Two requests shared by one taxi and one rejected; all consistent."""
    return make_run(
        folder,
        rows=[
            "r1,100.00,a,b,served,taxi0,130.00,200.00,30.00,10.00,60.00",
            "r2,110.00,a,b,served,taxi0,140.00,210.00,30.00,10.00,60.00",
            "r3,115.00,a,b,rejected,,,,,,60.00",
        ],
        events=jsonl(
            known("r1", 100.0),
            known("r2", 110.0),
            known("r3", 115.0),
            pool("r1", 220.0),
            pool("r2", 230.0),
            dispatch(["r1", "r2", "r1", "r2"], ["r1", "r2"], [135.0, 145.0, 195.0, 205.0]),
            {"event": "pickup", "t": 130.0, "request": "r1", "vehicle": "taxi0", "odometer_m": 0.0},
            {"event": "pickup", "t": 140.0, "request": "r2", "vehicle": "taxi0", "odometer_m": 0.0},
            {"event": "reject", "t": 150.0, "request": "r3", "reason": "too far"},
        ),
        rides=personinfo(
            ("r1", [("taxi0", 130.0, 200.0)]),
            ("r2", [("taxi0", 140.0, 210.0)]),
            ("r3", [("NULL", -1, -1)]),
        ),
    )


def test_a_consistent_run_passes(tmp_path: Path) -> None:
    verdict, summary = soak.check_run(good_run(tmp_path / "run"), 0)
    assert verdict.problems == {} and verdict.lost == []
    assert verdict.requests == 3 and verdict.rides_unmatched == 0
    assert summary is not None and summary["status"] == "complete"


def test_a_request_missing_from_requests_csv_is_lost(tmp_path: Path) -> None:
    run = good_run(tmp_path / "run")
    lines = (run / "requests.csv").read_text().splitlines()
    (run / "requests.csv").write_text("\n".join(lines[:-1]) + "\n")  # r3 is gone
    verdict, _ = soak.check_run(run, 0)
    assert verdict.lost == ["r3"]
    assert "accounting" in verdict.failed


def test_a_request_without_a_status_is_lost(tmp_path: Path) -> None:
    run = good_run(tmp_path / "run")
    text = (run / "requests.csv").read_text().replace("r3,115.00,a,b,rejected", "r3,115.00,a,b,")
    (run / "requests.csv").write_text(text)
    verdict, _ = soak.check_run(run, 0)
    assert verdict.lost == ["r3"]


def test_counts_that_do_not_add_up_fail(tmp_path: Path) -> None:
    run = good_run(tmp_path / "run")
    summary = json.loads((run / "summary.json").read_text())
    (run / "summary.json").write_text(json.dumps(summary | {"requests_served": 1}))
    verdict, _ = soak.check_run(run, 0)
    assert verdict.failed == ["accounting"] and verdict.lost == []


def test_a_taxi_over_capacity_is_flagged() -> None:
    rides = [
        soak.Ride("r1", "taxi0", 10.0, 50.0),
        soak.Ride("r2", "taxi0", 20.0, 60.0),
        soak.Ride("r3", "taxi0", 30.0, 70.0),
        soak.Ride("r4", "taxi1", 30.0, 70.0),
    ]
    verdict = soak.Verdict()
    soak.check_capacity(verdict, rides, 2)
    assert verdict.problems["capacity"] == ["taxi0 carries 3 > 2 at t=30"]
    verdict = soak.Verdict()
    soak.check_capacity(verdict, rides, 3)
    assert verdict.problems == {}


def test_capacity_counts_dropoffs_first_and_open_rides_to_the_end() -> None:
    # A dropoff and a pickup in the same step leave the taxi at capacity.
    rides = [soak.Ride("r1", "taxi0", 10.0, 50.0), soak.Ride("r2", "taxi0", 50.0, 90.0)]
    verdict = soak.Verdict()
    soak.check_capacity(verdict, rides, 1)
    assert verdict.problems == {}
    # SUMO may record the boarding a step before the arrival it replaces: still one seat.
    soak.check_capacity(verdict, [soak.Ride("r1", "taxi0", 10.0, 51.0),
                                  soak.Ride("r2", "taxi0", 50.0, 90.0)], 1)  # fmt: skip
    assert verdict.problems == {}
    # Two steps apart, both were on board.
    soak.check_capacity(verdict, [soak.Ride("r1", "taxi0", 10.0, 52.0),
                                  soak.Ride("r2", "taxi0", 50.0, 90.0)], 1)  # fmt: skip
    assert verdict.problems["capacity"] == ["taxi0 carries 2 > 1 at t=50"]
    verdict = soak.Verdict()
    # A rider still on board at the end (arrival -1 in personinfo) keeps the seat.
    rides = [soak.Ride("r1", "taxi0", 10.0, float("inf")), soak.Ride("r2", "taxi0", 500.0, 600.0)]
    soak.check_capacity(verdict, rides, 1)
    assert "capacity" in verdict.failed


def test_personinfo_over_capacity_fails_the_run(tmp_path: Path) -> None:
    run = good_run(tmp_path / "run")
    (run / "config.toml").write_text("[fleet]\ncapacity = 1\n")
    verdict, _ = soak.check_run(run, 0)
    assert verdict.failed == ["capacity"]


def test_unfinished_rides_are_read(tmp_path: Path) -> None:
    path = tmp_path / "personinfo.xml"
    path.write_text(personinfo(("r1", [("taxi0", 10.0, -1.0)]), ("r2", [("NULL", -1.0, -1.0)])))
    rides, persons = soak.read_rides(path)
    assert rides == [soak.Ride("r1", "taxi0", 10.0, float("inf"))]
    assert persons == ["r1", "r2"]


def test_a_personinfo_cut_short_gives_the_rides_before_the_cut(tmp_path: Path) -> None:
    path = tmp_path / "personinfo.xml"
    text = personinfo(("r1", [("taxi0", 10.0, 20.0)]), ("r2", [("taxi0", 30.0, 40.0)]))
    path.write_text(text[: text.index('<personinfo id="r2"') + 25])
    rides, _ = soak.read_rides(path)
    assert [r.person for r in rides] == ["r1"]


def test_picked_up_twice_is_flagged() -> None:
    pickup = {"event": "pickup", "t": 1.0, "request": "r1", "vehicle": "taxi0"}
    verdict = soak.Verdict()
    soak.check_single_pickup(verdict, [pickup, pickup | {"vehicle": "taxi1"}], [], [])
    assert verdict.failed == ["single_pickup"]
    verdict = soak.Verdict()
    rides = [soak.Ride("r1", "taxi0", 1.0, 2.0), soak.Ride("r1", "taxi1", 3.0, 4.0)]
    soak.check_single_pickup(verdict, [pickup], rides, ["r1"])
    assert verdict.problems["single_pickup"] == ["more than one ride in personinfo: ['r1']"]


def test_times_that_are_not_sumos_are_flagged(tmp_path: Path) -> None:
    run = good_run(tmp_path / "run")
    text = (run / "requests.csv").read_text()
    (run / "requests.csv").write_text(text.replace("130.00,200.00,30.00", "131.00,200.00,31.00"))
    verdict, _ = soak.check_run(run, 0)
    assert verdict.failed == ["times"]
    assert "personinfo taxi0 130-200" in verdict.problems["times"][0]


def test_a_wait_that_is_not_pickup_minus_request_is_flagged(tmp_path: Path) -> None:
    run = good_run(tmp_path / "run")
    text = (run / "requests.csv").read_text()
    (run / "requests.csv").write_text(text.replace("130.00,200.00,30.00", "130.00,200.00,29.00"))
    verdict, _ = soak.check_run(run, 0)
    assert verdict.problems["times"] == ["r1: wait_s 29.00 != pickup 130.00 - request 100.00"]


def test_served_rows_missing_from_personinfo_are_counted_not_failed(tmp_path: Path) -> None:
    run = good_run(tmp_path / "run")
    (run / "sumo" / "personinfo.xml").write_text(personinfo(("r2", [("taxi0", 140.0, 210.0)])))
    verdict, _ = soak.check_run(run, 0)
    assert verdict.problems == {} and verdict.rides_unmatched == 1


def test_a_re_added_person_is_matched_through_the_release_event() -> None:
    events = [
        known("r1"),
        {"event": "release", "t": 5.0, "request": "r1", "reason": "x", "person": "r1#1"},
    ]
    row = "r1,100.00,a,b,served,taxi0,130.00,200.00,30.00,10.00,60.00"
    rows = [dict(zip(HEADER.split(","), row.split(","), strict=True))]
    verdict = soak.Verdict()
    rides = [soak.Ride("r1#1", "taxi0", 130.0, 200.0)]
    soak.check_times(verdict, rows, rides, soak.person_of(events))
    assert verdict.problems == {} and verdict.rides_unmatched == 0


def test_a_plan_past_the_pickup_limit_is_flagged() -> None:
    verdict = soak.Verdict()
    events = [pool("r1", 150.0), dispatch(["r1", "r1"], ["r1"], [151.5, 200.0])]
    soak.check_plans(verdict, events, 240.0)
    assert verdict.problems["plans"] == [
        "taxi0 at t=120.0: r1 planned pickup 151.5 after its limit 150.0"
    ]
    verdict = soak.Verdict()  # within a second of rounding
    soak.check_plans(
        verdict, [pool("r1", 150.0), dispatch(["r1", "r1"], ["r1"], [150.9, 200.0])], 240.0
    )
    assert verdict.problems == {}


def test_a_relaxed_limit_counts_and_stays_with_the_request() -> None:
    events = [
        pool("r1", 150.0),
        dispatch(["r1", "r1"], ["r1"], [300.0, 350.0], relaxed={"r1": 400.0}),
        {"event": "release", "t": 200.0, "request": "r1", "reason": "its taxi left"},
        dispatch(["r1", "r1"], ["r1"], [390.0, 440.0], t=210.0),  # still the relaxed limit
    ]
    verdict = soak.Verdict()
    soak.check_plans(verdict, events, 240.0)
    assert verdict.problems == {}
    events[-1] = dispatch(["r1", "r1"], ["r1"], [410.0, 440.0], t=210.0)
    soak.check_plans(verdict, events, 240.0)
    assert verdict.failed == ["plans"]


def test_plans_ride_limits_and_order_are_checked() -> None:
    verdict = soak.Verdict()  # a ride of 300 s against 50 + 240 s allowed
    soak.check_plans(
        verdict, [pool("r1", 150.0), dispatch(["r1", "r1"], ["r1"], [140.0, 440.0])], 240.0
    )
    assert "planned ride 300.0 s over its limit 290.0 s" in verdict.problems["plans"][0]
    verdict = soak.Verdict()  # times that go back; a stop list that does not fit
    events = [
        pool("r1", 150.0),
        pool("r2", 150.0),
        dispatch(["r1", "r2", "r1", "r2"], ["r1", "r2"], [140.0, 130.0, 180.0, 190.0]),
        dispatch(["r1", "r1"], ["r1"], [140.0]),
    ]
    soak.check_plans(verdict, events, 240.0)
    assert len(verdict.problems["plans"]) == 2


def test_repairs_and_plans_without_new_pickups_are_not_held_to_limits() -> None:
    verdict = soak.Verdict()
    events = [
        pool("r1", 150.0),
        dispatch(["r1", "r1"], [], [float("nan")] * 2),
        dispatch(["r1", "r1"], ["r1"], [None, None], repair="stop_missed"),
    ]
    soak.check_plans(verdict, events, 240.0)
    assert verdict.problems == {}


@pytest.mark.parametrize(
    ("exit_status", "status", "failed"),
    [
        (0, "complete", []),
        (3, "crashed", []),
        (3, "complete", ["status"]),
        (0, "crashed", ["status"]),
        (1, "complete", ["status"]),
        (143, "interrupted", ["status"]),
    ],
)
def test_exit_status_and_summary_status(
    tmp_path: Path, exit_status: int, status: str, failed: list[str]
) -> None:
    run = good_run(tmp_path / "run")
    summary = json.loads((run / "summary.json").read_text())
    (run / "summary.json").write_text(json.dumps(summary | {"status": status}))
    verdict, _ = soak.check_run(run, exit_status)
    assert verdict.failed == failed


def test_a_missing_summary_fails(tmp_path: Path) -> None:
    run = good_run(tmp_path / "run")
    (run / "summary.json").unlink()
    verdict, summary = soak.check_run(run, 0)
    assert summary is None and verdict.failed == ["status"]


def test_events_cut_short_by_a_crash_are_read(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    path.write_text(jsonl(known("r1"), known("r2")) + '{"event":"kno')
    assert [e["request"] for e in soak.read_events(path)] == ["r1", "r2"]
    path.write_text('{"event":"kno\n' + jsonl(known("r1")))
    with pytest.raises(ValueError, match="line 1"):
        soak.read_events(path)


def test_sumo_errors_are_found_inside_progress_bar_lines() -> None:
    stderr = (
        "run reactive:  70%|███ | 210.0/300.0 [00:03<00:01]Error: Vehicle 'taxi1' could "
        "not assign stop 'lane:B1C1_0 pos:5.00'.\r\nrun reactive:  80%|████\nError: x.\n"
    )
    assert soak.sumo_errors(stderr) == [
        "Error: Vehicle 'taxi1' could not assign stop 'lane:B1C1_0 pos:5.00'.",
        "Error: x.",
    ]


def test_scenarios_are_reproducible_and_valid() -> None:
    seen = set()
    for seed in range(40):
        s = soak.draw_scenario(seed)
        assert s == soak.draw_scenario(seed)
        seen.add(s.shape)
        sets = dict(item.split("=", 1) for item in soak.run_settings(s, Path("net"), 5.0))
        assert 5 <= int(sets["fleet.size"]) <= 300
        assert 0 < float(sets["demand.mod_share"]) <= 1
        assert float(sets["sim.begin_s"]) >= 61200 + float(sets["traffic.warmup_s"])
        assert float(sets["sim.duration_s"]) > float(sets["dispatch.epoch_s"])
    assert seen == {"grid", "rand", "spider"}


def test_soak_runs_clean(tmp_path: Path) -> None:
    """A few random scenarios through `cosim run`: no crash, lost request or failed check."""
    done = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tools" / "soak.py"),
            "--scenarios",
            "4",
            "--seed",
            str(SOAK_SEED),
            "--out",
            str(tmp_path / "soak"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        cwd=ROOT,
    )
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1, done.stdout + done.stderr[-2000:]
    line = json.loads(lines[0])
    assert line["scenarios"] == 4
    assert line["requests"] > 0
    assert (line["crashes"], line["lost_requests"], line["failed_checks"]) == (0, 0, 0), line
    assert done.returncode == 0
