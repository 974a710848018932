"""One ruler for every mode: direct times over the link times SUMO realized.

After a run, each link's realized traversal time by entry time (a profile in
bins of `BIN_S`) comes from the run's traversals (`cosim.traffic.traversals`):
the mean time of the background vehicles that entered the link in the bin.
The fleet's own traversals are left out: they hold the taxis' stops. A bin
nobody entered takes the time of the nearest bins that saw traffic, up to
`MAX_GAP_BINS` away on either side, and the link's free-flow time beyond.

A request's direct time is then the fastest time-dependent path from the
start of its origin link at its request time to the end of its destination
link, each link taken at the time the vehicle reaches it (a label-setting
search: exact where link times are FIFO; the 60 s bins are not quite, at a
bin's edge where the time drops). The same code scores every mode
and policy, including SUMO's own dispatchers, so a better plan never moves
the ruler.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from cosim.traffic.traversals import BACKGROUND, Traversals

if TYPE_CHECKING:
    from cosim.graph import LinkGraph

BIN_S = 60.0
MAX_GAP_BINS = 5


@dataclass(frozen=True)
class LinkTimeProfile:
    """Per link and time bin, the time a vehicle entering then spends on the link."""

    t0_s: float  # start of bin 0
    bin_s: float
    times_s: NDArray[np.float64]  # (n_links, n_bins)

    def at(self, t_s: float) -> NDArray[np.float64]:
        """Every link's time for a vehicle entering at `t_s` (the edge bins hold on)."""
        k = int(np.clip((t_s - self.t0_s) // self.bin_s, 0, self.times_s.shape[1] - 1))
        return self.times_s[:, k].copy()


def realized_profile(
    traversals: Traversals, free_s: NDArray[np.float64], *, t0_s: float, t1_s: float,
    bin_s: float = BIN_S,
) -> LinkTimeProfile:  # fmt: skip
    """The profile of the background traversals entering in [t0_s, t1_s)."""
    n_links = free_s.size
    n_bins = max(1, int(np.ceil((t1_s - t0_s) / bin_s)))
    keep = ((traversals.vehicle == BACKGROUND) & np.isfinite(traversals.t_out_s)
            & (traversals.t_in_s >= t0_s) & (traversals.t_in_s < t1_s))  # fmt: skip
    tr = traversals.where(keep)
    cell = tr.link * n_bins + ((tr.t_in_s - t0_s) // bin_s).astype(np.int64)
    total = np.bincount(cell, weights=tr.duration_s, minlength=n_links * n_bins)
    count = np.bincount(cell, minlength=n_links * n_bins)
    total, count = total.reshape(n_links, n_bins), count.reshape(n_links, n_bins)
    times = np.repeat(free_s[:, None], n_bins, axis=1).astype(np.float64)
    bins = np.arange(n_bins)
    for link in np.flatnonzero(count.any(axis=1)):
        has = count[link] > 0
        seen = bins[has]
        mean = total[link, has] / count[link, has]
        filled = np.interp(bins, seen, mean)
        # Only near the bins that saw traffic; farther off the link is taken as empty.
        gap = np.abs(bins[:, None] - seen[None, :]).min(axis=1)
        near = gap <= MAX_GAP_BINS
        times[link, near] = np.maximum(filled[near], free_s[link])
    return LinkTimeProfile(float(t0_s), float(bin_s), times)


def direct_times_s(
    graph: LinkGraph, profile: LinkTimeProfile, origins: NDArray[np.int64],
    destinations: NDArray[np.int64], t_request_s: NDArray[np.float64],
) -> NDArray[np.float64]:  # fmt: skip
    """Per request, the fastest time from the start of its origin link at its request
    time to the end of its destination link, over the profile (inf if unreachable)."""
    # Here, not at the top: a run's parent process reads profiles before it starts the
    # run, and numba's import alone took 0.3 s of that.
    from cosim.paths import binned_time_s, path_search

    origins = np.asarray(origins, np.int64)
    out = np.empty(origins.size)
    by_bin = np.ascontiguousarray(profile.times_s.T)
    t0, bin_s, none = profile.t0_s, profile.bin_s, np.zeros(0)
    for k in range(origins.size):
        o, t = int(origins[k]), float(t_request_s[k])
        leave_s = t + binned_time_s(by_bin, t0, bin_s, o, t)  # the origin link is ridden too
        arrive_s, _ = path_search(graph.indptr, graph.indices, none, by_bin, t0, bin_s,
                                   o, int(destinations[k]), leave_s)  # fmt: skip
        out[k] = arrive_s - t
    return out
