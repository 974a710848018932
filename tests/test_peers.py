"""tools/bench_peers.py on the small test town: SUMO's drtOnline gets our scenario (the same
persons and taxi start lanes, in meso) and is scored by our code. Skipped without PuLP."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parents[1] / "tools" / "bench_peers.py"


def bench(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(TOOL), *map(str, args)], capture_output=True,
                          text=True, timeout=300, check=False)  # fmt: skip


def test_drt_online_runs_our_scenario_and_is_scored_by_our_code(
    small_town: Path, tmp_path: Path
) -> None:
    pytest.importorskip("pulp")
    done = bench("--network", small_town, "--fleet", 3, "--minutes", 1.5,
                 "--systems", "reactive,drtOnline", "--out", tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    ours, peer, ratio = (json.loads(x) for x in done.stdout.splitlines())
    assert (ours["system"], peer["system"]) == ("reactive", "drtOnline")
    assert ratio["ratio"] == "reactive / drtOnline"
    assert peer["requests"] == ours["requests"] > 0
    assert peer["served"] + peer["rejected"] + peer["unfinished"] == peer["requests"]
    assert peer["served"] > 0 and peer["km_per_served"] > 0

    runs = tmp_path / "runs"
    with open(runs / "reactive" / "requests.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    asked = {r["request_id"]: (r["origin_link"], r["dest_link"]) for r in rows}
    persons = ET.parse(runs / "drtOnline" / "persons.rou.xml").getroot()
    sent = {p.get("id"): (p[0].get("from"), p[0].get("to")) for p in persons.iter("person")}
    assert sent == {k: v for k, v in asked.items() if v[0] != v[1]}

    def start_lanes(tripinfo: Path) -> dict[str | None, str | None]:
        return {t.get("id"): t.get("departLane")
                for t in ET.parse(tripinfo).getroot().iter("tripinfo")
                if t.get("vType") == "cosim_taxi"}  # fmt: skip

    ours_lanes = start_lanes(runs / "reactive" / "sumo" / "tripinfo.xml")
    assert len(ours_lanes) == 3
    assert start_lanes(runs / "drtOnline" / "sumo" / "tripinfo.xml") == ours_lanes

    # A person drtOnline removed (vehicle="NULL") is a rejected request, not a lost one.
    removed = {p.get("id") for p in ET.parse(runs / "drtOnline" / "sumo" / "personinfo.xml")
               .getroot().iter("personinfo") if p[0].get("vehicle") == "NULL"}  # fmt: skip
    with open(runs / "drtOnline" / "requests.csv", newline="") as stream:
        status = {r["request_id"]: r["status"] for r in csv.DictReader(stream)}
    assert status.keys() == asked.keys()
    assert all(status[p] == "rejected" for p in removed)


def test_a_missing_network_is_one_line_and_exit_2(tmp_path: Path) -> None:
    done = bench("--network", tmp_path / "nowhere.osm", "--out", tmp_path)
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1
    assert "nowhere.osm" in done.stderr and "Traceback" not in done.stderr


def test_without_pulp_drt_online_is_one_line_and_exit_2(tmp_path: Path) -> None:
    (tmp_path / "pulp.py").write_text("raise ImportError('no pulp here')\n")
    done = subprocess.run([sys.executable, str(TOOL), "--out", tmp_path], capture_output=True,
                          text=True, timeout=60, check=False,
                          env={**os.environ, "PYTHONPATH": str(tmp_path)})  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "bench_peers: error: drtOnline needs PuLP, which is not installed: "
        "pip install -e '.[peers]'"
    ]
