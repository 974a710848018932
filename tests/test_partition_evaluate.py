"""Region centres and link rules against networkx on random graphs."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.graph import LinkGraph
from cosim.partition.evaluate import construct_regions, network_medoids
from cosim.paths import TravelTimeOracle
from tests.test_paths import _reference  # networkx all-pairs: t[a, b] from a to b


@st.composite
def grouped_graphs(draw: st.DrawFn) -> tuple[LinkGraph, np.ndarray, np.ndarray, int]:
    """A strongly connected random graph (a ring plus chords) with trip ends on its
    links and a random grouping of the links into k regions."""
    n = draw(st.integers(4, 12))
    ring = [(a, (a + 1) % n) for a in range(n)]
    pairs = [(a, b) for a in range(n) for b in range(n) if a != b and (a, b) not in ring]
    chords = draw(st.lists(st.sampled_from(pairs), max_size=12, unique=True))
    lengths = draw(st.lists(st.integers(5, 400), min_size=n, max_size=n))
    graph = LinkGraph.from_arcs(np.array(ring + chords, np.int64),
                                length_m=np.array(lengths, np.float64),
                                speed_limit_mps=np.full(n, 10.0))  # fmt: skip
    k = draw(st.integers(1, min(4, n)))
    link_region = np.array(draw(st.lists(st.integers(0, k - 1), min_size=n, max_size=n)))
    ends = np.array(draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=30)), np.int64)
    return graph, link_region, ends, k


@settings(max_examples=40, deadline=None)
@given(grouped_graphs())
def test_medoids_are_the_trip_end_links_reached_soonest_on_average(
    case: tuple[LinkGraph, np.ndarray, np.ndarray, int],
) -> None:
    graph, link_region, ends, k = case
    centres = np.arange(k, dtype=np.int64)  # stand-ins, kept where a region has no ends
    medoids = network_medoids(TravelTimeOracle(graph), ends, link_region, centres)
    t = _reference(graph)
    for r in range(k):
        own = ends[link_region[ends] == r]
        if own.size == 0:
            assert medoids[r] == centres[r]
            continue
        assert medoids[r] in own
        best = min(t[own, c].mean() for c in np.unique(own))
        assert t[own, medoids[r]].mean() <= best + 1e-9


@settings(max_examples=25, deadline=None)
@given(grouped_graphs())
def test_the_constructed_regions_hold_each_link_nearest_its_centre(
    case: tuple[LinkGraph, np.ndarray, np.ndarray, int],
) -> None:
    graph, link_region, ends, k = case
    centres = np.arange(k, dtype=np.int64)
    oracle = TravelTimeOracle(graph)
    regions, built = construct_regions(oracle, ends, link_region, centres, centre="medoid",
                                       link_rule="travel_time")  # fmt: skip
    np.testing.assert_array_equal(built, network_medoids(oracle, ends, link_region, centres))
    t = _reference(graph)
    own = t[np.arange(graph.n_links), built[regions]]
    np.testing.assert_allclose(own, t[:, built].min(axis=1))
    # The baselines' own construction changes nothing.
    same = construct_regions(oracle, ends, link_region, centres, centre="mean",
                             link_rule="predictive")  # fmt: skip
    np.testing.assert_array_equal(same[0], link_region)
    np.testing.assert_array_equal(same[1], centres)
