"""The link graph against sumolib's own reading of the same networks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import sumolib

from cosim.errors import NetworkError
from cosim.graph import LinkGraph, load_link_graph, passenger_allowed
from tests.plain_net import build_plain


def _sumolib_view(path: Path) -> tuple[dict[str, tuple[float, float, int]], set[tuple[str, str]]]:
    """Per passenger link (length, max passenger speed, passenger lanes), and the arcs."""
    net = sumolib.net.readNet(str(path))
    links: dict[str, tuple[float, float, int]] = {}
    arcs: set[tuple[str, str]] = set()
    for edge in net.getEdges():
        lanes = [lane for lane in edge.getLanes() if lane.allows("passenger")]
        if not lanes:
            continue
        links[edge.getID()] = (
            lanes[0].getLength(),
            max(lane.getSpeed() for lane in lanes),
            len(lanes),
        )
        for to_edge, conns in edge.getOutgoing().items():
            if any(
                c.getFromLane().allows("passenger") and c.getToLane().allows("passenger")
                for c in conns
            ):
                arcs.add((edge.getID(), to_edge.getID()))
    arcs = {(a, b) for a, b in arcs if b in links}
    return links, arcs


def _assert_matches_sumolib(path: Path) -> None:
    graph = load_link_graph(path)
    links, arcs = _sumolib_view(path)
    assert set(graph.link_ids) == set(links)
    ours = {
        (graph.link_ids[a], graph.link_ids[b])
        for a, b in zip(graph.tails, graph.indices, strict=True)
    }
    assert ours == arcs
    for i, lid in enumerate(graph.link_ids):
        length, speed, lanes = links[lid]
        assert graph.length_m[i] == pytest.approx(length)
        assert graph.speed_limit_mps[i] == pytest.approx(speed)
        assert graph.lanes[i] == lanes


def test_small_town_matches_sumolib(small_town: Path) -> None:
    _assert_matches_sumolib(small_town / "network.net.xml.gz")


def test_ann_arbor_city_matches_sumolib(ann_arbor_city: Path) -> None:
    _assert_matches_sumolib(ann_arbor_city / "network.net.xml.gz")


@pytest.fixture(scope="module")
def corridor(tmp_path_factory: pytest.TempPathFactory) -> LinkGraph:
    """A-B-C corridor with hand-picked lengths, speeds and lanes."""
    out = tmp_path_factory.mktemp("corridor")
    nodes = {"A": (0.0, 0.0), "B": (100.0, 0.0), "C": (300.0, 0.0)}
    edges = [
        {"id": "ab", "from": "A", "to": "B", "numLanes": 2, "speed": 10, "length": 100},
        {"id": "bc", "from": "B", "to": "C", "numLanes": 1, "speed": 25, "length": 200},
        {"id": "cb", "from": "C", "to": "B", "numLanes": 1, "speed": 20, "length": 200},
        {"id": "ba", "from": "B", "to": "A", "numLanes": 1, "speed": 10, "length": 100},
    ]
    return load_link_graph(build_plain(out, nodes, edges))


def _arc(graph: LinkGraph, tail: str, head: str) -> int:
    i, j = graph.index[tail], graph.index[head]
    row = graph.indices[graph.indptr[i] : graph.indptr[i + 1]]
    (pos,) = np.flatnonzero(row == j)
    return int(graph.indptr[i] + pos)


def test_eq5_weights_by_hand(corridor: LinkGraph) -> None:
    w = corridor.capacity_weights()
    # w_ij = (l_i / (v_i n_i) + l_j / (v_j n_j)) / 2
    assert w[_arc(corridor, "ab", "bc")] == pytest.approx(0.5 * (100 / (10 * 2) + 200 / (25 * 1)))
    assert w[_arc(corridor, "cb", "ba")] == pytest.approx(0.5 * (200 / 20 + 100 / 10))


def test_travel_time_weights_by_hand(corridor: LinkGraph) -> None:
    t = corridor.travel_time_weights()
    assert t[_arc(corridor, "ab", "bc")] == pytest.approx(200 / 25)
    speeds = np.array([5.0, 5.0, 5.0, 5.0])
    slow = corridor.travel_time_weights(speeds)
    assert slow[_arc(corridor, "cb", "ba")] == pytest.approx(100 / 5)
    eq5 = corridor.capacity_weights(speeds)
    lanes = {lid: int(n) for lid, n in zip(corridor.link_ids, corridor.lanes, strict=True)}
    expected = 0.5 * (100 / (5 * lanes["ab"]) + 200 / (5 * lanes["bc"]))
    assert eq5[_arc(corridor, "ab", "bc")] == pytest.approx(expected)


def test_bad_speed_array_rejected(corridor: LinkGraph) -> None:
    with pytest.raises(ValueError, match="speeds"):
        corridor.travel_time_weights(np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="positive"):
        corridor.travel_time_weights(np.array([1.0, 0.0, 1.0, 1.0]))


def test_passenger_permissions() -> None:
    assert passenger_allowed(None, None)
    assert passenger_allowed("passenger taxi", None)
    assert passenger_allowed("all", None)
    assert not passenger_allowed("bus bicycle", None)
    assert not passenger_allowed(None, "passenger")
    assert not passenger_allowed(None, "all")
    assert passenger_allowed(None, "pedestrian bicycle")


def test_dangling_connection_is_an_error(tmp_path: Path, small_town: Path) -> None:
    import gzip

    with gzip.open(small_town / "network.net.xml.gz", "rt") as stream:
        text = stream.read()
    first = text.index("<connection ")
    bad = (
        text[:first]
        + '<connection from="nowhere" to="gone" fromLane="0" toLane="0"/>\n'
        + text[first:]
    )
    path = tmp_path / "dangling.net.xml"
    path.write_text(bad)
    with pytest.raises(NetworkError, match="unknown edge nowhere"):
        load_link_graph(path)


def test_from_arcs_validates() -> None:
    with pytest.raises(NetworkError, match="outside"):
        LinkGraph.from_arcs([(0, 5)], length_m=np.ones(2), speed_limit_mps=np.ones(2))
    with pytest.raises(NetworkError, match="non-positive length"):
        LinkGraph.from_arcs([(0, 1)], length_m=np.array([1.0, 0.0]), speed_limit_mps=np.ones(2))


def _same_graph(a: LinkGraph, b: LinkGraph) -> None:
    for name in ("link_ids", "road_type", "n_edges", "n_junctions", "conv_boundary",
                 "orig_boundary", "proj_parameter", "net_offset", "index"):  # fmt: skip
        assert getattr(a, name) == getattr(b, name), name
    for name in ("length_m", "speed_limit_mps", "lanes", "indptr", "indices"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert len(a.shapes) == len(b.shapes)
    assert all(np.array_equal(x, y) for x, y in zip(a.shapes, b.shapes, strict=True))


def test_the_cached_graph_is_the_parsed_one_and_follows_the_file(
    tmp_path: Path, small_town: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A second load comes from the cache, equal to a fresh parse of the file; a changed
    file is parsed again, and a torn cache entry is parsed over."""
    import gzip

    import cosim.graph as graph_module

    monkeypatch.setenv("COSIM_CACHE_DIR", str(tmp_path / "cache"))
    with gzip.open(small_town / "network.net.xml.gz", "rt") as stream:
        text = stream.read()
    net = tmp_path / "town.net.xml"
    net.write_text(text)
    parses: list[Path] = []
    parse = graph_module._load_link_graph

    def counted(path: Path) -> LinkGraph:
        parses.append(path)
        return parse(path)

    monkeypatch.setattr(graph_module, "_load_link_graph", counted)
    first = load_link_graph(net)
    again = load_link_graph(net)
    assert len(parses) == 1
    _same_graph(again, parse(net))
    # The same bytes elsewhere come from the cache, named for where they are now.
    moved = tmp_path / "elsewhere.net.xml"
    moved.write_text(text)
    assert load_link_graph(moved).source == str(moved) and len(parses) == 1
    # A lane of the first link is faster: the file is parsed again, with the new speed.
    lane = text.index('speed="', text.index(f'<edge id="{first.link_ids[0]}"'))
    old = text[lane + 7 : text.index('"', lane + 7)]
    net.write_text(text[:lane] + 'speed="40.00"' + text[text.index('"', lane + 7) + 1 :])
    changed = load_link_graph(net)
    assert len(parses) == 2
    assert float(old) != 40 and changed.speed_limit_mps[0] == 40
    assert 40 not in first.speed_limit_mps.tolist()
    # A torn entry is parsed over.
    for entry in (tmp_path / "cache" / "graphs").iterdir():
        entry.write_bytes(b"\x80\x05torn")
    _same_graph(load_link_graph(net), changed)
    assert len(parses) == 3
