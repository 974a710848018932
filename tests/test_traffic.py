"""Background traffic in the real SUMO meso: routes, their cache, and link speeds."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import libsumo
import numpy as np
import pytest
import sumolib

from cosim.config import load_config
from cosim.demand.synthetic import generate_trips
from cosim.network.netconvert import sumo_binary
from cosim.traffic import native
from cosim.traffic.background import count_vehicles, routed_background
from cosim.traffic.run import run_background
from cosim.traffic.speeds import MIN_SPEED_MPS, SpeedSampler
from cosim.traffic.sumo import SumoKernel
from cosim.traffic.traversals import TraversalRecorder
from tests.conftest import ANN_ARBOR_STYLE

NET = ANN_ARBOR_STYLE / "network.net.xml.gz"


@pytest.fixture(scope="module")
def busy():  # a quarter hour of heavy traffic
    return load_config(None, ["demand.trips_per_hour=40000", "traffic.background_scale=1"])


@pytest.fixture(scope="module")
def routes(style_graph, style_clusters, busy):
    trips = generate_trips(style_graph, style_clusters, busy.demand)
    path, cached = routed_background(trips, style_graph, NET)
    return trips, path, cached


def test_routes_are_cached(style_graph, routes) -> None:
    trips, path, first_cached = routes
    assert not first_cached
    again, cached = routed_background(trips, style_graph, NET)
    assert cached and again == path
    # duarouter drops only trips it cannot route; here all can be.
    assert count_vehicles(path) == int((~trips.is_mod).sum())


def test_other_trips_miss_the_cache(style_graph, routes) -> None:
    trips, path, _ = routes
    fewer = trips.subset(np.arange(len(trips)) < 2000)
    other, cached = routed_background(fewer, style_graph, NET)
    assert not cached and other != path


def test_loaded_links_slow_down(style_graph, routes, busy) -> None:
    _, path, _ = routes
    begin = busy.demand.begin_s
    run = run_background(
        busy, style_graph, NET, path, begin_s=begin, end_s=begin + 900, snapshot_s=begin + 900
    )
    assert run.stats.inserted > 5000
    last = run.sampler.history[-1]
    assert last.vehicles > 1000
    assert last.speed_ratio < 0.95
    # The per-link snapshot: loaded links are below free flow, empty ones at it.
    slow = run.snapshot_ratio < 0.9
    assert slow.sum() > 50
    assert np.all(run.sampler.speeds_mps <= style_graph.speed_limit_mps + 1e-9)
    assert np.all(run.sampler.speeds_mps >= MIN_SPEED_MPS)
    assert run.window_speed_ratio(begin + 600, begin + 900) < 0.95



def _netgenerate(net: Path, *options: str) -> Path:
    """A network from SUMO's netgenerate with these options, written to `net`."""
    subprocess.run([str(sumo_binary("netgenerate")), *options, "--output-file", str(net)],
                   check=True, capture_output=True)  # fmt: skip
    return net


def _traversals(style_graph, path: Path, begin_s: float, *, every_vehicle: bool,
                options: tuple[str, ...] = (), duration_s: float = 900.0,
                compiled: bool = True) -> list:  # fmt: skip
    """`duration_s` of heavy traffic from `begin_s`, five vehicles removed after 300 s
    (the lazy reads `compiled` or in Python)."""
    index = {lid: i for i, lid in enumerate(style_graph.link_ids)}
    kernel = SumoKernel(NET, style_graph.link_ids, route_files=[path], begin_s=begin_s,
                        end_s=begin_s + duration_s, scale=1.0, seed=0,
                        extra_options=options)  # fmt: skip
    kernel.read_every_vehicle = every_vehicle
    kernel.native_reads = compiled
    kernel.recorder = rec = TraversalRecorder(index, {})
    with kernel:
        kernel.step_to(begin_s + 300)
        gone = sorted(rec.current)[:5]
        for v in gone:
            kernel.remove_vehicle(v)
        rec.forget(gone)
        kernel.step_to(begin_s + duration_s)
        # The compiled reads run where they can be built (tests/test_native.py).
        assert (kernel._native is not None) == (compiled and not every_vehicle
                                                and native.load() is not None)  # fmt: skip
        t = rec.take()
        still = sorted((v, *s) for v, s in rec.current.items())
    done = sorted(zip(t.link.tolist(), t.t_in_s.tolist(), t.t_out_s.tolist(),
                      t.next_link.tolist(), strict=True))  # fmt: skip
    return [done, still]


@pytest.mark.parametrize("compiled", [True, False])
def test_reading_vehicles_only_when_they_can_have_moved_misses_no_traversal(
    style_graph, routes, busy, compiled: bool
) -> None:
    """The kernel reads a vehicle's road again only once it could have left its link
    (at its fastest lane's limit times its speed factor); in queues and at free flow
    that gives the same traversals as reading every vehicle every step, with the
    lazy reads compiled and in Python."""
    _, path, _ = routes
    begin = busy.demand.begin_s
    lazy = _traversals(style_graph, path, begin, every_vehicle=False, compiled=compiled)
    every = _traversals(style_graph, path, begin, every_vehicle=True)
    assert len(every[0]) > 20_000
    slow = sum(1 for link, t_in, t_out, _ in every[0]
               if t_out - t_in > 3 * style_graph.link_time_s(meso=True)[link])  # fmt: skip
    assert slow > 1_000  # queues, not only free flow
    assert lazy == every


def test_link_states_read_where_the_recorder_has_vehicles_are_those_of_every_link(
    style_graph, routes, busy, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With a recorder, the kernel reads the states of the links it has vehicles on
    (and those never yet read empty): every 30 s of heavy traffic, with queues, the
    same speeds and counts as reading every link, from fewer reads."""
    _, path, _ = routes
    begin = busy.demand.begin_s
    ids = style_graph.link_ids
    kernel = SumoKernel(NET, ids, route_files=[path], begin_s=begin, end_s=begin + 900,
                        scale=1.0, seed=0)  # fmt: skip
    kernel.recorder = TraversalRecorder({lid: i for i, lid in enumerate(ids)}, {})
    speed_of = libsumo.edge.getLastStepMeanSpeed
    reads = [0]

    def counted(edge: str) -> float:
        reads[0] += 1
        return speed_of(edge)

    monkeypatch.setattr(libsumo.edge, "getLastStepMeanSpeed", counted)
    read_per_epoch, busiest = [], 0
    with kernel:
        for t in range(30, 901, 30):
            kernel.step_to(begin + t)
            reads[0] = 0
            speeds, counts = kernel.link_states()
            read_per_epoch.append(reads[0])
            every_mps = np.array([speed_of(e) for e in ids])
            every_n = np.array([libsumo.edge.getLastStepVehicleNumber(e) for e in ids])
            assert np.array_equal(speeds, every_mps), t
            assert np.array_equal(counts, every_n), t
            busiest = max(busiest, int(every_n.sum()))
    assert busiest > 1_000
    assert read_per_epoch[0] == len(ids)  # the first time: every link
    assert max(read_per_epoch[1:]) < 0.9 * len(ids)


def test_a_variable_speed_sign_shows_on_an_empty_link(tmp_path: Path) -> None:
    """Where a variable speed sign may change a speed limit, the kernel reads every
    link: the sign's new limit on an empty link shows in its speed."""
    net = _netgenerate(tmp_path / "grid.net.xml", "--grid", "--grid.number", "3",
                       "--grid.length", "200", "--default.speed", "13.9")  # fmt: skip
    links = [e.getID() for e in sumolib.net.readNet(str(net)).getEdges()]
    sign = tmp_path / "sign.add.xml"
    sign.write_text(f'<additional><variableSpeedSign id="sign" lanes="{links[0]}_0">'
                    '<step time="30" speed="5"/></variableSpeedSign></additional>')  # fmt: skip
    kernel = SumoKernel(net, links, begin_s=0.0, end_s=100.0,
                        extra_options=("--additional-files", str(sign)))  # fmt: skip
    kernel.recorder = TraversalRecorder({lid: i for i, lid in enumerate(links)}, {})
    with kernel:
        kernel.step_to(10.0)
        before, _ = kernel.link_states()
        kernel.step_to(60.0)
        after, counts = kernel.link_states()
        every = np.array([libsumo.edge.getLastStepMeanSpeed(e) for e in links])
    assert not counts.any()  # no vehicle anywhere
    assert before[0] == pytest.approx(13.9) and every[0] == pytest.approx(5.0)
    assert np.array_equal(after, every)


def test_reading_by_meso_event_times_holds_for_other_segment_lengths(
    style_graph, routes, busy
) -> None:
    """The kernel counts a link's meso segments to know when a queued vehicle can
    leave it; with shorter segments (several per link) the traversals are still
    those read every step."""
    _, path, _ = routes
    begin = busy.demand.begin_s
    options = ("--meso-edgelength", "35")
    lazy = _traversals(style_graph, path, begin, every_vehicle=False, options=options,
                       duration_s=600.0)  # fmt: skip
    every = _traversals(style_graph, path, begin, every_vehicle=True, options=options,
                        duration_s=600.0)  # fmt: skip
    assert len(every[0]) > 10_000
    assert lazy == every


def test_reading_by_meso_event_times_misses_nothing_on_a_random_network(
    tmp_path: Path,
) -> None:
    """Another network than ours, with lights at its junctions, links of one to
    several segments and of one or two lanes, loaded until it queues: the lazy
    reads record what reading every vehicle every step does."""
    import sumo

    net = _netgenerate(tmp_path / "rand.net.xml", "--rand", "--rand.iterations", "120",
                       "--seed", "11", "--rand.min-distance", "60", "--rand.max-distance", "400",
                       "--default.lanenumber", "2", "--random-lanenumber", "--random-priority",
                       "--tls.guess", "--default.speed", "16.7")  # fmt: skip
    trips = tmp_path / "trips.xml"
    home = Path(sumo.SUMO_HOME)
    subprocess.run([sys.executable, str(home / "tools" / "randomTrips.py"), "-n", str(net),
                    "-b", "0", "-e", "600", "-p", "0.15", "--seed", "5", "--min-distance", "300",
                    "-o", str(trips)], check=True, capture_output=True,
                   env={**os.environ, "SUMO_HOME": str(home)}, cwd=tmp_path)  # fmt: skip
    edges = sumolib.net.readNet(str(net)).getEdges()
    links = [e.getID() for e in edges]
    free_s = np.array([e.getLength() / e.getSpeed() for e in edges])

    def traversals(every_vehicle: bool, compiled: bool = True) -> tuple[list, list]:
        index = {lid: i for i, lid in enumerate(links)}
        kernel = SumoKernel(net, links, route_files=[trips], begin_s=0.0, end_s=900.0,
                            seed=3)  # fmt: skip
        kernel.read_every_vehicle = every_vehicle
        kernel.native_reads = compiled
        kernel.recorder = rec = TraversalRecorder(index, {})
        with kernel:
            kernel.step_to(900.0)
            t = rec.take()
            still = sorted((v, *state) for v, state in rec.current.items())
        return sorted(zip(t.link.tolist(), t.t_in_s.tolist(), t.t_out_s.tolist(),
                          t.next_link.tolist(), strict=True)), still  # fmt: skip

    lazy, every = traversals(False), traversals(True)
    assert len(every[0]) > 10_000
    slow = sum(1 for link, t_in, t_out, _ in every[0] if t_out - t_in > 3 * free_s[link] + 2)
    assert slow > 1_000  # queues, not only free flow
    assert lazy == every
    assert traversals(False, compiled=False) == every


@pytest.mark.parametrize("segment_m", [None, 35.0])
def test_the_kernel_counts_the_segments_sumo_drives(tmp_path: Path, segment_m) -> None:
    """Each link's meso segments, as the kernel counts them (at SUMO's default length
    and at one the caller gives), are those SUMO reports under the vehicles."""
    net = _netgenerate(tmp_path / "grid.net.xml", "--grid", "--grid.number", "4",
                       "--grid.x-length", "260", "--grid.y-length", "130",
                       "--default.speed", "13.9")  # fmt: skip
    edges = sumolib.net.readNet(str(net)).getEdges()
    links = [e.getID() for e in edges]
    flows = "".join(f'<flow id="f{k}" begin="0" end="120" period="20" from="{e.getID()}" '
                    f'to="{e.getID()}"/>' for k, e in enumerate(edges))  # fmt: skip
    routes = tmp_path / "flows.rou.xml"
    routes.write_text(f"<routes>{flows}</routes>")
    options = () if segment_m is None else ("--meso-edgelength", repr(segment_m))
    kernel = SumoKernel(net, links, route_files=[routes], begin_s=0.0, end_s=300.0,
                        extra_options=options)  # fmt: skip
    kernel.recorder = TraversalRecorder({lid: i for i, lid in enumerate(links)}, {})
    seen: dict[str, int] = {}  # link -> its segments SUMO reported under vehicles
    with kernel:
        for t in range(1, 300):
            kernel.step_to(float(t))
            for x in libsumo.vehicle.getIDList():
                edge, _, k = libsumo.vehicle.getSegmentID(x).rpartition(":")
                if edge in kernel.recorder.link_index:
                    seen[edge] = max(seen.get(edge, 0), int(k) + 1)
        counted = {e: kernel._segments(e)[1] for e in links}
        lengths = {e: kernel.segment_m(e) for e in links}
    assert set(seen) == set(links)
    assert counted == seen
    assert len(set(seen.values())) > 1  # links of several counts, not one
    for e in edges:  # the segment length is the link's over its count
        assert lengths[e.getID()] == pytest.approx(e.getLength() / seen[e.getID()])


def test_empty_roads_at_scale_zero(style_graph, routes) -> None:
    _, path, _ = routes
    config = load_config(None, ["traffic.background_scale=0"])
    begin = config.demand.begin_s
    run = run_background(
        config, style_graph, NET, path, begin_s=begin, end_s=begin + 120, snapshot_s=begin + 60
    )
    assert run.stats.inserted == 0
    assert all(h.vehicles == 0 and h.speed_ratio == 1.0 for h in run.sampler.history)
    np.testing.assert_allclose(run.sampler.speeds_mps, style_graph.speed_limit_mps, rtol=1e-12)


def test_sampler_smooths_and_reads_empty_links_at_their_current_limit() -> None:
    free = np.array([10.0, 20.0, 30.0, 30.0])
    sampler = SpeedSampler(free, smoothing=0.5)
    out = sampler.update(30.0, np.array([4.0, 0.0, 99.0, 6.0]), np.array([3, 2, 0, 0]))
    # link 0: (4 + 10) / 2; link 1: a standstill reads as the floor; link 2: never above free
    # flow; link 3: empty, but its limit was lowered to 6 m/s (a variable speed sign)
    np.testing.assert_allclose(out, [7.0, 0.5 * (MIN_SPEED_MPS + 20.0), 30.0, 18.0])
    assert sampler.history[-1].vehicles == 5
    assert sampler.history[-1].speed_ratio == pytest.approx((3 * 0.4 + 2 * MIN_SPEED_MPS / 20) / 5)


def test_meso_link_times_match_what_sumo_meso_realizes(style_graph, tmp_path: Path) -> None:
    """Single vehicles on empty roads: SUMO meso's trip times against the link graph's
    meso model (segments of whole steps), and against plain l / v."""
    import random
    import xml.etree.ElementTree as ET

    import sumolib

    from cosim.graph import meso_link_time_s

    net_path = ANN_ARBOR_STYLE / "network.net.xml.gz"
    net = sumolib.net.readNet(str(net_path))
    edges = [e for e in net.getEdges() if e.allows("passenger") and not e.isSpecial()]
    rng = random.Random(3)
    lines = ['<routes><vType id="exact" speedFactor="1" speedDev="0"/>']
    routes = {}
    while len(routes) < 20:
        path, _ = net.getShortestPath(rng.choice(edges), rng.choice(edges), vClass="passenger")
        if path and len(path) > 5:
            vid = f"v{len(routes)}"
            routes[vid] = [e.getID() for e in path]
            edges_text = " ".join(routes[vid])
            lines.append(
                f'<vehicle id="{vid}" type="exact" depart="{2 * len(routes)}" departSpeed="max">'
                f'<route edges="{edges_text}"/></vehicle>'
            )
    lines.append("</routes>")
    route_file = tmp_path / "probe.rou.xml"
    route_file.write_text("\n".join(lines))
    info = tmp_path / "tripinfo.xml"
    kernel = SumoKernel(
        net_path, style_graph.link_ids, route_files=[route_file], begin_s=0,
        extra_options=["--tripinfo-output", str(info)],
    )  # fmt: skip
    with kernel:
        kernel.step_to(2000)
    realized = {t.get("id"): float(t.get("duration")) for t in ET.parse(info).getroot()}
    assert len(realized) == len(routes)
    index = style_graph.index
    meso_ratio, plain_ratio = [], []
    for vid, route in routes.items():
        links = np.array([index[e] for e in route])
        length, speed = style_graph.length_m[links], style_graph.speed_limit_mps[links]
        meso_ratio.append(realized[vid] / meso_link_time_s(length, speed).sum())
        plain_ratio.append(realized[vid] / (length / speed).sum())
    assert 0.98 <= np.median(meso_ratio) <= 1.05
    assert np.median(plain_ratio) > 1.08  # what the plain model would miss


@pytest.mark.parametrize("compiled", [True, False])
def test_work_meanwhile_runs_while_sumo_loads(style_graph, compiled: bool,
                                              monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """`meanwhile` runs on another thread while the compiled module starts SUMO (or,
    without it, after SUMO has started on this one); its error comes back with SUMO
    stopped, and SUMO's own refusal to start is the kernel's one-line error."""
    import threading

    from cosim.errors import CosimError

    if compiled and native.load() is None:
        pytest.skip("no C++ compiler or headers here")
    monkeypatch.setattr(SumoKernel, "native_reads", compiled)
    kernel = SumoKernel(NET, style_graph.link_ids, begin_s=0.0, end_s=10.0)
    seen: list[tuple[bool, bool]] = []
    # Where the work runs, and whether the kernel counted SUMO as started by then.
    kernel.meanwhile = lambda: seen.append(
        (threading.current_thread() is threading.main_thread(), kernel.running)
    )
    with kernel:
        assert kernel.running and kernel.meanwhile is None
    assert seen == [(not compiled, not compiled)]

    def fails() -> None:
        raise KeyError("meanwhile")

    kernel = SumoKernel(NET, style_graph.link_ids, begin_s=0.0, end_s=10.0)
    kernel.meanwhile = fails
    with pytest.raises(KeyError, match="meanwhile"):
        kernel.start()
    assert not kernel.running and SumoKernel._active is None
    with SumoKernel(NET, style_graph.link_ids, begin_s=0.0, end_s=10.0):
        pass  # and SUMO starts again after it

    bad = SumoKernel(Path("no/such.net.xml"), style_graph.link_ids, begin_s=0.0, end_s=10.0)
    bad.meanwhile = lambda: None
    with pytest.raises(CosimError, match="SUMO refused to start"):  # SUMO says why on stderr
        bad.start()
    assert not bad.running and SumoKernel._active is None
