"""Link traversals and the queue-aware link times, against SUMO itself: a ring road
whose light holds a long red, so a queue stands on the link before it."""

from __future__ import annotations

import csv
import gzip
import io
import itertools
import math
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

import numpy as np
import pytest

from cosim.graph import load_link_graph
from cosim.network import build_from_plain
from cosim.traffic.sumo import SumoKernel
from cosim.traffic.traversals import (
    BACKGROUND,
    TraversalRecorder,
    Traversals,
    TraversalTable,
    append_traversals,
    movement_delays_s,
    queue_aware_link_times,
    read_traversals,
)

RED_S, GREEN_S = 240, 30  # a long red: the queue behind it outlasts several readings
EPOCH_S = 30.0


def test_recorder_counts_only_links_entered_and_left() -> None:
    rec = TraversalRecorder({"a": 0, "b": 1, "c": 2}, {"taxi0": 0})
    rec.observe(1, ["v", "taxi0"], ["a", "b"])  # both depart: not traversals
    rec.observe(2, ["v", "taxi0"], [":j_0", "b"])  # off the graph: still on a
    rec.observe(5, ["v", "taxi0"], ["b", "c"])
    rec.observe(9, ["v", "taxi0"], ["c", "c"], arrived=[])
    rec.observe(12, ["taxi0"], ["a"], arrived=["v"])  # v arrives on c: not a traversal
    out = rec.take()
    got = sorted(zip(out.link.tolist(), out.t_in_s.tolist(), out.t_out_s.tolist(),
                     out.vehicle.tolist(), strict=True))  # fmt: skip
    assert got == [(1, 5.0, 9.0, BACKGROUND), (2, 5.0, 12.0, 0)]
    assert len(rec.take()) == 0
    links, t_in = rec.on_links(background_only=False)
    assert links.tolist() == [0] and t_in.tolist() == [12.0]


def test_a_traversal_that_held_a_stop_is_marked_and_the_next_is_not() -> None:
    rec = TraversalRecorder({"a": 0, "b": 1, "c": 2, "d": 3}, {"taxi0": 0, "taxi1": 1})
    rec.observe(1, ["taxi0", "v"], ["a", "a"])
    rec.observe(3, ["taxi0", "v"], ["b", "b"])
    rec.mark_stopped("taxi0")  # a pickup on b
    rec.mark_stopped("v")  # a vehicle outside the fleet is never marked
    rec.mark_stopped("nobody")
    rec.observe(9, ["taxi0", "v"], ["c", "c"])
    rec.observe(12, ["taxi0", "v"], ["d", "d"])
    out = rec.take()
    got = sorted(zip(out.link.tolist(), out.vehicle.tolist(), out.stopped.tolist(), strict=True))
    assert got == [(1, BACKGROUND, False), (1, 0, True), (2, BACKGROUND, False), (2, 0, False)]
    rec.mark_stopped("taxi0")  # parked on d at the end: the open traversal says so
    assert rec.open_fleet().stopped.tolist() == [True]
    # A taxi that leaves SUMO takes its mark with it.
    rec.observe(13, ["taxi1"], ["a"])
    rec.observe(14, ["taxi1"], ["b"])
    rec.mark_stopped("taxi1")
    rec.forget(["taxi1"])
    rec.observe(15, ["taxi1"], ["b"])
    rec.observe(16, ["taxi1"], ["c"])
    rec.observe(17, ["taxi1"], ["d"])
    assert rec.take().stopped.tolist() == [False]


def test_without_known_stops_every_taxi_traversal_is_stopped() -> None:
    rec = TraversalRecorder({"a": 0, "b": 1, "c": 2}, {"taxi0": 0}, fleet_stops_known=False)
    for t, road in enumerate(["a", "b", "c"]):
        rec.observe(t, ["taxi0", "v"], [road, road])
    out = rec.take()
    assert sorted(zip(out.vehicle.tolist(), out.stopped.tolist(), strict=True)) == [
        (BACKGROUND, False), (0, True)]


def test_traversal_file_round_trips_and_survives_a_cut(tmp_path: Path) -> None:
    path = tmp_path / "t.csv.gz"
    a = Traversals(np.array([0, 1, 2]), np.array([1.0, 2.0, 2.0]), np.array([5.0, 9.0, 3.0]),
                   np.array([BACKGROUND, 0, 0]), np.array([1, 2, -1]),
                   np.array([False, True, False]))  # fmt: skip
    b = Traversals(np.array([2]), np.array([3.0]), np.array([4.0]), np.array([BACKGROUND]))
    append_traversals(path, a, ["x", "y", "z"], ["taxi0"])
    append_traversals(path, b, ["x", "y", "z"], ["taxi0"])
    back = read_traversals(path, {"x": 0, "y": 1, "z": 2}, {"taxi0": 0})
    assert back.link.tolist() == [0, 1, 2, 2]
    assert back.vehicle.tolist() == [BACKGROUND, 0, 0, BACKGROUND]
    assert back.duration_s.tolist() == [4.0, 7.0, 1.0, 1.0]
    assert back.next_link.tolist() == [1, 2, -1, -1]
    assert back.stopped.tolist() == [False, True, False, False]
    # A file from before the `stopped` column: every taxi row counts as stopped.
    old = tmp_path / "old.csv.gz"
    old.write_bytes(gzip.compress(b"link,t_in,t_out,vehicle,next\nx,1,5,,y\ny,2,9,taxi0,z\n"))
    before = read_traversals(old, {"x": 0, "y": 1, "z": 2}, {"taxi0": 0})
    assert before.stopped.tolist() == [False, True] and before.next_link.tolist() == [1, 2]
    # Read without naming the fleet, a taxi's row is still the fleet's (the ruler and the
    # profiles leave those out: their time holds the taxis' stops).
    unnamed = read_traversals(path, {"x": 0, "y": 1, "z": 2})
    assert unnamed.vehicle.tolist()[1] != BACKGROUND and unnamed.vehicle.tolist()[0] == BACKGROUND
    whole = path.read_bytes()
    path.write_bytes(whole + gzip.compress(b"z,7,8,\n")[:10])  # a member cut short
    assert len(read_traversals(path, {"x": 0, "y": 1, "z": 2}, {"taxi0": 0})) == 4


def _rows_by_csv(members: list[bytes]) -> list[list[str]]:
    """The reference reading: each whole member through gzip and csv, header dropped."""
    rows = []
    for member in members:
        rows += list(csv.reader(io.StringIO(gzip.decompress(member).decode())))
    return [r for r in rows if r[:3] != ["link", "t_in", "t_out"]]


@pytest.mark.parametrize("chunk_rows", [7, 100_000])
def test_the_table_reads_what_csv_reads_member_by_member(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, chunk_rows: int
) -> None:  # fmt: skip
    """Random chunks over several members, a crash's cut member last: the table's
    traversals and taxi rows are those of the whole members as csv reads them, parsed
    in chunks of a few rows or all at once."""
    monkeypatch.setattr("cosim.traffic.traversals._CHUNK_ROWS", chunk_rows)
    rng = np.random.default_rng(5)
    links, fleet = ["a", "b", "c:1", "-d_0"], ["taxi0", "taxi1", "taxi2"]
    path = tmp_path / "t.csv.gz"
    for _ in range(4):
        n = int(rng.integers(1, 300))
        t_in = np.round(rng.uniform(60_000, 65_000, n))
        t_out = t_in + np.round(rng.uniform(0, 300, n))
        t_out[rng.random(n) < 0.1] = np.nan
        append_traversals(path, Traversals(rng.integers(0, 4, n), t_in, t_out,
                                           rng.integers(-1, 3, n), rng.integers(-1, 4, n),
                                           rng.random(n) < 0.5), links, fleet)  # fmt: skip
    whole = path.read_bytes()
    members, rest = [], whole
    while rest:  # split the file at each member's end, by decompressing it
        d = zlib.decompressobj(wbits=31)
        d.decompress(rest)
        members.append(rest[: len(rest) - len(d.unused_data)])
        rest = d.unused_data
    assert len(members) == 4
    path.write_bytes(whole + gzip.compress(b"a,1,2,,b,\n" * 50)[:-9])  # cut mid-member
    rows = _rows_by_csv(members)
    index = {"a": 0, "c:1": 2, "-d_0": 3}  # "b" is off the graph: its rows are left out
    table = TraversalTable.read(path)
    assert len(table) == len(rows)
    got = table.traversals(index, {"taxi1": 0})
    kept = [r for r in rows if r[0] in index]
    numbers = {"taxi1": 0}
    for r in kept:
        if r[3]:
            numbers.setdefault(r[3], len(numbers))
    assert got.link.tolist() == [index[r[0]] for r in kept]
    assert np.array_equal(got.t_in_s, [float(r[1]) for r in kept])
    assert np.array_equal(got.t_out_s, [float(r[2]) for r in kept], equal_nan=True)
    assert got.vehicle.tolist() == [numbers[r[3]] if r[3] else BACKGROUND for r in kept]
    assert got.next_link.tolist() == [index.get(r[4], -1) for r in kept]
    assert got.stopped.tolist() == [r[5] == "1" for r in kept]
    by_taxi: dict[str, list[tuple[str, float, float]]] = {}
    for r in rows:
        if r[3]:
            by_taxi.setdefault(r[3], []).append((r[0], float(r[1]), float(r[2])))
    for v in by_taxi.values():
        v.sort(key=lambda x: x[1])

    def same(a: dict[str, list[tuple[str, float, float]]]) -> dict[str, list[object]]:
        return {k: [(x, y, "nan" if math.isnan(z) else z) for x, y, z in v]
                for k, v in a.items()}  # fmt: skip

    assert same(table.fleet()) == same(by_taxi)


def test_the_table_reads_rows_it_did_not_write_as_csv_does(tmp_path: Path) -> None:
    """A quoted link id holding a comma, a short row and CRLF line ends: read as csv
    reads them, the rows of another width left out."""
    text = ('link,t_in,t_out,vehicle,next,stopped\r\n"x,1",1,5,,y,\r\ny,2\r\n'
            'y,2,9,taxi0,"x,1",1\r\n')
    path = tmp_path / "t.csv.gz"
    path.write_bytes(gzip.compress(text.encode()))
    got = read_traversals(path, {"x,1": 0, "y": 1})
    assert got.link.tolist() == [0, 1] and got.next_link.tolist() == [1, 0]
    assert got.t_out_s.tolist() == [5.0, 9.0] and got.stopped.tolist() == [False, True]


def test_traversal_rows_are_written_as_each_field_formats_alone(tmp_path: Path) -> None:
    """Random chunks, with halves of a second, open traversals (no exit time yet),
    background rows and no next link: every line is its six fields formatted one by
    one ("%.0f" for the times) and joined by commas."""
    rng = np.random.default_rng(2)
    links, fleet = ["a", "b", "c:1", "d"], ["taxi0", "taxi1"]
    for open_rows in (False, True):
        n = 500
        t_in = np.round(rng.uniform(60_000, 65_000, n) * 2) / 2
        t_out = t_in + np.round(rng.uniform(0, 300, n) * 2) / 2
        if open_rows:
            t_out[rng.random(n) < 0.3] = np.nan
        chunk = Traversals(rng.integers(0, 4, n), t_in, t_out, rng.integers(-1, 2, n),
                           rng.integers(-1, 4, n), rng.random(n) < 0.5)  # fmt: skip
        path = tmp_path / f"t{open_rows}.csv.gz"
        append_traversals(path, chunk, links, fleet)
        rows = gzip.decompress(path.read_bytes()).decode().splitlines()
        assert rows[0] == "link,t_in,t_out,vehicle,next,stopped"
        for k, row in enumerate(rows[1:]):
            v = int(chunk.vehicle[k])
            flag = "" if v == BACKGROUND else str(int(chunk.stopped[k]))
            nxt = links[chunk.next_link[k]] if chunk.next_link[k] >= 0 else ""
            want = (f"{links[chunk.link[k]]},{chunk.t_in_s[k]:.0f},{chunk.t_out_s[k]:.0f},"
                    f"{fleet[v] if v >= 0 else ''},{nxt},{flag}")  # fmt: skip
            assert row == want
        assert len(rows) == n + 1
        assert any(",nan," in row for row in rows) == open_rows


def test_estimator_signals_by_hand() -> None:
    reading = np.array([10.0, 10.0, 10.0])
    exits = Traversals(np.array([0, 0, 1]), np.array([0.0, 50.0, 10.0]),
                       np.array([40.0, 95.0, 90.0]), np.array([BACKGROUND, BACKGROUND, 3]))
    on_link = (np.array([2, 0]), np.array([20.0, 10.0]))
    out = queue_aware_link_times(100.0, reading, exits, on_link, window_s=60.0)
    # link 0: the exit at 40 is outside the window, the one at 95 took 45 s (a vehicle on it
    # for 90 s does not count where vehicles leave); link 1: a taxi's exit (its stops count
    # in it) is not used; link 2: nobody left it, and a vehicle has been on it for 80 s.
    assert out.tolist() == [45.0, 10.0, 80.0]


@pytest.fixture(scope="module")
def red_light_ring(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-lane ring a-b-c-d with a light at c; a heavy flow a->b->c->d."""
    out = tmp_path_factory.mktemp("ring")
    nodes = {"a": (0, 0), "b": (400, 0), "c": (800, 0), "d": (800, 400), "e": (0, 400)}
    types = {"c": "traffic_light"}
    nod = out / "ring.nod.xml"
    nod.write_text("<nodes>\n" + "".join(
        f'  <node id="{k}" x="{x}" y="{y}" type="{types.get(k, "priority")}"/>\n'
        for k, (x, y) in nodes.items()) + "</nodes>\n")  # fmt: skip
    ring = ["a", "b", "c", "d", "e", "a"]
    edg = out / "ring.edg.xml"
    edg.write_text("<edges>\n" + "".join(
        f'  <edge id="{u}{v}" from="{u}" to="{v}" numLanes="1" speed="13.9"/>\n'
        for u, v in itertools.pairwise(ring)) + "</edges>\n")  # fmt: skip
    build_from_plain(nod, edg, out / "net")
    tls = out / "tls.add.xml"
    tls.write_text(
        '<additional>\n  <tlLogic id="c" type="static" programID="long" offset="0">\n'
        f'    <phase duration="{RED_S}" state="r"/>\n'
        f'    <phase duration="{GREEN_S}" state="G"/>\n'
        "  </tlLogic>\n</additional>\n"
    )
    routes = out / "flow.rou.xml"
    routes.write_text(
        '<routes>\n  <route id="r" edges="ab bc cd"/>\n'
        '  <flow id="f" route="r" begin="0" end="900" vehsPerHour="150" departSpeed="max"/>\n'
        "</routes>\n"
    )
    return out


def test_queue_aware_times_see_the_queue_behind_a_red_light(
    red_light_ring: Path, tmp_path: Path
) -> None:
    """Against what SUMO says its vehicles did (vehroute exit times): the recorder's
    traversals, and the estimate at each reading against the time vehicles entering
    the queued link then actually spent on it."""
    out = red_light_ring
    net = out / "net" / "network.net.xml.gz"
    graph = load_link_graph(net)
    index = {lid: i for i, lid in enumerate(graph.link_ids)}
    bc = index["bc"]
    vehroutes = tmp_path / "vehroutes.xml"
    kernel = SumoKernel(net, graph.link_ids, route_files=[out / "flow.rou.xml"], end_s=1500,
                        extra_options=["--additional-files", str(out / "tls.add.xml"),
                                       "--vehroute-output", str(vehroutes),
                                       "--vehroute-output.exit-times", "true",
                                       "--time-to-teleport", "-1",
                                       # the light holds vehicles even before the link is full
                                       "--meso-junction-control.limited", "false"])  # fmt: skip
    kernel.recorder = rec = TraversalRecorder(index, {})
    readings = []
    parts = []
    recent = Traversals.empty()
    with kernel:
        for t in np.arange(EPOCH_S, 1200 + 1, EPOCH_S):
            kernel.step_to(float(t))
            speeds, _ = kernel.link_states()
            chunk = rec.take()
            parts.append(chunk)
            recent = Traversals.concat([recent.where(recent.t_out_s > t - 60), chunk])
            reading_s = graph.link_time_s(np.clip(speeds, 0.5, None), meso=True)
            est = queue_aware_link_times(float(t), reading_s, recent, rec.on_links(),
                                         window_s=60.0)  # fmt: skip
            readings.append((float(t), reading_s[bc], est[bc]))
    mine = Traversals.concat(parts)
    # SUMO's own record: each vehicle's exit time from every edge of its route.
    sumo_bc = {}
    for v in ET.parse(vehroutes).getroot().iter("vehicle"):
        route = v.find("route")
        edges = route.get("edges").split()
        exits = [float(x) for x in route.get("exitTimes").split()]
        k = edges.index("bc")
        sumo_bc[v.get("id")] = (exits[k - 1], exits[k])  # entered bc when it left ab
    t_in_sumo = np.sort([a for a, _ in sumo_bc.values()])
    t_out_sumo = np.sort([b for _, b in sumo_bc.values()])
    dur_sumo = np.array([b - a for a, b in sorted(sumo_bc.values())])
    on_bc = mine.where(mine.link == bc)
    # The recorder sees a vehicle on its next link the step after SUMO's exit time, or a
    # few steps later where a queue discharges (meso writes when the vehicle could leave).
    assert len(on_bc) == len(sumo_bc)
    for mine_s, sumo_s in ((on_bc.t_in_s, t_in_sumo), (on_bc.t_out_s, t_out_sumo)):
        lag = np.sort(mine_s) - sumo_s
        assert np.all((lag >= 0) & (lag <= 6)) and np.median(lag) <= 4
    # Realized: the mean time on bc of the vehicles entering it in the next epoch.
    free_s = graph.link_time_s(meso=True)[bc]
    errors_est, errors_reading = [], []
    for t, reading, est in readings:
        entering = (t_in_sumo >= t) & (t_in_sumo < t + EPOCH_S)
        if not entering.any() or t > 900:
            continue
        realized = float(dur_sumo[entering].mean())
        if realized > 4 * free_s:  # a standing queue
            errors_est.append(abs(est - realized) / realized)
            errors_reading.append(abs(reading - realized) / realized)
    assert len(errors_est) >= 5, "the red light built no standing queue"
    assert np.median(errors_reading) > 0.5  # mean speed misses most of the queue
    assert np.median(errors_est) < 0.35


def test_turn_delays_by_hand() -> None:
    """Link 0 turns to 1 or 2. Those who turned to 1 lately took 50 s on 0 (its time is
    20 s): 30 s more. Nobody turned to 2, but one vehicle has waited 70 s for it."""
    tails, heads = np.array([0, 0, 1, 2]), np.array([1, 2, 0, 0])
    link_s = np.array([20.0, 10.0, 10.0])
    exits = Traversals(np.array([0, 0, 0]), np.array([40.0, 50.0, 0.0]),
                       np.array([90.0, 100.0, 10.0]), np.array([BACKGROUND, BACKGROUND, 1]),
                       np.array([1, 1, 2]))  # fmt: skip
    waiting = (np.array([0, 0]), np.array([2, 1]), np.array([30.0, 95.0]))
    out = movement_delays_s(100.0, link_s, tails, heads, exits, waiting, window_s=60.0)
    # arc 0->2: a taxi's exit does not count; the waiting vehicle sets it: 70 - 20
    assert out.tolist() == [30.0, 50.0, 0.0, 0.0]
    fast = Traversals(np.array([1]), np.array([95.0]), np.array([100.0]),
                      np.array([BACKGROUND]), np.array([0]))  # fmt: skip
    none = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    assert movement_delays_s(100.0, link_s, tails, heads, fast, none, window_s=60.0).tolist() == [
        0.0, 0.0, 0.0, 0.0]  # faster than the link's time: never below 0
