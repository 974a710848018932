"""Locations of interest and the clusters of links around them.

A location is a point with a kind, a weight and a spread. Its cluster is the
set of links within twice the spread in network distance (either direction)
of the link nearest the point, each weighted by a Gaussian kernel of that
distance: trips "at" a location start or end on one of these links.
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from cosim.errors import DemandError
from cosim.graph import LinkGraph
from cosim.paths import TravelTimeOracle

KINDS = ("downtown", "campus", "medical", "mall", "offices", "residential")


@dataclass(frozen=True)
class Location:
    name: str
    kind: str
    xy_m: tuple[float, float]
    weight: float
    spread_m: float


@dataclass(frozen=True)
class Cluster:
    """The links of one location and the probability of each."""

    location: Location
    centre_link: int
    links: NDArray[np.int64]
    probabilities: NDArray[np.float64]


def read_locations(path: str | Path, graph: LinkGraph) -> list[Location]:
    """Read a locations CSV (name, kind, weight, spread_m and lon,lat and/or x_m,y_m).

    lon/lat are used when both the file and the network have them, so one file
    serves any geo-referenced network of the same area; otherwise x_m, y_m.
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as stream:
            rows = list(csv.DictReader(stream))
    except FileNotFoundError as exc:
        raise DemandError(f"{path}: no such file") from exc
    except UnicodeDecodeError as exc:
        raise DemandError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    except OSError as exc:
        raise DemandError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    if not rows:
        raise DemandError(f"{path}: no locations")
    columns = set(rows[0])
    missing = {"name", "kind", "weight", "spread_m"} - columns
    if missing:
        raise DemandError(f"{path}: missing column(s) {', '.join(sorted(missing))}")
    geo = {"lon", "lat"} <= columns and graph.proj_parameter not in ("!", "")
    if not geo and not {"x_m", "y_m"} <= columns:
        raise DemandError(f"{path}: needs x_m,y_m columns (or lon,lat on a geo-referenced network)")
    out = []
    for line, row in enumerate(rows, start=2):
        try:
            a, b = (
                (float(row["lon"]), float(row["lat"]))
                if geo
                else (float(row["x_m"]), float(row["y_m"]))
            )
            weight, spread = float(row["weight"]), float(row["spread_m"])
        except (TypeError, ValueError) as exc:
            raise DemandError(f"{path}:{line}: non-numeric coordinate, weight or spread") from exc
        if row["kind"] not in KINDS:
            raise DemandError(
                f"{path}:{line}: unknown kind {row['kind']!r} (known: {', '.join(KINDS)})"
            )
        if not (0 < weight < math.inf and 0 < spread < math.inf):
            raise DemandError(f"{path}:{line}: weight and spread_m must be positive and finite")
        out.append(Location(row["name"], row["kind"], (a, b), weight, spread))
    if geo:
        from cosim.geo import Projection

        xy = Projection(graph).to_xy([loc.xy_m[0] for loc in out], [loc.xy_m[1] for loc in out])
        out = [
            Location(loc.name, loc.kind, (float(p[0]), float(p[1])), loc.weight, loc.spread_m)
            for loc, p in zip(out, xy, strict=True)
        ]
    return out


def nearest_links(
    graph: LinkGraph, xy_m: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The link nearest each point (by its shape) and the distance to it, in metres."""
    return LinkLocator(graph).nearest(xy_m)


class LinkLocator:
    """Nearest link to a point, on link shapes densified to at most `step_m`."""

    def __init__(self, graph: LinkGraph, *, step_m: float = 5.0) -> None:
        points, owners = [], []
        for i, shape in enumerate(graph.shapes):
            dense = _densify(shape, step_m)
            points.append(dense)
            owners.append(np.full(len(dense), i, dtype=np.int64))
        self._tree = cKDTree(np.vstack(points))
        self._owner = np.concatenate(owners)

    def nearest(self, xy_m: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The link nearest each point (by its shape) and the distance to it, in metres."""
        dist, idx = self._tree.query(np.atleast_2d(xy_m))
        return self._owner[idx], np.asarray(dist, dtype=np.float64)


def _densify(shape: NDArray[np.float64], step_m: float) -> NDArray[np.float64]:
    if len(shape) == 1:
        return shape
    parts = []
    for a, b in itertools.pairwise(shape):
        n = max(1, int(np.ceil(np.hypot(*(b - a)) / step_m)))
        parts.append(a + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (b - a))
    parts.append(shape[-1:])
    return np.vstack(parts)


def build_clusters(graph: LinkGraph, locations: list[Location]) -> list[Cluster]:
    """Each location's links within 2 spreads of network distance, Gaussian-weighted."""
    if not locations:
        return []
    centres, _ = LinkLocator(graph).nearest(np.array([loc.xy_m for loc in locations]))
    metres = TravelTimeOracle(graph, speeds_mps=np.ones(graph.n_links))  # unit speed: metres
    clusters = []
    for loc, centre in zip(locations, centres, strict=True):
        limit = 2.0 * loc.spread_m
        out = metres.from_links([centre], limit_s=limit)[0]
        back = metres.to_links([centre], limit_s=limit)[0]
        dist = np.minimum(out, back)
        links = np.flatnonzero(np.isfinite(dist))
        kernel = np.exp(-0.5 * (dist[links] / loc.spread_m) ** 2)
        clusters.append(Cluster(loc, int(centre), links, kernel / kernel.sum()))
    return clusters
