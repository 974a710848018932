"""The realized ruler: the profile by hand, and the time-dependent search against
every simple path of small random graphs (networkx)."""

from __future__ import annotations

import networkx as nx
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.graph import LinkGraph
from cosim.ruler import MAX_GAP_BINS, LinkTimeProfile, direct_times_s, realized_profile
from cosim.traffic.traversals import BACKGROUND, Traversals


def test_profile_means_entries_per_bin_and_fills_gaps_near_them() -> None:
    free = np.array([10.0, 5.0])
    tr = Traversals(
        link=np.array([0, 0, 0, 0, 1]),
        t_in_s=np.array([0.0, 30.0, 130.0, 70.0, 10.0]),
        t_out_s=np.array([40.0, 110.0, 150.0, np.nan, 15.0]),  # nan: still on it
        vehicle=np.array([BACKGROUND, BACKGROUND, BACKGROUND, BACKGROUND, 2]),  # 2: a taxi
    )
    prof = realized_profile(tr, free, t0_s=0.0, t1_s=60.0 * 12, bin_s=60.0)
    # bin 0: (40 + 80) / 2; bin 2: 20; bin 1 between them: interpolated; beyond bin 2 + gap:
    # free flow. Link 1 saw only a taxi (its stops count in its time): free flow throughout.
    assert prof.times_s[0, 0] == 60.0 and prof.times_s[0, 2] == 20.0
    assert prof.times_s[0, 1] == 40.0
    assert np.all(prof.times_s[0, 3 : 3 + MAX_GAP_BINS] == 20.0)
    assert np.all(prof.times_s[0, 3 + MAX_GAP_BINS :] == 10.0)
    assert np.all(prof.times_s[1] == 5.0)
    assert prof.at(-100.0)[0] == 60.0 and prof.at(1e9)[0] == 10.0  # the edge bins hold on


@st.composite
def td_cases(draw: st.DrawFn) -> tuple[LinkGraph, LinkTimeProfile, int, int, float]:
    n = draw(st.integers(2, 7))
    pairs = [(a, b) for a in range(n) for b in range(n) if a != b]
    arcs = draw(st.lists(st.sampled_from(pairs), min_size=1, max_size=20, unique=True))
    graph = LinkGraph.from_arcs(np.array(arcs, np.int64).reshape(-1, 2),
                                length_m=np.full(n, 100.0), speed_limit_mps=np.full(n, 10.0))
    n_bins = draw(st.integers(1, 6))
    # Non-decreasing in time per link: FIFO, where label setting is exact.
    steps = draw(st.lists(st.floats(0.0, 80.0), min_size=n * n_bins, max_size=n * n_bins))
    base = draw(st.lists(st.floats(1.0, 100.0), min_size=n, max_size=n))
    times = np.array(base)[:, None] + np.cumsum(np.array(steps).reshape(n, n_bins), axis=1)
    prof = LinkTimeProfile(0.0, 50.0, times)
    src = draw(st.integers(0, n - 1))
    dst = draw(st.integers(0, n - 1))
    t = draw(st.floats(-20.0, 400.0))
    return graph, prof, src, dst, t


def _arrive(prof: LinkTimeProfile, path: list[int], t: float) -> float:
    for link in path:
        t += float(prof.at(t)[link])
    return t


@settings(max_examples=150, deadline=None)
@given(td_cases())
def test_time_dependent_search_matches_every_simple_path(case) -> None:
    graph, prof, src, dst, t = case
    got = direct_times_s(graph, prof, np.array([src]), np.array([dst]), np.array([t]))[0]
    g = nx.DiGraph(list(zip(graph.tails.tolist(), graph.indices.tolist(), strict=True)))
    g.add_nodes_from(range(graph.n_links))
    if src == dst:
        best = _arrive(prof, [src], t) - t
    else:
        paths = list(nx.all_simple_paths(g, src, dst))
        best = min((_arrive(prof, p, t) - t for p in paths), default=np.inf)
    assert np.isclose(got, best) or (np.isinf(got) and np.isinf(best))


def test_search_takes_each_link_at_the_time_it_is_reached() -> None:
    """A chain 0 -> 1 -> 2 whose link 2 slows down from t = 100: a start at 0 reaches
    it before the change, a start at 60 after it."""
    graph = LinkGraph.from_arcs(np.array([[0, 1], [1, 2]]), length_m=np.full(3, 1.0),
                                speed_limit_mps=np.full(3, 1.0))  # fmt: skip
    times = np.array([[20.0, 20.0], [20.0, 20.0], [10.0, 300.0]])
    prof = LinkTimeProfile(0.0, 100.0, times)
    out = direct_times_s(graph, prof, np.array([0, 0]), np.array([2, 2]), np.array([0.0, 60.0]))
    assert out.tolist() == [50.0, 340.0]
