"""The committed Ann Arbor-style network: reproducible, and has what the default scenario needs."""

from __future__ import annotations

import csv
import gzip
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import sumolib

from cosim.graph import LinkGraph, load_link_graph
from cosim.network import annarbor
from cosim.network.netconvert import sumo_binary

NETWORK = Path(__file__).resolve().parents[1] / "networks" / "annarbor"
NET = NETWORK / "network.net.xml.gz"


@pytest.fixture(scope="module")
def graph() -> LinkGraph:
    return load_link_graph(NET)


@pytest.fixture(scope="module")
def net() -> sumolib.net.Net:
    return sumolib.net.readNet(str(NET))


@pytest.fixture(scope="module")
def rebuilt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("annarbor_seed1")
    annarbor.generate(out, seed=1)
    return out


def _net_text(path: Path) -> str:
    with gzip.open(path, "rt") as stream:
        return stream.read()


def test_committed_network_is_what_seed_1_builds(rebuilt: Path) -> None:
    assert (rebuilt / "network.net.xml.gz").read_bytes() == NET.read_bytes()
    assert (rebuilt / "locations.csv").read_text() == (NETWORK / "locations.csv").read_text()


def test_another_seed_gives_another_network(rebuilt: Path, tmp_path: Path) -> None:
    annarbor.generate(tmp_path, seed=2)
    assert _net_text(tmp_path / "network.net.xml.gz") != _net_text(rebuilt / "network.net.xml.gz")


def test_size_and_extent(graph: LinkGraph) -> None:
    assert graph.n_links >= 3000
    x0, y0, x1, y1 = graph.conv_boundary
    assert 9000 <= x1 - x0 <= 11000 and 9000 <= y1 - y0 <= 11000
    assert graph.orig_boundary is not None and graph.proj_parameter.startswith("+proj=tmerc")


def _by_type(graph: LinkGraph, road_type: str) -> np.ndarray:
    return np.array([t == road_type for t in graph.road_type])


def test_road_classes(graph: LinkGraph) -> None:
    freeway = _by_type(graph, "freeway")
    assert freeway.sum() > 0 and _by_type(graph, "ramp").sum() >= 8
    assert set(graph.lanes[freeway]) <= {2, 3} and 3 in set(graph.lanes[freeway])
    assert np.all(np.abs(graph.speed_limit_mps[freeway] - 30.0) < 2.0)
    arterial = _by_type(graph, "arterial")
    assert np.all(graph.lanes[arterial] >= 2)
    assert np.all((graph.speed_limit_mps[arterial] >= 15) & (graph.speed_limit_mps[arterial] <= 20))
    for minor in ("collector", "local"):
        mask = _by_type(graph, minor)
        assert mask.sum() > 0
        assert np.all(graph.lanes[mask] == 1)
        assert np.all(np.abs(graph.speed_limit_mps[mask] - 11.0) < 1.0)


def test_downtown_streets_are_one_way(net: sumolib.net.Net) -> None:
    downtown = [e for e in net.getEdges() if e.getType() == "downtown"]
    assert len(downtown) >= 40
    pairs = {(e.getFromNode().getID(), e.getToNode().getID()) for e in net.getEdges()}
    for edge in downtown:
        assert (edge.getToNode().getID(), edge.getFromNode().getID()) not in pairs


def test_traffic_lights_where_arterials_cross(net: sumolib.net.Net) -> None:
    crossings = 0
    for node in net.getNodes():
        names = {
            e.getName()
            for e in node.getIncoming() + node.getOutgoing()
            if e.getType() == "arterial"
        }
        if len(names) >= 2:
            crossings += 1
            assert node.getType() == "traffic_light", node.getID()
    assert crossings >= 15


def test_only_bridges_cross_the_river(net: sumolib.net.Net) -> None:
    crossing = {
        e.getName()
        for e in net.getEdges()
        if annarbor._crosses(np.array(e.getShape()), annarbor.RIVER)
    }
    bridges = {name for name, (_, bridge) in annarbor.ARTERIALS.items() if bridge}
    surface = crossing - {n for n in crossing if n.startswith(("US-23", "M-14", "I-94"))}
    assert surface == bridges
    assert 2 <= len(bridges) <= 4


def test_river_makes_network_and_straight_distance_disagree(graph: LinkGraph) -> None:
    detour = annarbor.river_detour(graph, pairs=50_000)
    near = detour["300-1000 m"]
    assert near["across"] > 1.5 * near["same_side"]


def test_locations_of_interest(graph: LinkGraph) -> None:
    with open(NETWORK / "locations.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    kinds = {r["kind"] for r in rows}
    assert {"downtown", "campus", "medical", "mall", "residential", "offices"} <= kinds
    assert sum(float(r["weight"]) for r in rows) == pytest.approx(1.0, abs=1e-3)
    mid = graph.midpoints_m
    for r in rows:
        gap = np.hypot(mid[:, 0] - float(r["x_m"]), mid[:, 1] - float(r["y_m"])).min()
        assert gap < 300, r["name"]


def test_sumo_meso_loads_the_network(tmp_path: Path) -> None:
    result = subprocess.run(
        [str(sumo_binary("sumo")), "-n", str(NET), "--mesosim", "--end", "10", "--no-step-log"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert not re.search(r"^Error", result.stderr, re.MULTILINE)
