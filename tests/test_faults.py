"""Faults in the loop, each with the real SUMO on the test town: a refused dispatch, a
taxi removed mid-run, a link closed under waiting customers, and the ILP out of time.
The run completes, every request ends in one status with its reason, and each fault is
counted in summary.json."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path

import libsumo

from cosim.ledger import State
from cosim.results import write_results
from cosim.simulation import LOST_ON_BOARD, TAXI_LEFT, EpochLoop
from cosim.traffic.sumo import SumoKernel
from tests.test_cosim import town_config

Inject = Callable[[SumoKernel, int, float], None]


def run_loop(
    config, out: Path, inject: Inject | None = None, *,
    setup: Callable[[EpochLoop], None] | None = None,
) -> tuple[EpochLoop, dict]:  # fmt: skip
    """The loop in this process (so a test can reach into SUMO), then the outputs."""
    loop = EpochLoop(config, out, progress=False)
    loop.inject = inject
    if setup is not None:
        setup(loop)
    assert loop.run() == "complete"
    _, summary = write_results(out, status="complete", max_wait_s=config.dispatch.max_wait_s,
                               max_delay_s=config.dispatch.max_delay_s, wall_time_s=0.0,
                               figures=False)  # fmt: skip
    return loop, summary


def accounted(out: Path, summary: dict) -> list[dict[str, str]]:
    with open(out / "requests.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    known = [json.loads(line)["request"] for line in (out / "events.jsonl").open()
             if '"event":"known"' in line]  # fmt: skip
    assert sorted(r["request_id"] for r in rows) == sorted(known)
    assert len(rows) == summary["requests_total"]
    assert (summary["requests_served"] + summary["requests_rejected"]
            + summary["requests_unfinished"]) == summary["requests_total"]  # fmt: skip
    for r in rows:
        assert r["status"] in ("served", "rejected", "unfinished")
    reasons = summary["rejected_reasons"] | summary["unfinished_reasons"]
    assert "" not in reasons  # every request that was not served says why
    return rows


def test_a_taxi_removed_mid_run(small_town: Path, tmp_path: Path) -> None:
    removed: list[tuple[str, list[str]]] = []
    loop_ref: list[EpochLoop] = []

    def remove_a_busy_taxi(kernel: SumoKernel, epoch: int, t_s: float) -> None:
        if removed or epoch < 4:
            return
        for taxi in sorted(kernel.fleet):
            owed = [r.id for r in loop_ref[0].ledger.in_state(State.COMMITTED, State.ONBOARD)
                    if r.vehicle == taxi]  # fmt: skip
            if owed:
                libsumo.vehicle.remove(taxi)
                removed.append((taxi, owed))
                return

    loop_, summary = run_loop(town_config(small_town), tmp_path, remove_a_busy_taxi,
                              setup=loop_ref.append)  # fmt: skip
    assert removed, "no taxi had customers to lose"
    taxi, owed = removed[0]
    assert summary["faults"]["vehicle_lost"] == 1
    rows = {r["request_id"]: r for r in accounted(tmp_path, summary)}
    for rid in owed:
        record = loop_.ledger[rid]
        if record.reason == LOST_ON_BOARD:
            assert rows[rid]["status"] == "rejected"
        else:  # back in the pool, and then served by another taxi or left waiting
            assert record.reason == TAXI_LEFT
            assert rows[rid]["vehicle"] != taxi


def test_a_refused_dispatch_keeps_its_requests_in_the_pool(
    small_town: Path, tmp_path: Path
) -> None:
    refused: list[str] = []

    def refuse_the_next_dispatch(kernel: SumoKernel, epoch: int, t_s: float) -> None:
        if epoch != 3:
            return
        real = kernel.dispatch

        def once(taxi: str, reservations: list[str]) -> str | None:
            if not refused:
                refused.append(taxi)
                # SUMO itself refuses: a reservation it does not know
                return real(taxi, [*reservations, "no-such-reservation"])
            return real(taxi, reservations)

        kernel.dispatch = once  # type: ignore[method-assign]

    _, summary = run_loop(town_config(small_town), tmp_path, refuse_the_next_dispatch)
    assert refused and summary["faults"]["dispatch_refused"] >= 1
    accounted(tmp_path, summary)
    assert summary["requests_served"] > 0


def test_a_link_closed_under_waiting_customers(small_town: Path, tmp_path: Path) -> None:
    closed: list[str] = []

    def close_a_destination(kernel: SumoKernel, epoch: int, t_s: float) -> None:
        if closed or epoch < 3:
            return
        for r in loop_ref[0].ledger.in_state(State.WAITING, State.COMMITTED):
            edge = r.destination
            for i in range(libsumo.edge.getLaneNumber(edge)):
                libsumo.lane.setDisallowed(f"{edge}_{i}", ["passenger"])
            closed.append(edge)
            return

    loop_ref: list[EpochLoop] = []
    _, summary = run_loop(town_config(small_town), tmp_path, close_a_destination,
                          setup=loop_ref.append)  # fmt: skip
    assert closed
    accounted(tmp_path, summary)


def test_the_ilp_out_of_time_falls_back_and_says_so(small_town: Path, tmp_path: Path) -> None:
    config = town_config(small_town, **{"dispatch.ilp_time_limit_s": 1e-9, "fleet.size": 6})
    _, summary = run_loop(config, tmp_path)
    with open(tmp_path / "epochs.csv", newline="") as stream:
        statuses = [row["ilp_status"] for row in csv.DictReader(stream)]
    fell_back = [s for s in statuses if s != "optimal"]
    assert fell_back and all("time limit" in s for s in fell_back)
    assert summary["faults"]["ilp_fallback"] == len(fell_back)
    accounted(tmp_path, summary)
