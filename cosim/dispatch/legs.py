"""Travel times between the stops of one epoch, from bounded reverse searches.

Every leg of a plan ends at a stop with a deadline, and a leg that starts at
or after the snapshot cannot be used if it is longer than (deadline - now).
So one reverse search per stop link, bounded by that link's latest deadline,
yields every leg into it that any feasible plan can use; longer legs read as
infinite. Pickups are bounded by the max wait, which keeps those searches
small.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim.paths import TravelTimeOracle

LIMIT_STEP_S = 30.0  # limits are rounded up to this so that searches batch together


class LegTimes:
    """Times into chosen target links, valid for one snapshot at `t_now_s`."""

    def __init__(self, oracle: TravelTimeOracle, t_now_s: float) -> None:
        self.oracle = oracle
        self.t_now_s = t_now_s
        self._row: dict[int, int] = {}
        self._limit_s = np.zeros(64)
        self._table = np.empty((64, oracle.n_links))  # row r: time from every link to target r
        self.searches = 0

    def require(self, links: ArrayLike, deadlines_s: ArrayLike) -> None:
        """Make the times into each link available up to its deadline (the latest given)."""
        links_arr = np.asarray(links, dtype=np.int64).ravel()
        limits = np.asarray(deadlines_s, dtype=np.float64).ravel() - self.t_now_s
        if links_arr.size == 0:
            return
        best: dict[int, float] = {}
        for link, limit in zip(links_arr.tolist(), limits.tolist(), strict=True):
            if limit >= 0 and limit > best.get(link, -1.0):
                best[link] = limit
        todo = {
            link: np.ceil(limit / LIMIT_STEP_S) * LIMIT_STEP_S + LIMIT_STEP_S
            for link, limit in best.items()
            if link not in self._row or self._limit_s[self._row[link]] < limit
        }
        if not todo:
            return
        by_limit: dict[float, list[int]] = {}
        for link, limit in todo.items():
            by_limit.setdefault(float(limit), []).append(link)
        new_rows, new_limits, new_links = [], [], []
        for limit, group in by_limit.items():
            new_rows.append(self.oracle.to_links(group, limit_s=limit))
            new_limits += [limit] * len(group)
            new_links += group
        self.searches += len(new_links)
        fresh = [link for link in new_links if link not in self._row]
        start = len(self._row)
        if start + len(fresh) > self._table.shape[0]:  # grow by doubling: few copies per epoch
            size = max(2 * self._table.shape[0], start + len(fresh))
            table = np.empty((size, self._table.shape[1]))
            table[:start] = self._table[:start]
            self._table = table
            self._limit_s = np.concatenate([self._limit_s, np.zeros(size - self._limit_s.size)])
        for i, link in enumerate(fresh):
            self._row[link] = start + i
        rows = np.vstack(new_rows)
        for i, link in enumerate(new_links):
            self._table[self._row[link]] = rows[i]
            self._limit_s[self._row[link]] = new_limits[i]

    def has(self, link: int) -> bool:
        return link in self._row

    def into(self, link: int) -> NDArray[np.float64]:
        """Time from every link to `link` (inf beyond its search limit)."""
        return self._table[self._row[link]]

    def matrix(self, sources: ArrayLike, targets: Iterable[int]) -> NDArray[np.float64]:
        """(len(sources), len(targets)) times; every target must have been required."""
        rows = [self._row[t] for t in targets]
        return self._table[rows][:, np.asarray(sources, dtype=np.int64)].T

    def legs(self, start: int, stops: NDArray[np.int64]) -> NDArray[np.float64]:
        """The (1 + S, 1 + S) leg matrix of `cosim.dispatch.routing`: node 0 is `start`."""
        nodes = np.concatenate([[start], stops])
        out = np.full((nodes.size, nodes.size), np.inf)
        out[:, 1:] = self.matrix(nodes, stops.tolist())
        return out
