"""Scoring a partition (paper Fig. 5-6): travel time from trip locations to region centres."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cosim.paths import TravelTimeOracle


def centre_links(
    coords: NDArray[np.float64],
    means: NDArray[np.float64],
    link_region: NDArray[np.int64] | None = None,
) -> NDArray[np.int64]:
    """For each cluster mean, the link whose coordinates are nearest it (same space).

    With `link_region`, only the cluster's own links are candidates, so that a
    centre always lies in its region (the nearest link overall may not).
    """
    d2 = (
        np.einsum("ij,ij->i", means, means)[:, None]
        - 2.0 * means @ coords.T
        + np.einsum("ij,ij->i", coords, coords)[None, :]
    )
    if link_region is not None:
        own = link_region[None, :] == np.arange(means.shape[0])[:, None]
        d2 = np.where(own | ~own.any(axis=1, keepdims=True), d2, np.inf)
    return np.argmin(d2, axis=1).astype(np.int64)


def regions_by_travel_time(
    oracle: TravelTimeOracle, centres: NDArray[np.int64], fallback: NDArray[np.int64]
) -> NDArray[np.int64]:
    """Each link's region: the centre it reaches soonest, so that no link is nearer
    another region's centre than its own; a link that reaches none keeps `fallback`."""
    to_centre = oracle.to_links(centres)
    reachable = np.isfinite(to_centre).any(axis=0)
    return np.where(reachable, np.argmin(to_centre, axis=0), fallback).astype(np.int64)


def network_medoids(
    oracle: TravelTimeOracle, point_links: NDArray[np.int64], link_region: NDArray[np.int64],
    centres: NDArray[np.int64],
) -> NDArray[np.int64]:
    """Each region's medoid: of the links its trip ends lie on, the one they reach
    soonest on average. A region without trip ends keeps its centre from `centres`."""
    regions = link_region[point_links]
    medoids = np.asarray(centres, np.int64).copy()
    for k in range(medoids.size):
        ends = point_links[regions == k]
        cand = np.unique(ends)
        if cand.size == 0:
            continue
        # One reverse search per candidate, stopped once the region's own links are
        # settled: regions are local, so most searches end long before the network does.
        to_cand = oracle.to_links_within(cand, np.inf, [cand] * cand.size)
        mean_s = to_cand[:, ends].mean(axis=1)
        medoids[k] = cand[int(np.argmin(mean_s))]
    return medoids


def construct_regions(
    oracle: TravelTimeOracle, point_links: NDArray[np.int64], link_region: NDArray[np.int64],
    centres: NDArray[np.int64], *, centre: str, link_rule: str,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """A grouping's final regions and centres under `partition.centre` and
    `partition.link_rule`: the medoid moves the centres first, then the travel-time
    rule gives each link to the centre it reaches soonest. The same steps serve any
    grouping, so that a baseline can be given the same construction."""
    if centre == "medoid":
        centres = network_medoids(oracle, point_links, link_region, centres)
    if link_rule == "travel_time":
        link_region = regions_by_travel_time(oracle, centres, link_region)
    return link_region, centres


@dataclass(frozen=True)
class Score:
    mean_tt_to_center_s: float  # over all trip locations
    std_cluster_tt_s: float  # spread of the per-cluster means
    per_cluster_s: NDArray[np.float64]  # mean per cluster (clusters with trip locations)


def score_partition(
    oracle: TravelTimeOracle,
    point_links: NDArray[np.int64],
    link_region: NDArray[np.int64],
    centres: NDArray[np.int64],
) -> Score:
    """Mean travel time from each trip location (a link) to its region's centre link."""
    regions = link_region[point_links]
    # One reverse search per centre: the time from every link to it.
    to_centre = oracle.to_links(centres)
    tt = to_centre[regions, point_links]
    if not np.all(np.isfinite(tt)):
        raise ValueError("some trip location cannot reach its region's centre")
    per_cluster = np.array([tt[regions == k].mean() for k in np.unique(regions)])
    return Score(float(tt.mean()), float(per_cluster.std()), per_cluster)
