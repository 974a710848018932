"""The travel-time oracle against networkx Dijkstra on random graphs."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.graph import LinkGraph
from cosim.paths import TravelTimeOracle, _floor_div


@st.composite
def random_graphs(draw: st.DrawFn) -> tuple[LinkGraph, np.ndarray]:
    n = draw(st.integers(min_value=1, max_value=18))
    pairs = [(a, b) for a in range(n) for b in range(n) if a != b]
    arcs = draw(st.lists(st.sampled_from(pairs), max_size=60, unique=True)) if pairs else []
    lengths = draw(st.lists(st.floats(1.0, 500.0), min_size=n, max_size=n))
    speeds = draw(st.lists(st.floats(1.0, 30.0), min_size=n, max_size=n))
    new_speeds = draw(st.lists(st.floats(0.5, 30.0), min_size=n, max_size=n))
    graph = LinkGraph.from_arcs(
        np.array(arcs, dtype=np.int64).reshape(-1, 2),
        length_m=np.array(lengths),
        speed_limit_mps=np.array(speeds),
    )
    return graph, np.array(new_speeds)


def _reference(graph: LinkGraph, speeds: np.ndarray | None = None) -> np.ndarray:
    """All-pairs costs by networkx: an arc i -> j costs the traversal time of j."""
    link_time = graph.link_time_s(speeds)
    g = nx.DiGraph()
    g.add_nodes_from(range(graph.n_links))
    for a, b in zip(graph.tails, graph.indices, strict=True):
        g.add_edge(int(a), int(b), weight=float(link_time[b]))
    out = np.full((graph.n_links, graph.n_links), np.inf)
    for source, lengths in nx.all_pairs_dijkstra_path_length(g):
        for target, value in lengths.items():
            out[source, target] = value
    return out


@settings(max_examples=60, deadline=None)
@given(random_graphs())
def test_forward_reverse_between_match_networkx(case: tuple[LinkGraph, np.ndarray]) -> None:
    graph, _ = case
    oracle = TravelTimeOracle(graph)
    ref = _reference(graph)
    everyone = np.arange(graph.n_links)
    np.testing.assert_allclose(oracle.from_links(everyone), ref, rtol=1e-9)
    # to_links row r holds the cost from every link to target r: the transpose.
    np.testing.assert_allclose(oracle.to_links(everyone), ref.T, rtol=1e-9)
    sources, targets = everyone[::2], everyone[1::3]
    np.testing.assert_allclose(oracle.between(sources, targets), ref[np.ix_(sources, targets)])
    np.testing.assert_allclose(oracle.between(targets, sources), ref[np.ix_(targets, sources)])


@settings(max_examples=60, deadline=None)
@given(random_graphs(), st.data())
def test_paired_costs_match_networkx(case: tuple[LinkGraph, np.ndarray], data: st.DataObject
                                     ) -> None:  # fmt: skip
    graph, speeds = case
    oracle = TravelTimeOracle(graph)
    oracle.set_speeds(speeds)
    ref = _reference(graph, speeds)
    links = st.integers(0, graph.n_links - 1)
    sources = np.array(data.draw(st.lists(links, max_size=12)), dtype=np.int64)
    targets = np.array(data.draw(st.lists(links, min_size=sources.size, max_size=sources.size)),
                       dtype=np.int64)  # fmt: skip
    # Unreachable pairs (inf) included; a pair repeated, or a link its own target, too.
    np.testing.assert_allclose(oracle.paired(sources, targets), ref[sources, targets],
                               rtol=1e-9)  # fmt: skip
    with pytest.raises(ValueError, match="sources for"):
        oracle.paired([0], [])


@settings(max_examples=60, deadline=None)
@given(random_graphs(), st.floats(0.0, 100.0))
def test_bounded_search(case: tuple[LinkGraph, np.ndarray], limit_s: float) -> None:
    graph, _ = case
    oracle = TravelTimeOracle(graph)
    ref = _reference(graph)
    expected = np.where(ref <= limit_s, ref, np.inf)
    everyone = np.arange(graph.n_links)
    np.testing.assert_allclose(oracle.from_links(everyone, limit_s=limit_s), expected)
    np.testing.assert_allclose(oracle.to_links(everyone, limit_s=limit_s), expected.T)


@settings(max_examples=40, deadline=None)
@given(random_graphs())
def test_set_speeds_swaps_weights(case: tuple[LinkGraph, np.ndarray]) -> None:
    graph, new_speeds = case
    oracle = TravelTimeOracle(graph)
    oracle.set_speeds(new_speeds)
    ref = _reference(graph, new_speeds)
    everyone = np.arange(graph.n_links)
    np.testing.assert_allclose(oracle.from_links(everyone), ref, rtol=1e-9)
    np.testing.assert_allclose(oracle.to_links(everyone), ref.T, rtol=1e-9)
    np.testing.assert_allclose(oracle.all_pairs(chunk_size=4), ref, rtol=1e-6)
    oracle.set_speeds(None)
    np.testing.assert_allclose(oracle.from_links(everyone), _reference(graph), rtol=1e-9)


def test_all_pairs_process_pool_matches_single_process() -> None:
    rng = np.random.default_rng(7)
    n = 120
    arcs = np.column_stack([rng.integers(0, n, 600), rng.integers(0, n, 600)])
    arcs = arcs[arcs[:, 0] != arcs[:, 1]]
    graph = LinkGraph.from_arcs(
        arcs, length_m=rng.uniform(10, 400, n), speed_limit_mps=rng.uniform(5, 30, n)
    )
    oracle = TravelTimeOracle(graph)
    single = oracle.all_pairs(chunk_size=17, processes=1)
    pooled = oracle.all_pairs(chunk_size=17, processes=2)
    assert single.dtype == np.float32
    np.testing.assert_array_equal(single, pooled)
    np.testing.assert_allclose(single, _reference(graph), rtol=1e-6)
    wide = oracle.all_pairs(chunk_size=50, processes=2, dtype=np.float64)
    np.testing.assert_allclose(wide, _reference(graph), rtol=1e-12)


def test_capacity_weighting_uses_eq5() -> None:
    graph = LinkGraph.from_arcs(
        [(0, 1), (1, 2)],
        length_m=np.array([100.0, 200.0, 300.0]),
        speed_limit_mps=np.array([10.0, 10.0, 10.0]),
        lanes=np.array([1, 2, 1]),
    )
    oracle = TravelTimeOracle(graph, weighting="capacity")
    # 0 -> 1: (10/1 + 20/2)/2 = 10; 1 -> 2: (20/2 + 30/1)/2 = 20
    assert oracle.from_links([0])[0].tolist() == pytest.approx([0.0, 10.0, 30.0])


def test_bad_indices_and_limits() -> None:
    graph = LinkGraph.from_arcs([(0, 1)], length_m=np.ones(2), speed_limit_mps=np.ones(2))
    oracle = TravelTimeOracle(graph)
    with pytest.raises(IndexError):
        oracle.from_links([2])
    with pytest.raises(ValueError):
        oracle.from_links([0], limit_s=-1.0)
    with pytest.raises(ValueError):
        oracle.set_speeds(np.ones(3))


def test_compiled_bounded_searches_match_scipy(style_graph) -> None:
    oracle = TravelTimeOracle(style_graph)
    rng = np.random.default_rng(5)
    targets = rng.choice(style_graph.n_links, 40, replace=False)
    limits = rng.uniform(30, 900, targets.size)
    ours = oracle.to_links_within(targets, limits)
    for k, t in enumerate(targets):
        np.testing.assert_allclose(ours[k], oracle.to_links([t], limit_s=limits[k])[0])
    # Stopping early still gives the exact time for every needed source.
    full = oracle.to_links(targets)
    needed = [rng.choice(style_graph.n_links, 6) for _ in targets]
    early = oracle.to_links_within(targets, np.inf, needed)
    for k in range(targets.size):
        np.testing.assert_allclose(early[k][needed[k]], full[k][needed[k]])
    assert np.isinf(early).sum() > 0  # and it did stop early somewhere
    # Into given rows of a table: the same rows, and the other rows left alone.
    table = np.full((targets.size + 3, style_graph.n_links), -1.0)
    rows = rng.permutation(targets.size + 3)[: targets.size]
    assert oracle.to_links_within(targets, limits, out=table, rows=rows) is table
    np.testing.assert_array_equal(table[rows], ours)
    others = np.setdiff1d(np.arange(table.shape[0]), rows)
    assert np.all(table[others] == -1.0)
    for bad in ([0, 0], [-1, 3], [0, table.shape[0]]):
        with pytest.raises(ValueError):
            oracle.to_links_within(targets[:2], limits[:2], out=table, rows=bad)


@pytest.mark.parametrize("seed", range(5))
def test_the_heap_pops_in_sorted_order(seed: int) -> None:
    """Pushes and pops interleaved at random, with repeated keys: every pop is the
    smallest key left, with a value pushed with that key (a list of the pairs kept
    beside the heap says which)."""
    from cosim.paths import heap_pop, heap_push

    rng = np.random.default_rng(seed)
    heap_d, heap_v = np.empty(2000), np.empty(2000, np.int64)
    size, left = 0, []
    for step in range(3000):
        if size < heap_d.size and (not left or rng.random() < 0.55):
            key = float(rng.integers(0, 200)) / 4
            size = heap_push(heap_d, heap_v, size, key, step)
            left.append((key, step))
        else:
            d, v, size = heap_pop(heap_d, heap_v, size)
            # The smallest key, with a value pushed with it (ties pop in any order).
            assert d == min(left)[0]
            left.remove((d, v))
    assert size == len(left)


@pytest.mark.parametrize("seed", range(12))
def test_deadline_searches_match_networkx_on_ties(seed: int) -> None:
    """The deadline searches' radix heap, where many links share a time, some take no
    time, and times span many powers of two: the exact times within each limit, and
    every needed source's time when a search may stop early."""
    rng = np.random.default_rng(seed)
    n = 300
    arcs = np.unique(rng.integers(0, n, (1200, 2)), axis=0)
    arcs = arcs[arcs[:, 0] != arcs[:, 1]]
    graph = LinkGraph.from_arcs(arcs, length_m=np.ones(n), speed_limit_mps=np.ones(n))
    times = rng.choice([0.0, 1.0, 2.0, 3.0, 0.5, 1e-300, 1e6, 2.0**40], n,
                       p=[0.1, 0.3, 0.2, 0.2, 0.1, 0.04, 0.03, 0.03])  # fmt: skip
    oracle = TravelTimeOracle(graph)
    oracle.set_link_times(times)
    g = nx.DiGraph()
    g.add_nodes_from(range(n))
    for a, b in zip(graph.tails, graph.indices, strict=True):
        g.add_edge(int(b), int(a), weight=float(times[b]))  # reversed: searches into targets
    targets = rng.choice(n, 8, replace=False)
    limits = rng.choice([0.0, 1.0, 2.5, 7.0, 12.0, np.inf], targets.size)
    needed = [rng.choice(n, 5) for _ in targets]
    full = oracle.to_links_within(targets, limits)
    early = oracle.to_links_within(targets, np.inf, needed)
    for k, t in enumerate(targets.tolist()):
        exact = np.full(n, np.inf)
        for link, value in nx.single_source_dijkstra_path_length(g, t).items():
            exact[link] = value
        np.testing.assert_allclose(full[k], np.where(exact <= limits[k], exact, np.inf),
                                   rtol=1e-12)  # fmt: skip
        np.testing.assert_allclose(early[k][needed[k]], exact[needed[k]], rtol=1e-12)


@pytest.mark.parametrize("timed", [False, True])
def test_a_needed_source_beyond_its_own_time_need_not_be_settled(style_graph, timed) -> None:
    """With a time per needed source, a source within its time comes back exact (scipy's,
    or the deadline search's without those times), one beyond it never less than
    exact; and the searches do stop sooner than they would for every source."""
    oracle = TravelTimeOracle(style_graph)
    rng = np.random.default_rng(11)
    t_now = None
    if timed:
        base = oracle.link_time_s[:, None]
        oracle.set_time_dependent(base * rng.uniform(0.5, 2.0, (base.size, 20)),
                                  t0_s=61_800.0, bin_s=60.0)  # fmt: skip
        t_now = 62_100.0
    targets = rng.choice(style_graph.n_links, 60, replace=False)
    limits = rng.uniform(300, 900, targets.size)
    needed = [rng.choice(style_graph.n_links, 8) for _ in targets]
    within = [rng.uniform(-50, 500, 8) for _ in targets]
    if timed:
        exact = oracle.to_links_within(targets, limits, t_now_s=t_now)
    else:
        exact = np.where(oracle.to_links(targets) <= limits[:, None], oracle.to_links(targets),
                         np.inf)  # fmt: skip
    every = oracle.to_links_within(targets, limits, needed, t_now_s=t_now)
    got = oracle.to_links_within(targets, limits, needed, t_now_s=t_now,
                                 needed_within_s=within)  # fmt: skip
    n_within = n_beyond = 0
    for k in range(targets.size):
        want, have = exact[k][needed[k]], got[k][needed[k]]
        np.testing.assert_allclose(every[k][needed[k]], want)
        inside = want <= within[k]
        np.testing.assert_allclose(have[inside], want[inside])
        assert np.all(have[~inside] >= want[~inside] - 1e-9)
        n_within += int(inside.sum())
        n_beyond += int((np.isfinite(want) & ~inside).sum())
    assert n_within > 50 and n_beyond > 50
    assert np.isfinite(got).sum() < 0.8 * np.isfinite(every).sum()
    with pytest.raises(ValueError):
        oracle.to_links_within(targets, limits, needed, needed_within_s=within[:-1])


@settings(max_examples=60, deadline=None)
@given(random_graphs())
def test_path_is_a_walk_of_the_shortest_cost(case: tuple[LinkGraph, np.ndarray]) -> None:
    """Each path follows arcs of the graph, and its cost (the links after the first) is
    networkx's shortest-path cost; unreachable targets give no path."""
    graph, speeds = case
    oracle = TravelTimeOracle(graph)
    oracle.set_link_times(graph.link_time_s(speeds))
    ref = _reference(graph, speeds)
    arcs = set(zip(graph.tails.tolist(), graph.indices.tolist(), strict=True))
    link_time = graph.link_time_s(speeds)
    for a in range(graph.n_links):
        for b in range(graph.n_links):
            path = oracle.path(a, b)
            if not np.isfinite(ref[a, b]):
                assert path == []
                continue
            assert path[0] == a and path[-1] == b
            assert all((u, v) in arcs for u, v in itertools.pairwise(path))
            assert sum(link_time[v] for v in path[1:]) == pytest.approx(ref[a, b], rel=1e-9)


@st.composite
def timed_graphs(draw: st.DrawFn, *, growing: bool) -> tuple[LinkGraph, np.ndarray]:
    """A small random graph with binned link times (12 s bins from t = 0): any times,
    or (`growing`) times that never fall from one bin to the next, which are FIFO."""
    n = draw(st.integers(min_value=2, max_value=7))
    pairs = [(a, b) for a in range(n) for b in range(n) if a != b]
    arcs = draw(st.lists(st.sampled_from(pairs), min_size=1, max_size=16, unique=True))
    raw = draw(st.lists(st.integers(1, 30), min_size=n * 6, max_size=n * 6))
    times = np.array(raw, dtype=np.float64).reshape(n, 6)
    if growing:
        times = np.maximum.accumulate(times, axis=1)
    graph = LinkGraph.from_arcs(np.array(arcs, np.int64), length_m=np.ones(n),
                                speed_limit_mps=np.ones(n))  # fmt: skip
    return graph, times


def _simple_paths(graph: LinkGraph, source: int, target: int) -> list[list[int]]:
    g = nx.DiGraph(list(zip(graph.tails.tolist(), graph.indices.tolist(), strict=True)))
    g.add_nodes_from(range(graph.n_links))
    if source == target:
        return [[source]]
    return [list(p) for p in nx.all_simple_paths(g, source, target)]


def _time_on(times: np.ndarray, link: int, t: float) -> float:
    k = min(max(int(t // 12.0), 0), times.shape[1] - 1)
    return float(times[link, k])


def _grid(lo: float, hi: float) -> np.ndarray:
    """Every multiple of 0.01 s in [lo, hi], each the float nearest it (no drift)."""
    return np.arange(np.ceil(lo * 100 - 1e-6), np.floor(hi * 100 + 1e-6) + 1) / 100.0


def _latest_leave_by_scan(times: np.ndarray, path: list[int], deadline: float) -> float:
    """The latest time one may leave the end of path[0] and reach the end of path[-1]
    by `deadline`, driving on without a stop, scanning departures on a 0.01 s grid
    (the bins are whole seconds)."""
    best = -np.inf
    for depart in _grid(-40.0, deadline):
        t = depart
        for link in path[1:]:
            t += _time_on(times, link, t)
        if t <= deadline + 1e-9:
            best = depart
    return best


def _latest_leave_with_waits(times: np.ndarray, path: list[int], deadline: float) -> float:
    """As `_latest_leave_by_scan`, where one may also wait at the end of a link: from
    the last link back, the latest grid entry that still leaves the link in time."""
    leave_by = deadline
    for link in reversed(path[1:]):
        grid = _grid(-40.0, leave_by)
        bins = np.clip(grid // 12.0, 0, times.shape[1] - 1).astype(int)
        fits = grid[grid + times[link, bins] <= leave_by + 1e-9]
        if fits.size == 0:
            return -np.inf
        leave_by = float(fits[-1])
    return leave_by


def _check_deadline_search(case: tuple[LinkGraph, np.ndarray], deadline_s: int,
                           latest_on_path: Callable[..., float]) -> np.ndarray:  # fmt: skip
    """Assert the search's time from each source is the deadline minus the best
    `latest_on_path` over every simple path (inf if none leaves after now)."""
    graph, times = case
    oracle = TravelTimeOracle(graph)
    oracle.set_time_dependent(times, t0_s=0.0, bin_s=12.0)
    t_now, target = -20.0, 0
    got = oracle.to_links_within([target], [deadline_s - t_now], t_now_s=t_now)[0]
    for source in range(graph.n_links):
        latest = max((latest_on_path(times, p, deadline_s)
                      for p in _simple_paths(graph, source, target)), default=-np.inf)  # fmt: skip
        if latest < t_now:  # not even leaving now makes it: beyond the limit
            assert np.isinf(got[source])
        else:
            assert got[source] == pytest.approx(deadline_s - latest, abs=0.011)
    # No deadline, no time to take the links at: the static weights.
    unbounded = oracle.to_links_within([target], [np.inf], t_now_s=t_now)
    np.testing.assert_allclose(unbounded, oracle.to_links([target]))
    return got


@settings(max_examples=40, deadline=None)
@given(timed_graphs(growing=True), st.integers(0, 80))
def test_deadline_search_matches_the_latest_departure_over_all_paths(
    case: tuple[LinkGraph, np.ndarray], deadline_s: int
) -> None:
    """FIFO binned times: a source's time into a target is its deadline minus the
    latest departure that still makes it, over every simple path (a grid scan)."""
    _check_deadline_search(case, deadline_s, _latest_leave_by_scan)


def test_an_entry_capped_at_a_bins_end_leaves_the_link_before_it_before_that_end() -> None:
    """Links 3 -> 4 -> 0 into target 0 by t = 49, 12 s bins: link 0 takes 1 s when
    entered before 48 and 2 s from 48, so it must be entered before 48. Link 4 takes
    13 s when entered in [24, 36) and 12 s in [36, 48): left before 48, it is entered
    before 35 (entered at 36 it is left at 48, too late). So leaving link 3 takes 14 s
    before the deadline, not the 13 s that entering link 0 at 48 itself would give
    (a case hypothesis found)."""
    times = np.ones((6, 6))
    times[0, 4] = 2.0
    times[4, 2:4] = (13.0, 12.0)
    graph = LinkGraph.from_arcs(np.array([(0, 1), (0, 2), (0, 3), (3, 4), (4, 0)]),
                                length_m=np.ones(6), speed_limit_mps=np.ones(6))  # fmt: skip
    oracle = TravelTimeOracle(graph)
    oracle.set_time_dependent(times, t0_s=0.0, bin_s=12.0)
    got = oracle.to_links_within([0], [69.0], t_now_s=-20.0)[0]
    assert got[4] == pytest.approx(1.0, abs=1e-3) and got[3] == pytest.approx(14.0, abs=1e-3)


@settings(max_examples=40, deadline=None)
@given(timed_graphs(growing=False), st.integers(0, 80))
def test_deadline_search_on_any_binned_times_allows_waits_and_never_overstates(
    case: tuple[LinkGraph, np.ndarray], deadline_s: int
) -> None:
    """Binned times that may fall (not FIFO): the search is exact for a driver who may
    wait at a link's end, so it never gives more time than driving on needs."""
    got = _check_deadline_search(case, deadline_s, _latest_leave_with_waits)
    graph, times = case
    for source in range(graph.n_links):
        no_wait = max((_latest_leave_by_scan(times, p, deadline_s)
                       for p in _simple_paths(graph, source, 0)),
                      default=-np.inf)  # fmt: skip
        if no_wait >= -20.0:
            assert got[source] <= deadline_s - no_wait + 0.011


@settings(max_examples=40, deadline=None)
@given(timed_graphs(growing=True), st.integers(-10, 60))
def test_timed_path_is_the_earliest_arrival_over_all_paths(
    case: tuple[LinkGraph, np.ndarray], depart_s: int
) -> None:
    """FIFO binned times: the timed path arrives when the best simple path does, and
    arrives when its own links, taken in turn, say."""
    graph, times = case
    oracle = TravelTimeOracle(graph)
    oracle.set_time_dependent(times, t0_s=0.0, bin_s=12.0)
    for source in range(graph.n_links):
        for target in range(graph.n_links):
            arrivals = []
            for p in _simple_paths(graph, source, target):
                t = float(depart_s)
                for link in p[1:]:
                    t += _time_on(times, link, t)
                arrivals.append(t)
            path, arrive = oracle.timed_path(source, target, depart_s=depart_s)
            if not arrivals:
                assert path == [] and np.isinf(arrive)
                continue
            assert arrive == pytest.approx(min(arrivals))
            t = float(depart_s)
            for link in path[1:]:
                t += _time_on(times, link, t)
            assert t == pytest.approx(arrive) and path[0] == source and path[-1] == target
    # Without a departure time the static weights still rule.
    assert oracle.path(0, 0) == [0]


@settings(max_examples=2000, deadline=None)
@given(st.one_of(st.floats(-1e6, 1e6), st.integers(-3000, 3000).map(lambda k: k * 300.0),
                 st.integers(-3000, 3000).map(lambda k: k * 300.0 + 1e-11),
                 st.integers(-3000, 3000).map(lambda k: k * 0.1)),
       st.sampled_from([300.0, 60.0, 0.1, 7.3, 900.0, 1.0, 1e-3, 3e-7]))  # fmt: skip
def test_the_compiled_floor_division_is_pythons(x: float, y: float) -> None:
    """The searches' bin of a time: Python's floor division, near whole quotients too."""
    assert _floor_div(x, y) == int(x // y)
