"""The synthetic weekday evening rush.

Trips are of three purposes: home-bound (work-type locations -> residential),
their reverse (residential -> work-type), and other trips (any location to
any location, malls included). Each trip end is, with probability
`diffuse_share`, a link drawn over the whole network by length instead of a
location. Departure times follow the demand profile over the window. Every
trip keeps the name of the location each of its ends was drawn from
("diffuse" otherwise): the ground truth the partition is scored against. A
random share `mod_share` of the trips are the fleet's requests; the rest are
background traffic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cosim.config import DemandConfig
from cosim.demand.locations import Cluster
from cosim.errors import DemandError
from cosim.graph import LinkGraph

DIFFUSE = "diffuse"
WORK_KINDS = ("offices", "campus", "medical", "downtown")
HOME_KINDS = ("residential",)
HOME_BOUND_SHARE = 0.65  # of all trips: the commute, in either direction
PEAK_AMPLITUDE = 0.08  # evening_peak: the rate at the peak is this much above the ends


@dataclass(frozen=True)
class Trips:
    """Trips of the demand window, sorted by departure time (columns aligned)."""

    t_s: NDArray[np.float64]
    origin: NDArray[np.int64]
    destination: NDArray[np.int64]
    origin_label: NDArray[np.str_]
    destination_label: NDArray[np.str_]
    is_mod: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.t_s.size)

    def subset(self, mask: NDArray[np.bool_]) -> Trips:
        return Trips(
            self.t_s[mask], self.origin[mask], self.destination[mask],
            self.origin_label[mask], self.destination_label[mask], self.is_mod[mask],
        )  # fmt: skip


def profile_density(profile: str, u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Relative departure rate at fractions `u` in [0, 1] of the window."""
    if profile == "flat":
        return np.ones_like(u)
    if profile == "evening_peak":
        return 1.0 + PEAK_AMPLITUDE * np.sin(np.pi * u)
    raise DemandError(f"demand.profile: unknown profile {profile!r}")


def departure_times(
    n: int, *, begin_s: float, end_s: float, profile: str, rng: np.random.Generator
) -> NDArray[np.float64]:
    """`n` sorted departure times drawn from the profile by inverse CDF."""
    grid = np.linspace(0.0, 1.0, 1001)
    density = profile_density(profile, grid)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]))])
    cdf /= cdf[-1]
    u = np.interp(rng.random(n), cdf, grid)
    return np.sort(begin_s + u * (end_s - begin_s))


def generate_trips(
    graph: LinkGraph, clusters: list[Cluster], config: DemandConfig, *, seed: int | None = None
) -> Trips:
    """All trips of the window (MoD and background), reproducible for a seed."""
    rng = np.random.default_rng(config.seed if seed is None else seed)
    hours = (config.end_s - config.begin_s) / 3600.0
    n = round(config.trips_per_hour * hours)
    if n < 1:
        raise DemandError(
            f"demand.trips_per_hour={config.trips_per_hour:g} gives no trip in the window"
        )
    t_s = departure_times(
        n, begin_s=config.begin_s, end_s=config.end_s, profile=config.profile, rng=rng
    )

    by_kind = _cluster_groups(clusters)
    home_bound = rng.random(n) < HOME_BOUND_SHARE
    reverse = home_bound & (rng.random(n) < config.reverse_share)
    if not (by_kind["work"] and by_kind["home"]):
        home_bound[:] = False  # a network without both kinds has only "other" trips
        reverse[:] = False
    origin_group = np.where(home_bound, np.where(reverse, "home", "work"), "any")
    dest_group = np.where(home_bound, np.where(reverse, "work", "home"), "any")

    length_p = graph.length_m / graph.length_m.sum()
    origin, origin_label = _draw_ends(origin_group, by_kind, length_p, config.diffuse_share, rng)
    dest, dest_label = _draw_ends(dest_group, by_kind, length_p, config.diffuse_share, rng)
    # A trip to its own link is no trip: redraw those destinations.
    for _ in range(100):
        same = np.flatnonzero(origin == dest)
        if same.size == 0:
            break
        redraw, redraw_label = _draw_ends(
            dest_group[same], by_kind, length_p, config.diffuse_share, rng
        )
        dest[same], dest_label[same] = redraw, redraw_label
    else:
        raise DemandError("could not draw trips with destination != origin")
    is_mod = rng.random(n) < config.mod_share
    # Labels stay object arrays until here, so a redrawn end never truncates a name.
    return Trips(t_s, origin, dest, origin_label.astype(str), dest_label.astype(str), is_mod)


def _cluster_groups(clusters: list[Cluster]) -> dict[str, list[Cluster]]:
    return {
        "work": [c for c in clusters if c.location.kind in WORK_KINDS],
        "home": [c for c in clusters if c.location.kind in HOME_KINDS],
        "any": list(clusters),
    }


def _draw_ends(
    groups: NDArray[np.str_],
    by_kind: dict[str, list[Cluster]],
    length_p: NDArray[np.float64],
    diffuse_share: float,
    rng: np.random.Generator,
) -> tuple[NDArray[np.int64], NDArray[np.object_]]:
    """One trip end per entry of `groups` ('work', 'home' or 'any'), with its label."""
    n = groups.size
    links = np.empty(n, dtype=np.int64)
    labels = np.full(n, DIFFUSE, dtype=object)  # object: names of any length
    diffuse = rng.random(n) < diffuse_share if by_kind["any"] else np.ones(n, dtype=bool)
    for group, members in by_kind.items():
        rows = np.flatnonzero((groups == group) & ~diffuse)
        if rows.size == 0:
            continue
        weights = np.array([c.location.weight for c in members])
        pick = rng.choice(len(members), size=rows.size, p=weights / weights.sum())
        for k, cluster in enumerate(members):
            at = rows[pick == k]
            links[at] = rng.choice(cluster.links, size=at.size, p=cluster.probabilities)
            labels[at] = cluster.location.name
    rows = np.flatnonzero(diffuse)
    links[rows] = rng.choice(length_p.size, size=rows.size, p=length_p)
    return links, labels
