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

from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim.paths import TravelTimeOracle


class LegTimes:
    """Times into chosen target links, valid for one snapshot at `t_now_s`."""

    def __init__(self, oracle: TravelTimeOracle, t_now_s: float) -> None:
        self.oracle = oracle
        self.t_now_s = t_now_s
        self._row: dict[int, int] = {}
        self._limit_s = np.zeros(64)
        self._partial = np.zeros(64, dtype=bool)
        self._table = np.empty((64, oracle.n_links))  # row r: time from every link to target r
        self.searches = 0

    def require(
        self, links: ArrayLike, deadlines_s: ArrayLike,
        needed: Sequence[ArrayLike] | None = None,
    ) -> None:  # fmt: skip
        """Make the times into each link available up to its deadline (the latest given).

        With `needed` (per link, the source links that will be asked about), a search
        may stop once those are settled, and the links right after the target (which
        `loop_s` reads); such a row serves only them and is searched again by any
        later call that wants the link in full.
        """
        links_arr = np.asarray(links, dtype=np.int64).ravel()
        limits = np.asarray(deadlines_s, dtype=np.float64).ravel() - self.t_now_s
        best: dict[int, float] = {}
        sources: dict[int, list[NDArray[np.int64]]] = {}
        for k, (link, limit) in enumerate(zip(links_arr.tolist(), limits.tolist(), strict=True)):
            if limit < 0:
                continue
            best[link] = max(limit, best.get(link, -1.0))
            if needed is not None:
                sources.setdefault(link, []).append(np.asarray(needed[k], dtype=np.int64))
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
        # The searches write their rows of the table in place.
        if partial:
            # A pickup on a link the vehicle is on (or drops off at) goes round the loop.
            need = [np.unique(np.concatenate([*sources[t], self.oracle.arcs_from(t)[0]]))
                    for t in partial]  # fmt: skip
            self.oracle.to_links_within(
                partial, [best[t] for t in partial], need, t_now_s=self.t_now_s,
                out=self._table, rows=[self._row[t] for t in partial],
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

    def into(self, link: int) -> NDArray[np.float64]:
        """Time from every link to `link` (inf beyond its search limit, and everywhere if
        it was never required: its deadline had passed)."""
        row = self._row.get(link)
        return np.full(self._table.shape[1], np.inf) if row is None else self._table[row]

    def matrix(self, sources: ArrayLike, targets: Iterable[int]) -> NDArray[np.float64]:
        """(len(sources), len(targets)) times; inf into a target never required (its
        deadline had passed, so no leg into it can be used)."""
        targets = list(targets)
        src = np.asarray(sources, dtype=np.int64)
        known = [k for k, t in enumerate(targets) if t in self._row]
        out = np.full((src.size, len(targets)), np.inf)
        if known:
            rows = np.array([self._row[targets[k]] for k in known], dtype=np.int64)
            out[:, known] = self._table[rows[None, :], src[:, None]]
        return out

    def times(self, sources: ArrayLike, targets: ArrayLike) -> NDArray[np.float64]:
        """Time from each source to the target at the same position (inf as `matrix`)."""
        src = np.asarray(sources, dtype=np.int64)
        rows = np.array([self._row.get(t, -1) for t in np.asarray(targets).tolist()],
                        dtype=np.int64)  # fmt: skip
        out = np.full(src.size, np.inf)
        known = rows >= 0
        out[known] = self._table[rows[known], src[known]]
        return out

    def legs(
        self, start: int, stops: NDArray[np.int64], *, n_onboard: int | None = None
    ) -> NDArray[np.float64]:
        """The (1 + S, 1 + S) leg matrix of `cosim.dispatch.routing`: node 0 is `start`.

        With `n_onboard`, the stops are those of `routing.stop_links` (that many
        dropoffs, then a pickup and a dropoff per request), and a pickup on the
        link of a dropoff before it, or on the vehicle's own link, costs the
        loop back round to it: a customer waits at the start of the link, and a
        vehicle at a dropoff (or on its way along the link) is past it.
        """
        nodes = np.concatenate([[start], stops])
        out = np.full((nodes.size, nodes.size), np.inf)
        out[:, 1:] = self.matrix(nodes, stops.tolist())
        if n_onboard is None:
            return out
        pickups = [b for b in range(n_onboard, stops.size) if (b - n_onboard) % 2 == 0]
        dropoffs = [a for a in range(stops.size) if a < n_onboard or (a - n_onboard) % 2 == 1]
        for b in pickups:
            link = int(stops[b])
            at = [0] + [a + 1 for a in dropoffs if stops[a] == link]
            at = [a for a in at if nodes[a] == link]
            if at:
                out[at, b + 1] = self.loop_s(link)
        return out

    def loop_s(self, link: int) -> float:
        """The fastest way from the end of `link` round to its end again (inf if it was
        not searched that far: only a required link's times are known)."""
        after, weights = self.oracle.arcs_from(link)
        if after.size == 0:
            return float("inf")
        return float(np.min(weights + self.into(link)[after]))
