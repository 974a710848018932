"""`cosim import-net` on real inputs with the real netconvert, and its bad-input errors."""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import sumolib
from scipy.sparse.csgraph import connected_components

from cosim.graph import load_link_graph
from tests.conftest import DATA, run_cli

NETWORK_KEYS = {
    "source",
    "n_edges",
    "n_junctions",
    "n_links",
    "n_movements",
    "bbox",
    "lanes_total",
    "largest_scc_fraction",
}


def _assert_strongly_connected(net: Path) -> None:
    graph = load_link_graph(net)
    n_comp, _ = connected_components(graph.csr(np.ones(graph.n_arcs)), connection="strong")
    assert n_comp == 1


def _assert_outputs(out: Path) -> dict:
    summary = json.loads((out / "network.json").read_text())
    assert summary.keys() >= NETWORK_KEYS
    assert (out / "network.png").stat().st_size > 10_000
    assert (out / "network.png").read_bytes()[:4] == b"\x89PNG"
    _assert_strongly_connected(out / "network.net.xml.gz")
    graph = load_link_graph(out / "network.net.xml.gz")
    assert summary["n_links"] == graph.n_links
    assert summary["n_movements"] == graph.n_arcs
    assert summary["lanes_total"] == int(graph.lanes.sum())
    return summary


def test_small_osm_import(small_town: Path) -> None:
    summary = _assert_outputs(small_town)
    # A 4 x 4 grid: 24 street segments, one of the rows one-way (3 segments).
    # The detached street is dropped, and so is the one-way dead-end spur,
    # which has no way back: it is not in the strongly connected component.
    assert summary["n_links"] == 2 * 24 - 3
    assert summary["largest_scc_fraction"] < 1.0
    net = sumolib.net.readNet(str(small_town / "network.net.xml.gz"))
    names = {edge.getName() for edge in net.getEdges()}
    assert "Dead End" not in names and "Island" not in names
    assert {"Stadium", "One Way"} <= names
    stadium = [e for e in net.getEdges() if e.getName() == "Stadium"]
    # lanes=4 on a two-way OSM road means 2 per direction; 40 mph is 17.88 m/s.
    assert all(e.getLaneNumber() == 2 for e in stadium)
    assert all(e.getSpeed() == pytest.approx(17.88, abs=0.01) for e in stadium)


@pytest.mark.parametrize("name", ["copy.net.xml", "copy.net.xml.gz"])
def test_sumo_net_import(small_town: Path, tmp_path: Path, name: str) -> None:
    src = tmp_path / name
    with gzip.open(small_town / "network.net.xml.gz", "rb") as fin:
        data = fin.read()
    if name.endswith(".gz"):
        src.write_bytes(gzip.compress(data))
    else:
        src.write_bytes(data)
    result = run_cli("import-net", src, "--out", tmp_path / "out")
    assert result.returncode == 0, result.stderr
    summary = _assert_outputs(tmp_path / "out")
    assert summary["n_links"] == json.loads((small_town / "network.json").read_text())["n_links"]
    assert summary["largest_scc_fraction"] == 1.0


@pytest.mark.parametrize("suffix", [".osm.gz", ".osm.xml", ".osm.xml.gz"])
def test_osm_suffixes(tmp_path: Path, suffix: str, small_town: Path) -> None:
    text = (DATA / "small_town.osm").read_bytes()
    src = tmp_path / f"town{suffix}"
    src.write_bytes(gzip.compress(text) if suffix.endswith(".gz") else text)
    result = run_cli("import-net", src, "--out", tmp_path / "out")
    assert result.returncode == 0, result.stderr
    same = json.loads((small_town / "network.json").read_text())["n_links"]
    assert json.loads((tmp_path / "out" / "network.json").read_text())["n_links"] == same


def test_ann_arbor_city_import(ann_arbor_city: Path) -> None:
    summary = _assert_outputs(ann_arbor_city)
    assert summary["n_links"] >= 7000
    lon0, lat0, lon1, lat1 = summary["bbox_lonlat"]
    assert -83.81 < lon0 < lon1 < -83.67 and 42.22 < lat0 < lat1 < 42.33


def _one_line_error(result, *needles: str) -> None:
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    for needle in needles:
        assert needle in lines[0]


def test_missing_file(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.osm"
    _one_line_error(
        run_cli("import-net", missing, "--out", tmp_path / "o"), str(missing), "no such file"
    )


def test_unknown_extension(tmp_path: Path) -> None:
    src = tmp_path / "roads.shp"
    src.write_text("x")
    _one_line_error(
        run_cli("import-net", src, "--out", tmp_path / "o"), str(src), "unknown network file type"
    )


def test_truncated_osm(tmp_path: Path) -> None:
    text = (DATA / "small_town.osm").read_text()
    src = tmp_path / "cut.osm"
    src.write_text(text[: len(text) // 2])
    _one_line_error(run_cli("import-net", src, "--out", tmp_path / "o"), str(src))


def test_truncated_gzip_osm(tmp_path: Path) -> None:
    data = gzip.compress((DATA / "small_town.osm").read_bytes())
    src = tmp_path / "cut.osm.gz"
    src.write_bytes(data[: len(data) // 2])
    _one_line_error(run_cli("import-net", src, "--out", tmp_path / "o"), str(src))


def test_non_xml_osm(tmp_path: Path) -> None:
    src = tmp_path / "photo.osm"
    src.write_bytes(bytes(range(256)) * 4)
    _one_line_error(run_cli("import-net", src, "--out", tmp_path / "o"), str(src))


def test_truncated_sumo_net(tmp_path: Path, small_town: Path) -> None:
    with gzip.open(small_town / "network.net.xml.gz", "rt") as stream:
        text = stream.read()
    src = tmp_path / "cut.net.xml"
    src.write_text(text[: len(text) // 2])
    _one_line_error(run_cli("import-net", src, "--out", tmp_path / "o"), str(src), "not a readable")


def test_non_network_xml(tmp_path: Path) -> None:
    src = tmp_path / "routes.net.xml"
    src.write_text("<routes><vehicle id='a' depart='0'/></routes>\n")
    _one_line_error(run_cli("import-net", src, "--out", tmp_path / "o"), str(src), "<net>")


def test_osm_without_drivable_roads(tmp_path: Path) -> None:
    src = DATA / "footpaths_only.osm"
    _one_line_error(run_cli("import-net", src, "--out", tmp_path / "o"), str(src), "no drivable")
    assert not (tmp_path / "o" / "network.json").exists()


def test_failed_import_leaves_previous_outputs(tmp_path: Path, small_town: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(small_town, out)
    before = (out / "network.json").read_text()
    src = tmp_path / "cut.osm"
    src.write_text((DATA / "small_town.osm").read_text()[:300])
    assert run_cli("import-net", src, "--out", out).returncode == 2
    assert (out / "network.json").read_text() == before


def test_cli_usage_error_is_one_line(tmp_path: Path) -> None:
    _one_line_error(run_cli("import-net", DATA / "small_town.osm"), "--out")


def test_output_folder_that_is_a_file(tmp_path: Path) -> None:
    blocker = tmp_path / "taken"
    blocker.write_text("a file, not a folder")
    result = run_cli("import-net", DATA / "small_town.osm", "--out", blocker / "net")
    _one_line_error(result, str(blocker / "net"), "cannot create output folder")


LANE = '<lane id="a_0" index="0" speed="{speed}" length="{length}" shape="0,0 10,0"/>'


@pytest.mark.parametrize(
    ("edge", "words"),
    [
        ('<edge id="a" from="n1" to="n2">' + LANE.format(speed=10, length="abc") + "</edge>",
         "malformed attribute"),
        ('<edge id="a" from="n1" to="n2">' + LANE.format(speed=10, length=10) + "</edge>"
         '<connection from="a" to="a" fromLane="0"/>', "lacks the attribute"),
        ('<location convBoundary="0,0,1"/>', "malformed attribute"),
    ],
)  # fmt: skip
def test_malformed_sumo_net(tmp_path: Path, edge: str, words: str) -> None:
    src = tmp_path / "odd.net.xml"
    src.write_text(f"<net>{edge}</net>\n")
    _one_line_error(run_cli("import-net", src, "--out", tmp_path / "o"), str(src), words)
