"""Travel times between the stops of one epoch, from bounded reverse searches.

Every leg of a plan ends at a stop with a deadline, and a leg that starts at
or after the snapshot cannot be used if it is longer than (deadline - now).
So one reverse search per stop link, bounded by that link's latest deadline,
yields every leg into it that any feasible plan can use; longer legs read as
infinite. Pickups are bounded by the max wait, which keeps those searches
small. Where the oracle holds time-dependent link times, each search runs
backward from its deadline: a leg takes the time it would if driven to
arrive just in time (`TravelTimeOracle.to_links_within`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from cosim.paths import TravelTimeOracle


class LegTimes:
    """Times into chosen target links, valid for one snapshot at `t_now_s`."""

    def __init__(self, oracle: TravelTimeOracle, t_now_s: float) -> None:
        self.oracle = oracle
        self.t_now_s = t_now_s
        self._row: dict[int, int] = {}
        self._row_of = np.full(oracle.n_links, -1, dtype=np.int64)  # `_row` as an array
        self._limit_s = np.zeros(64)
        self._partial = np.zeros(64, dtype=bool)
        self._table = np.empty((64, oracle.n_links))  # row r: time from every link to target r
        self.searches = 0

    def require(
        self, links: ArrayLike, deadlines_s: ArrayLike,
        needed: Sequence[ArrayLike] | None = None, *,
        needed_within_s: Sequence[ArrayLike] | None = None,
    ) -> None:  # fmt: skip
        """Make the times into each link available up to its deadline (the latest given).

        With `needed` (per link, the source links that will be asked about), a search
        may stop once those are settled, and the links right after the target (which
        `loop_s` reads); such a row serves only them and is searched again by any
        later call that wants the link in full. With `needed_within_s` (per link, one
        time per needed source), a source's time is exact only up to its time: beyond
        it, the row may hold inf or more than the true time, never less.
        """
        links_arr = np.asarray(links, dtype=np.int64).ravel()
        limits = np.asarray(deadlines_s, dtype=np.float64).ravel() - self.t_now_s
        best: dict[int, float] = {}
        sources: dict[int, list[NDArray[np.int64]]] = {}
        within: dict[int, list[NDArray[np.float64]]] = {}
        for k, (link, limit) in enumerate(zip(links_arr.tolist(), limits.tolist(), strict=True)):
            if limit < 0:
                continue
            best[link] = max(limit, best.get(link, -1.0))
            if needed is not None:
                src = np.asarray(needed[k], dtype=np.int64).ravel()
                sources.setdefault(link, []).append(src)
                within.setdefault(link, []).append(
                    np.full(src.size, np.inf) if needed_within_s is None
                    else np.asarray(needed_within_s[k], dtype=np.float64).ravel()
                )  # fmt: skip
        todo = [
            link for link, limit in best.items()
            if link not in self._row or self._limit_s[self._row[link]] < limit
            or self._partial[self._row[link]]
        ]  # fmt: skip
        if not todo:
            return
        # Only a link seen for the first time may get a partial row: a row asked for again
        # (a longer limit, other sources) is searched in full, so that no row ever serves
        # fewer sources than it did.
        partial = [t for t in todo if needed is not None and t not in self._row]
        full = [t for t in todo if needed is None or t in self._row]
        for t in full:  # never shrink a row's reach when it is searched again
            if t in self._row:
                best[t] = max(best[t], float(self._limit_s[self._row[t]]))
        start = len(self._row)
        fresh = [link for link in partial + full if link not in self._row]
        if start + len(fresh) > self._table.shape[0]:  # grow by doubling: few copies per epoch
            size = max(2 * self._table.shape[0], start + len(fresh))
            table = np.empty((size, self._table.shape[1]))
            table[:start] = self._table[:start]
            self._table = table
            self._limit_s = np.concatenate([self._limit_s, np.zeros(size - self._limit_s.size)])
            self._partial = np.concatenate(
                [self._partial, np.zeros(size - self._partial.size, bool)]
            )
        for i, link in enumerate(fresh):
            self._row[link] = start + i
            self._row_of[link] = start + i
        # The searches write their rows of the table in place.
        if partial:
            # A pickup on a link the vehicle is on (or drops off at) goes round the loop:
            # the links after the target are needed as far as the search goes.
            after = [self.oracle.arcs_from(t)[0] for t in partial]
            need = [np.concatenate([*sources[t], a]) for t, a in zip(partial, after, strict=True)]
            need_within = [np.concatenate([*within[t], np.full(a.size, np.inf)])
                           for t, a in zip(partial, after, strict=True)]  # fmt: skip
            self.oracle.to_links_within(
                partial, [best[t] for t in partial], need, t_now_s=self.t_now_s,
                out=self._table, rows=[self._row[t] for t in partial],
                needed_within_s=need_within,
            )  # fmt: skip
        if full:
            self.oracle.to_links_within(
                full, [best[t] for t in full], t_now_s=self.t_now_s,
                out=self._table, rows=[self._row[t] for t in full],
            )  # fmt: skip
        self.searches += len(partial) + len(full)
        for group, is_partial in ((partial, True), (full, False)):
            for link in group:
                self._limit_s[self._row[link]] = best[link]
                self._partial[self._row[link]] = is_partial

    def has_row(self, link: int) -> bool:
        """Whether times into `link` have been searched (its deadline had not passed)."""
        return link in self._row

    def into(self, link: int) -> NDArray[np.float64]:
        """Time from every link to `link` (inf beyond its search limit, and everywhere if
        it was never required: its deadline had passed)."""
        row = self._row.get(link)
        return np.full(self._table.shape[1], np.inf) if row is None else self._table[row]

    def matrix(self, sources: ArrayLike, targets: ArrayLike) -> NDArray[np.float64]:
        """(len(sources), len(targets)) times; inf into a target never required (its
        deadline had passed, so no leg into it can be used)."""
        src = np.asarray(sources, dtype=np.int64)
        rows = self._row_of[np.asarray(targets, dtype=np.int64).ravel()]
        out = np.full((src.size, rows.size), np.inf)
        known = rows >= 0
        if known.all():
            out[:] = self._table[rows[None, :], src[:, None]]
        elif known.any():
            out[:, known] = self._table[rows[known][None, :], src[:, None]]
        return out

    def lower_bounds(self) -> tuple[NDArray[np.float64], NDArray[np.int64],
                                    NDArray[np.float64]]:  # fmt: skip
        """(table, row_of, cap): a lower bound on the time from s into t is
        min(table[row_of[t], s], cap[row_of[t]]), or 0 where t has no row (row_of -1). A
        full row's cap is its limit (it is exact up to there and longer beyond); a
        partial row's is 0 (its other entries bound nothing). Valid until the next
        `require`: with time-dependent link times a row searched again to a later
        deadline is timed anew, and its times may fall."""
        rows = self._limit_s.size
        return self._table, self._row_of, np.where(self._partial[:rows], 0.0, self._limit_s)

    def times(self, sources: ArrayLike, targets: ArrayLike) -> NDArray[np.float64]:
        """Time from each source to the target at the same position (inf as `matrix`)."""
        src = np.asarray(sources, dtype=np.int64)
        rows = self._row_of[np.asarray(targets, dtype=np.int64)]
        out = np.full(src.size, np.inf)
        known = rows >= 0
        out[known] = self._table[rows[known], src[known]]
        return out

    def legs(
        self, start: int, stops: NDArray[np.int64], *, n_onboard: int | None = None,
        scale: float = 1.0,
    ) -> NDArray[np.float64]:  # fmt: skip
        """The (1 + S, 1 + S) leg matrix of `cosim.dispatch.routing`: node 0 is `start`;
        every time is multiplied by `scale` (a vehicle's slowness).

        With `n_onboard`, the stops are those of `routing.stop_links` (that many
        dropoffs, then a pickup and a dropoff per request), and a pickup on the
        link of a dropoff before it, or on the vehicle's own link, costs the
        loop back round to it (`loop_s`): a customer waits at the start of the
        link, and a vehicle at a dropoff (or on its way along the link) is past it.
        """
        nodes = np.concatenate([np.array([start], dtype=np.int64), stops.astype(np.int64)])
        return leg_matrix(*self.arrays(), nodes, -1 if n_onboard is None else n_onboard,
                          float(scale))  # fmt: skip

    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int32],
                              NDArray[np.int32], NDArray[np.float64]]:  # fmt: skip
        """What `leg_matrix` reads: the table, each link's row in it (-1: none) and the
        oracle's arcs (indptr, heads, weights). Valid until the next `require`."""
        return (self._table, self._row_of, *self.oracle.arcs())

    def loop_s(self, link: int) -> float:
        """The fastest way from the end of `link` round to its end again (inf if it was
        not searched that far: only a required link's times are known)."""
        after, weights = self.oracle.arcs_from(link)
        if after.size == 0:
            return float("inf")
        return float(np.min(weights + self.into(link)[after]))


@njit(cache=True)
def leg_matrix(
    table: NDArray[np.float64], row_of: NDArray[np.int64], indptr: NDArray[np.int32],
    heads: NDArray[np.int32], weights: NDArray[np.float64], nodes: NDArray[np.int64],
    n_onboard: int, scale: float,
) -> NDArray[np.float64]:  # fmt: skip
    """`LegTimes.legs` over `LegTimes.arrays()` (n_onboard -1 for none): table[row_of[b],
    a] from node a to b, inf into the start and into a link without a row."""
    m = nodes.size
    out = np.empty((m, m))
    for a in range(m):
        out[a, 0] = np.inf
    for b in range(1, m):
        row = row_of[nodes[b]]
        for a in range(m):
            out[a, b] = table[row, nodes[a]] * scale if row >= 0 else np.inf
    if n_onboard < 0:
        return out
    for b in range(1 + n_onboard, m, 2):  # the pickups
        link = nodes[b]
        row = row_of[link]
        loop = -1.0  # not yet known
        for a in range(m):
            # the start, or a dropoff (those on board, then every second stop after)
            before = a == 0 or a <= n_onboard or (a - 1 - n_onboard) % 2 == 1
            if not before or nodes[a] != link:
                continue
            if loop < 0.0:
                loop = np.inf
                if row >= 0:
                    for e in range(indptr[link], indptr[link + 1]):
                        loop = min(loop, weights[e] + table[row, heads[e]])
            out[a, b] = loop * scale
    return out
