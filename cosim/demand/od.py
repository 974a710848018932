"""The OD distribution q: a multinomial over (origin region, destination region).

Estimated from trip counts with additive smoothing, so no pair has
probability zero, and optionally piecewise constant over time slices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim.config import DemandConfig
from cosim.demand.locations import Cluster
from cosim.errors import ConfigError, DemandError
from cosim.graph import LinkGraph


@dataclass(frozen=True)
class ODDistribution:
    """q[s, o, d]: probability of a trip from region o to region d in slice s."""

    q: NDArray[np.float64]
    begin_s: float
    slice_s: float  # inf: one slice for the whole window

    @property
    def n_regions(self) -> int:
        return int(self.q.shape[1])

    def at(self, t_s: float) -> NDArray[np.float64]:
        """The (n_regions, n_regions) distribution in force at time `t_s`."""
        k = int((t_s - self.begin_s) // self.slice_s) if np.isfinite(self.slice_s) else 0
        return self.q[min(max(k, 0), self.q.shape[0] - 1)]


def estimate_q(
    origin_region: ArrayLike,
    dest_region: ArrayLike,
    t_s: ArrayLike,
    *,
    n_regions: int,
    begin_s: float,
    end_s: float,
    slice_s: float = 0.0,
    smoothing: float = 0.5,
) -> ODDistribution:
    """Count trips per (slice, origin region, destination region) and normalise.

    ``slice_s`` = 0 gives one slice; ``smoothing`` is added to every count.
    """
    o = np.asarray(origin_region, dtype=np.int64)
    d = np.asarray(dest_region, dtype=np.int64)
    t = np.asarray(t_s, dtype=np.float64)
    if not (o.shape == d.shape == t.shape):
        raise ValueError("origin_region, dest_region and t_s must have the same length")
    if n_regions < 1:
        raise ValueError("n_regions must be positive")
    if o.size and (min(o.min(), d.min()) < 0 or max(o.max(), d.max()) >= n_regions):
        raise ValueError(f"region index outside 0..{n_regions - 1}")
    if smoothing < 0:
        raise ValueError("smoothing must not be negative")
    width = float(slice_s) if slice_s > 0 else np.inf
    n_slices = int(np.ceil((end_s - begin_s) / width)) if np.isfinite(width) else 1
    inside = (t >= begin_s) & (t < end_s)
    k = (
        np.zeros(o.size, dtype=np.int64)
        if n_slices == 1
        else ((t - begin_s) // width).astype(np.int64)
    )
    counts = np.zeros((n_slices, n_regions, n_regions))
    np.add.at(counts, (k[inside], o[inside], d[inside]), 1.0)
    counts += smoothing
    totals = counts.sum(axis=(1, 2), keepdims=True)
    if np.any(totals == 0):
        raise DemandError("a time slice of q has no trips and no smoothing: q is undefined there")
    return ODDistribution(counts / totals, float(begin_s), width)


def training_q(
    graph: LinkGraph,
    clusters: list[Cluster],
    config: DemandConfig,
    link_region: ArrayLike,
    *,
    n_regions: int,
) -> ODDistribution:
    """q from a training sample of the synthetic demand (`demand.training_seed`).

    The controller knows the demand's distribution, not the simulated trips:
    the training seed must differ from the simulated one.
    """
    from cosim.demand.synthetic import generate_trips

    if config.training_seed == config.seed:
        raise ConfigError("demand.training_seed must differ from demand.seed")
    regions = np.asarray(link_region, dtype=np.int64)
    if regions.shape != (graph.n_links,):
        raise ValueError(f"expected a region for each of {graph.n_links} links")
    trips = generate_trips(graph, clusters, config, seed=config.training_seed)
    return estimate_q(
        regions[trips.origin], regions[trips.destination], trips.t_s, n_regions=n_regions,
        begin_s=config.begin_s, end_s=config.end_s, slice_s=config.od_slice_s,
        smoothing=config.od_smoothing,
    )  # fmt: skip
