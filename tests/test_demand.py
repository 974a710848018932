"""The synthetic evening rush: reproducible, at the paper's request rate, labelled."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import sumolib

from cosim.config import load_config
from cosim.demand.build import requests_per_epoch
from cosim.demand.locations import build_clusters, read_locations
from cosim.demand.requests import Requests
from cosim.demand.synthetic import DIFFUSE, HOME_KINDS, WORK_KINDS, generate_trips
from cosim.geo import Projection
from tests.conftest import ANN_ARBOR_STYLE


@pytest.fixture(scope="module")
def trips(style_graph, style_clusters):
    return generate_trips(style_graph, style_clusters, load_config().demand)


def test_same_seed_same_trips(style_graph, style_clusters, trips) -> None:
    again = generate_trips(style_graph, style_clusters, load_config().demand)
    for field in dataclasses.fields(trips):
        np.testing.assert_array_equal(getattr(again, field.name), getattr(trips, field.name))
    other = generate_trips(style_graph, style_clusters, load_config(None, ["demand.seed=9"]).demand)
    assert not np.array_equal(other.origin, trips.origin)


def test_default_request_rate(trips) -> None:
    mod = trips.subset(trips.is_mod)
    requests = Requests([str(k) for k in range(len(mod))], mod.t_s, mod.origin, mod.destination)
    d = load_config().demand
    per_epoch = requests_per_epoch(requests, begin_s=d.begin_s, end_s=d.end_s, epoch_s=30.0)
    assert 35 <= per_epoch.mean() <= 40
    assert np.all(np.diff(trips.t_s) >= 0)
    assert np.all((trips.t_s >= d.begin_s) & (trips.t_s < d.end_s))


def test_trips_are_trips(trips) -> None:
    assert np.all(trips.origin != trips.destination)


def test_ground_truth_labels(trips, style_clusters) -> None:
    names = {c.location.name for c in style_clusters}
    assert set(trips.origin_label) <= names | {DIFFUSE}
    assert set(trips.destination_label) == names | {DIFFUSE}
    diffuse = np.mean(trips.origin_label == DIFFUSE)
    assert diffuse == pytest.approx(load_config().demand.diffuse_share, abs=0.01)
    # A labelled end lies on one of its location's links.
    by_name = {c.location.name: set(c.links.tolist()) for c in style_clusters}
    for link, label in zip(trips.origin[:2000], trips.origin_label[:2000], strict=True):
        if label != DIFFUSE:
            assert link in by_name[label]


def test_evening_rush_direction(trips, style_clusters) -> None:
    kind = {c.location.name: c.location.kind for c in style_clusters}
    o = np.array([kind.get(x, "") for x in trips.origin_label])
    d = np.array([kind.get(x, "") for x in trips.destination_label])
    home_bound = np.sum(np.isin(o, WORK_KINDS) & np.isin(d, HOME_KINDS))
    reverse = np.sum(np.isin(o, HOME_KINDS) & np.isin(d, WORK_KINDS))
    assert home_bound > 2 * reverse > 0


def test_flat_and_peak_profiles(style_graph, style_clusters) -> None:
    def halves(profile: str) -> tuple[int, int]:
        c = load_config(None, [f"demand.profile={profile}", "demand.trips_per_hour=60000"]).demand
        t = generate_trips(style_graph, style_clusters, c).t_s - c.begin_s
        middle = np.sum((t > 900) & (t < 2700))
        return int(middle), int(t.size - middle)

    flat_mid, flat_ends = halves("flat")
    peak_mid, peak_ends = halves("evening_peak")
    assert abs(flat_mid - flat_ends) < 0.03 * (flat_mid + flat_ends)
    assert peak_mid > peak_ends * 1.02


def test_clusters_are_near_their_locations(style_graph, style_clusters) -> None:
    mid = style_graph.midpoints_m
    for cluster in style_clusters:
        gap = np.hypot(*(mid[cluster.centre_link] - np.array(cluster.location.xy_m)))
        assert gap < 300
        assert cluster.probabilities.sum() == pytest.approx(1.0)
        assert (
            cluster.probabilities.max()
            == cluster.probabilities[cluster.links == cluster.centre_link][0]
        )


def test_projection_matches_sumolib(style_graph) -> None:
    net = sumolib.net.readNet(str(ANN_ARBOR_STYLE / "network.net.xml.gz"))
    projection = Projection(style_graph)
    for lon, lat in [(-83.75, 42.28), (-83.70, 42.31), (-83.79, 42.235)]:
        ours = projection.to_xy([lon], [lat])[0]
        assert ours == pytest.approx(net.convertLonLat2XY(lon, lat), abs=0.01)
        assert projection.to_lonlat(ours)[0] == pytest.approx((lon, lat), abs=1e-9)


def test_locations_by_lon_lat_on_the_city_network(ann_arbor_city) -> None:
    from cosim.graph import load_link_graph

    city = load_link_graph(ann_arbor_city / "network.net.xml.gz")
    locations = read_locations(ANN_ARBOR_STYLE / "locations.csv", city)
    clusters = build_clusters(city, locations)
    assert len(clusters) == len(locations)
    assert all(len(c.links) > 0 for c in clusters)


def test_redrawn_destinations_keep_whole_labels(style_graph, style_clusters) -> None:
    # Clusters of one link each make origin == destination common, so many ends are redrawn.
    tiny = [
        dataclasses.replace(c, links=c.links[:1], probabilities=np.ones(1)) for c in style_clusters
    ]
    config = load_config(None, ["demand.trips_per_hour=5000", "demand.diffuse_share=0"]).demand
    trips = generate_trips(style_graph, tiny, config)
    names = {c.location.name for c in tiny}
    assert set(trips.destination_label) <= names
    assert set(trips.origin_label) <= names
