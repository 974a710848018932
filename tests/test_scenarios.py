"""A user's own SUMO scenario as the background: a grid from netgenerate and trips
from randomTrips.py (both from the eclipse-sumo package), through `cosim run`."""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from cosim.config import load_config
from cosim.errors import ConfigError
from cosim.network.netconvert import sumo_binary
from cosim.traffic.background import scan_route_file, user_background
from tests.conftest import run_cli

TRIP_PERIOD_S = 2.0
WINDOW_S = (0.0, 720.0)  # warm-up 120 s, 300 s of requests, 300 s of drain


def _sumo_home() -> Path:
    import sumo

    return Path(sumo.SUMO_HOME)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """grid.net.xml, trips.trips.xml and scenario.sumocfg, as a SUMO user has them."""
    root = tmp_path_factory.mktemp("scenario")
    subprocess.run([str(sumo_binary("netgenerate")), "--grid", "--grid.number", "5",
                    "--grid.length", "200", "--default.speed", "13.9", "--no-turnarounds",
                    "--output-file", str(root / "grid.net.xml")],
                   check=True, capture_output=True)  # fmt: skip
    env = {**os.environ, "SUMO_HOME": str(_sumo_home())}
    subprocess.run([sys.executable, str(_sumo_home() / "tools" / "randomTrips.py"),
                    "-n", str(root / "grid.net.xml"), "-b", str(WINDOW_S[0]),
                    "-e", str(WINDOW_S[1]), "-p", str(TRIP_PERIOD_S), "--seed", "7",
                    "--min-distance", "300", "-o", str(root / "trips.trips.xml")],
                   check=True, capture_output=True, env=env, cwd=root)  # fmt: skip
    (root / "scenario.sumocfg").write_text("""<configuration>
  <input>
    <net-file value="grid.net.xml"/>
    <route-files value="trips.trips.xml"/>
  </input>
</configuration>
""")
    return root


def _trip_ids(path: Path) -> set[str]:
    return set(_departures(path))


def _departures(path: Path) -> dict[str, float]:
    return {e.get("id", ""): float(e.get("depart", "nan"))
            for e in ET.parse(path).getroot().iter("trip")}  # fmt: skip


def test_a_sumocfg_scenario_runs_as_the_background(scenario: Path, tmp_path: Path) -> None:
    """import-net takes the configuration's net and names its routes; cosim run routes
    the trips once (cached), and SUMO drives every one of them beside the fleet."""
    net = tmp_path / "net"
    imported = run_cli("import-net", scenario / "scenario.sumocfg", "--out", net)
    assert imported.returncode == 0, imported.stderr
    trips = scenario / "trips.trips.xml"
    assert f"traffic.route_files={trips.resolve()}" in imported.stdout
    assert json.loads((net / "network.json").read_text())["route_files"] == [str(trips.resolve())]
    n_trips = len(_trip_ids(trips))
    assert n_trips > 0.9 * (WINDOW_S[1] - WINDOW_S[0]) / TRIP_PERIOD_S
    args = ["--set", f"network.path={net}", "--set", f"traffic.route_files={trips}",
            "--set", "traffic.warmup_s=120", "--set", "sim.begin_s=120",
            "--set", "demand.begin_s=120", "--set", "demand.end_s=420",
            "--set", "sim.duration_s=300", "--set", "sim.drain_s=300",
            "--set", "demand.trips_per_hour=2400", "--set", "demand.mod_share=0.05",
            "--set", "fleet.size=4", "--set", "dispatch.policy=reactive",
            "--set", "dispatch.travel_times=dynamic"]  # fmt: skip
    result = run_cli("run", *args, "--out", tmp_path / "run", timeout=600)
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["requests_served"] > 0
    config = load_config(tmp_path / "run" / "config.toml")
    assert config.traffic.background_scale == 1.0  # a user's routes run at their own volume
    # SUMO drives the user's trips, none added; all that left early enough to arrive
    # before the run ended (once every request was decided) did arrive.
    info = ET.parse(tmp_path / "run" / "sumo" / "tripinfo.xml").getroot()
    driven = {e.get("id", ""): float(e.get("arrival", "nan")) for e in info.iter("tripinfo")
              if not e.get("id", "").startswith("taxi")}  # fmt: skip
    assert set(driven) <= _trip_ids(trips)
    run_end_s = 120 + summary["sim_time_s"]
    early = {i for i, t in _departures(trips).items() if t < run_end_s - 240}
    assert len(early) > 100 and early <= set(driven)
    # Half the volume: SUMO's --scale thins the user's trips too.
    half = run_cli("run", *args, "--set", "traffic.background_scale=0.5",
                   "--out", tmp_path / "half", timeout=600)  # fmt: skip
    assert half.returncode == 0, half.stderr
    info = ET.parse(tmp_path / "half" / "sumo" / "tripinfo.xml").getroot()
    n_half = sum(1 for e in info.iter("tripinfo") if not e.get("id", "").startswith("taxi")
                 and float(e.get("depart", "inf")) < run_end_s - 240)  # fmt: skip
    assert 0.3 * len(early) < n_half < 0.7 * len(early)


def test_route_files_are_scanned_and_bad_ones_refused(scenario: Path, tmp_path: Path) -> None:
    trips = scenario / "trips.trips.xml"
    scan = scan_route_file(trips)
    assert scan.unrouted == len(_trip_ids(trips)) and scan.vehicles == 0 and scan.persons == 0
    assert WINDOW_S[0] <= scan.depart_min_s < scan.depart_max_s <= WINDOW_S[1]
    routed = tmp_path / "routed.rou.xml.gz"
    with gzip.open(routed, "wt") as stream:
        stream.write('<routes><vehicle id="v" depart="1:00:00"><route edges="A0A1 A1A2"/>'
                     '</vehicle><flow id="f" begin="0" end="7200" number="3" route="r"/>'
                     "</routes>")  # fmt: skip
    scan = scan_route_file(routed)
    assert (scan.vehicles, scan.unrouted, scan.flows) == (1, 0, 1)
    assert (scan.depart_min_s, scan.depart_max_s) == (0.0, 7200.0)
    net = scenario / "grid.net.xml"
    assert user_background([routed], net, window_s=(100, 200)) == [routed]  # not re-routed
    people = tmp_path / "people.rou.xml"
    people.write_text('<routes><person id="p" depart="0"><walk edges="A0A1"/></person></routes>')
    with pytest.raises(ConfigError, match="persons"):
        user_background([people], net, window_s=WINDOW_S)
    with pytest.raises(ConfigError, match="miss the simulated window"):
        user_background([trips], net, window_s=(5000.0, 6000.0))
    with pytest.raises(ConfigError, match="no such file"):
        user_background([tmp_path / "absent.rou.xml"], net, window_s=WINDOW_S)
    broken = tmp_path / "broken.rou.xml"
    broken.write_text("<routes><trip id='x'")
    with pytest.raises(ConfigError, match="not a SUMO route file"):
        scan_route_file(broken)


def test_a_missing_route_file_is_one_line_and_status_2(small_town: Path, tmp_path: Path) -> None:
    result = run_cli("run", "--set", f"network.path={small_town}",
                     "--set", f"traffic.route_files={tmp_path / 'absent.rou.xml'}",
                     "--out", tmp_path / "run")  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0
    assert "absent.rou.xml: no such file" in result.stderr
    assert "Traceback" not in result.stderr
