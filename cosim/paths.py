"""Travel-time oracle: shortest paths on the link graph with scipy's Dijkstra.

Distances follow `cosim.graph`: from the downstream end of the source link to
the downstream end of the target link, zero from a link to itself. The arc
weights live in one CSR matrix (and its transpose for reverse searches) whose
data arrays are overwritten in place by `set_speeds`, so the co-simulation can
swap in SUMO's current speeds every epoch without rebuilding anything.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from typing import Literal

import numpy as np
import scipy.sparse as sp
from numba import njit, prange, uint64
from numba.cpython.unsafe.numbers import leading_zeros, trailing_zeros
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import dijkstra
from tqdm import tqdm

from cosim.graph import FloatArray, LinkGraph

Weighting = Literal["travel_time", "capacity"]


class TravelTimeOracle:
    """Shortest-path costs on a LinkGraph under the current link speeds.

    Parameters
    ----------
    graph : LinkGraph
    weighting : "travel_time" (seconds, for dispatch) or "capacity" (paper
        eq. 5, seconds per lane, for the partition).
    speeds_mps : per-link speeds; default the speed limits.
    meso : link times as SUMO's mesoscopic model realizes them (segments of whole
        steps) instead of l / v; travel-time weighting only.
    """

    def __init__(
        self,
        graph: LinkGraph,
        *,
        weighting: Weighting = "travel_time",
        speeds_mps: ArrayLike | None = None,
        meso: bool = False,
    ) -> None:
        if weighting not in ("travel_time", "capacity"):
            raise ValueError(f"unknown weighting {weighting!r}")
        self.graph = graph
        self.weighting: Weighting = weighting
        self.meso = meso  # travel times as SUMO meso realizes them (`meso_link_time_s`)
        n = graph.n_links
        heads = graph.indices
        # Stable sort by head keeps each transposed row sorted by tail.
        self._to_reverse = np.argsort(heads, kind="stable")
        reverse_indptr = np.concatenate([[0], np.cumsum(np.bincount(heads, minlength=n))])
        self._forward = graph.csr(np.zeros(graph.n_arcs))
        self._reverse = sp.csr_matrix(
            (np.zeros(graph.n_arcs), graph.tails[self._to_reverse], reverse_indptr), shape=(n, n)
        )
        self.speeds_mps: FloatArray = graph.speed_limit_mps
        self.link_time_s: FloatArray = graph.link_time_s(meso=meso)  # what the weights hold
        # Time-dependent link times (`set_time_dependent`): none until set. The searches
        # read them by bin, one bin's links side by side (`_td_by_bin[k, link]`): links
        # settled one after another are mostly reached in the same bin.
        self._td_by_bin = np.zeros((0, n))
        self._td_t0_s = 0.0
        self._td_bin_s = 1.0
        self.set_speeds(speeds_mps)

    @property
    def n_links(self) -> int:
        return self.graph.n_links

    def set_speeds(self, speeds_mps: ArrayLike | None) -> None:
        """Use `speeds_mps` (one per link, m/s; None = speed limits) from now on."""
        speeds = None if speeds_mps is None else np.asarray(speeds_mps, dtype=np.float64)
        self.speeds_mps = self.graph.speed_limit_mps if speeds is None else speeds.copy()
        if self.weighting == "travel_time":
            self.set_link_times(self.graph.link_time_s(speeds, meso=self.meso))
            return
        self._set_weights(self.graph.capacity_weights(speeds))

    def set_link_times(
        self, link_time_s: ArrayLike, *, turn_delay_s: ArrayLike | None = None
    ) -> None:
        """Use these link traversal times (one per link, s) from now on, plus on each arc
        i -> j `turn_delay_s` (the extra time on i of vehicles turning to j); travel-time
        weighting only. `speeds_mps` then keeps the last speeds set, if any."""
        if self.weighting != "travel_time":
            raise ValueError("link times need the travel_time weighting")
        times = np.asarray(link_time_s, dtype=np.float64)
        if times.shape != (self.n_links,) or not np.all(times >= 0) or np.isinf(times).any():
            raise ValueError(f"expected {self.n_links} finite non-negative link times")
        weights = times[self.graph.indices]
        if turn_delay_s is not None:
            delay = np.asarray(turn_delay_s, dtype=np.float64)
            if delay.shape != weights.shape or not np.all(delay >= 0) or np.isinf(delay).any():
                raise ValueError(f"expected {weights.size} finite non-negative turn delays")
            weights = weights + delay
        self.link_time_s = times.copy()
        self._set_weights(weights)

    def set_time_dependent(
        self, times_s: ArrayLike | None, *, t0_s: float = 0.0, bin_s: float = 60.0
    ) -> None:
        """Take links at the time they are reached in deadline searches (`to_links_within`
        with `t_now_s`) and in `path` with `depart_s`: `times_s[link, k]` is the time on
        the link of a vehicle entering it in [t0_s + k bin_s, t0_s + (k + 1) bin_s), the
        first and last bins holding on beyond. Turn delays are not counted there; every
        other query keeps the static weights. None goes back to static searches."""
        if times_s is None:
            self._td_by_bin = np.zeros((0, self.n_links))
            return
        times = np.ascontiguousarray(times_s, dtype=np.float64)
        if (times.ndim != 2 or times.shape[0] != self.n_links or times.shape[1] == 0
                or not np.all(times >= 0) or np.isinf(times).any()):  # fmt: skip
            raise ValueError(f"expected ({self.n_links}, n_bins) finite non-negative link times")
        if not bin_s > 0:
            raise ValueError("bin_s must be > 0")
        self._td_by_bin = np.ascontiguousarray(times.T)
        self._td_t0_s, self._td_bin_s = float(t0_s), float(bin_s)

    @property
    def time_dependent(self) -> bool:
        """Whether deadline searches and timed paths take links at the time reached."""
        return self._td_by_bin.shape[0] > 0

    def arcs_from(self, link: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The links after `link` and the weights of the arcs to them."""
        m = self._forward
        lo, hi = m.indptr[link], m.indptr[link + 1]
        return m.indices[lo:hi].astype(np.int64), m.data[lo:hi].copy()

    def arcs(self) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.float64]]:
        """The arcs as CSR arrays (indptr, heads, weights), the weights those now set; the
        arrays are the oracle's own, not to be written."""
        m = self._forward
        return m.indptr, m.indices, m.data

    def path_cost_s(self, path: Sequence[int]) -> float:
        """The cost of a path of linked links (its arcs' weights)."""
        total = 0.0
        for a, b in itertools.pairwise(path):
            heads, weights = self.arcs_from(a)
            total += float(weights[heads == b].min())
        return total

    def _set_weights(self, weights: FloatArray) -> None:
        self._forward.data[:] = weights
        self._reverse.data[:] = weights[self._to_reverse]

    def from_links(self, sources: ArrayLike, *, limit_s: float = np.inf) -> FloatArray:
        """(len(sources), n_links) costs from each source to every link.

        Costs above `limit_s` are not searched and come back as inf.
        """
        return self._search(self._forward, sources, limit_s)

    def to_links(self, targets: ArrayLike, *, limit_s: float = np.inf) -> FloatArray:
        """(len(targets), n_links) costs from every link to each target (reverse search)."""
        return self._search(self._reverse, targets, limit_s)

    def to_links_within(
        self, targets: ArrayLike, limits_s: ArrayLike,
        needed: Sequence[ArrayLike] | None = None, *, t_now_s: float | None = None,
        out: FloatArray | None = None, rows: ArrayLike | None = None,
        needed_within_s: Sequence[ArrayLike] | None = None,
    ) -> FloatArray:  # fmt: skip
        """Like `to_links`, with a limit per target (a compiled Dijkstra, radix heap).

        With `out` (an (m, n_links) table) and `rows` (a distinct row index per target),
        each target's times are written into its row of `out`, which is returned: a
        caller that keeps a table saves a copy of every row.

        With `needed` (per target, the source links whose times matter), a search
        stops as soon as all of those are settled: the row is then exact for them,
        and for any link no farther away, but inf may stand for "not searched".
        With `needed_within_s` (per target, one time per needed source), a source
        need only be settled if it is no farther than its time: one farther away
        may come back as inf or as more than its time, never less.

        With `t_now_s` and time-dependent link times, each target's limit is a
        deadline, t_now_s + limit, and a source's time is that deadline minus the
        latest time one may leave the source and still reach the end of the target
        by it (a backward search: exact where the binned times are FIFO; where a
        link's time falls at a bin's edge, exact for a driver who may wait at a
        link's end, so never more time than driving on needs). A leg is so timed as
        if driven to arrive at its deadline: exact where feasibility is decided.
        A target without a deadline (an infinite limit) keeps the static weights.
        """
        idx = self._indices(targets)
        limits = np.broadcast_to(np.asarray(limits_s, dtype=np.float64), idx.shape)
        if np.any(limits < 0):
            raise ValueError("limits_s must be >= 0")
        if needed is None:
            ptr, flat = np.zeros(idx.size + 1, np.int64), np.zeros(0, np.int64)
            within = np.zeros(0)
            early = False
        else:
            parts = [self._indices(n) for n in needed]
            if len(parts) != idx.size:
                raise ValueError(f"{len(parts)} needed sets for {idx.size} targets")
            ptr = np.concatenate([[0], np.cumsum([p.size for p in parts])]).astype(np.int64)
            flat = np.concatenate(parts) if parts else np.zeros(0, np.int64)
            if needed_within_s is None:
                within = np.full(flat.size, np.inf)
            else:
                caps = [np.asarray(c, dtype=np.float64).ravel() for c in needed_within_s]
                if [c.size for c in caps] != [p.size for p in parts]:
                    raise ValueError("needed_within_s needs one time per needed source")
                within = np.concatenate(caps) if caps else np.zeros(0)
            early = True
        m = self._reverse
        limits = np.ascontiguousarray(limits)
        timed = t_now_s is not None and self.time_dependent
        by_bin = self._td_by_bin if timed else np.zeros((0, self.n_links))
        deadlines = limits + (float(t_now_s) if t_now_s is not None else 0.0)
        if out is None:
            out = np.empty((idx.size, self.n_links))
            rows = np.arange(idx.size)
        elif rows is None:
            raise ValueError("rows must be given with out")
        rows_arr = np.asarray(rows, dtype=np.int64).ravel()
        # The compiled searches write rows in parallel and unchecked: no row twice, none outside.
        inside = rows_arr.size == 0 or 0 <= rows_arr.min() <= rows_arr.max() < out.shape[0]
        if (out.ndim != 2 or out.shape[1] != self.n_links or out.dtype != np.float64
                or not out.flags.writeable or rows_arr.size != idx.size or not inside
                or np.unique(rows_arr).size != rows_arr.size):  # fmt: skip
            raise ValueError("out needs n_links float columns, and rows one distinct row "
                             "of it per target")  # fmt: skip
        _bounded_searches(m.indptr, m.indices, m.data, by_bin, self._td_t0_s, self._td_bin_s,
                          idx, limits, deadlines, ptr, flat, within, early, out,
                          rows_arr)  # fmt: skip
        return out

    def paired(self, sources: ArrayLike, targets: ArrayLike) -> FloatArray:
        """The cost from each source to its own target (element-wise), on the static
        weights: one reverse search per target, stopped once its source is settled."""
        src = self._indices(sources)
        dst = self._indices(targets)
        if src.size != dst.size:
            raise ValueError(f"{src.size} sources for {dst.size} targets")
        if src.size == 0:
            return np.zeros(0)
        rows = self.to_links_within(dst, np.inf, [src[k:k + 1] for k in range(src.size)])
        return rows[np.arange(src.size), src]

    def between(
        self, sources: ArrayLike, targets: ArrayLike, *, limit_s: float = np.inf
    ) -> FloatArray:
        """(len(sources), len(targets)) costs, searching from the smaller side."""
        src = self._indices(sources)
        dst = self._indices(targets)
        if src.size <= dst.size:
            return self.from_links(src, limit_s=limit_s)[:, dst]
        return self.to_links(dst, limit_s=limit_s)[:, src].T

    def path(self, source: int, target: int, *, depart_s: float | None = None) -> list[int]:
        """The links of a fastest path from `source` to `target`, both included
        ([source] when they are the same link); [] if `target` is unreachable. With
        `depart_s` and time-dependent link times, leaving the end of `source` then."""
        return self.timed_path(source, target, depart_s=depart_s)[0]

    def timed_path(
        self, source: int, target: int, *, depart_s: float | None = None
    ) -> tuple[list[int], float]:
        """`path` and the time it reaches the end of `target` (from `depart_s`, or 0)."""
        m = self._forward
        timed = depart_s is not None and self.time_dependent
        by_bin = self._td_by_bin if timed else np.zeros((0, self.n_links))
        start = float(depart_s) if depart_s is not None else 0.0
        arrive, out = path_search(m.indptr, m.indices, m.data, by_bin, self._td_t0_s,
                                   self._td_bin_s, int(source), int(target), start)  # fmt: skip
        return [int(x) for x in out], float(arrive)

    def loop_path(self, link: int) -> list[int]:
        """The links of the fastest way from the end of `link` round to its end again
        (it first, it last); [] if there is none."""
        best: list[int] = []
        best_s = np.inf
        for after in self.arcs_from(link)[0].tolist():
            back = self.path(after, link)
            cost = self.path_cost_s([link, *back]) if back else np.inf
            if cost < best_s:
                best, best_s = [link, *back], cost
        return best

    def all_pairs(
        self,
        *,
        chunk_size: int = 256,
        processes: int | None = 1,
        dtype: type[np.floating] = np.float32,
        progress: bool = False,
    ) -> NDArray[np.floating]:
        """The full (n_links, n_links) cost matrix, computed in source chunks.

        Each chunk is searched in float64 and stored as `dtype`, so the peak is
        the result plus one chunk. ``processes`` > 1 (None = all cores) spreads
        the chunks over a process pool.
        """
        n = self.n_links
        out = np.empty((n, n), dtype=dtype)
        chunks = [np.arange(lo, min(lo + chunk_size, n)) for lo in range(0, n, chunk_size)]
        workers = (os.cpu_count() or 1) if processes is None else max(1, processes)
        bar = tqdm(total=n, desc="shortest paths", unit="link", disable=not progress)
        with bar:
            for rows, block in self._chunk_results(chunks, workers, dtype):
                out[rows] = block.astype(dtype, copy=False)
                bar.update(rows.size)
        return out

    def _chunk_results(
        self, chunks: Sequence[NDArray[np.int64]], workers: int, dtype: type[np.floating]
    ) -> Iterable[tuple[NDArray[np.int64], NDArray[np.floating]]]:
        if workers == 1 or len(chunks) == 1:
            for rows in chunks:
                yield rows, dijkstra(self._forward, directed=True, indices=rows)
            return
        with ProcessPoolExecutor(
            max_workers=workers, initializer=_init_worker, initargs=(self._forward,)
        ) as pool:
            blocks = pool.map(partial(_worker_chunk, dtype=dtype), chunks)
            yield from zip(chunks, blocks, strict=True)

    def _search(self, matrix: sp.csr_matrix, nodes: ArrayLike, limit_s: float) -> FloatArray:
        idx = self._indices(nodes)
        if limit_s < 0:
            raise ValueError("limit_s must be >= 0")
        result = dijkstra(matrix, directed=True, indices=idx, limit=limit_s)
        return np.atleast_2d(result)

    def _indices(self, nodes: ArrayLike) -> NDArray[np.int64]:
        raw = np.atleast_1d(np.asarray(nodes))
        if raw.size and not np.issubdtype(raw.dtype, np.integer):
            raise TypeError(f"link indices must be integers, got {raw.dtype}")
        idx = raw.astype(np.int64)
        if idx.ndim != 1:
            raise ValueError("link indices must be a 1-D sequence")
        if idx.size and (idx.min() < 0 or idx.max() >= self.n_links):
            raise IndexError(f"link index out of range 0..{self.n_links - 1}")
        return idx


@njit(cache=True)
def heap_pop(
    heap_d: NDArray[np.float64], heap_v: NDArray[np.int64], size: int
) -> tuple[float, int, int]:
    """Take the smallest (key, node) off a binary heap of `size` entries; returns them
    and the new size (the last entry moves to the root and sifts down)."""
    d, u = heap_d[0], heap_v[0]
    size -= 1
    last_d, last_v = heap_d[size], heap_v[size]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and heap_d[c + 1] < heap_d[c]:
            c += 1
        if heap_d[c] >= last_d:
            break
        heap_d[i], heap_v[i] = heap_d[c], heap_v[c]
        i = c
    heap_d[i], heap_v[i] = last_d, last_v
    return d, u, size


@njit(cache=True)
def heap_push(
    heap_d: NDArray[np.float64], heap_v: NDArray[np.int64], size: int, d: float, v: int
) -> int:
    """Put (d, v) on a binary heap of `size` entries (sift up); returns the new size.
    Searches use lazy deletion, so the arrays need one entry per arc, plus one."""
    i = size
    while i > 0:
        parent = (i - 1) // 2
        if heap_d[parent] <= d:
            break
        heap_d[i], heap_v[i] = heap_d[parent], heap_v[parent]
        i = parent
    heap_d[i], heap_v[i] = d, v
    return size + 1


# The deadline searches take links off a radix heap (Ahuja, Mehlhorn, Orlin and Tarjan
# 1990): Dijkstra's keys never fall below the last one taken, and a non-negative
# float's bits, read as an unsigned integer, order as the float does. An entry sits in
# bucket b when the highest bit in which its key and the last key taken differ is bit
# b - 1 (bucket 0: equal), so an entry moves down at most 64 times before it is taken.
# Replayed on 11,365 searches of a default run, the deadline searches took
# 0.85 s against 0.94 s with the 4-ary heap (fastest of six passes, both cores), with the
# same rows wherever a row is exact. Links at equal times may be taken in another order,
# which `path_search`'s paths would feel: it keeps the binary heap.
_RADIX_BUCKETS = 65


@njit(cache=True, inline="always")
def _radix_bucket(key: np.uint64, last: np.uint64) -> int:
    """The radix heap's bucket of `key` when the last key taken is `last`."""
    x = key ^ last
    return 0 if x == 0 else 64 - int(leading_zeros(x))  # type: ignore[call-arg]


@njit(cache=True, inline="always")
def _floor_div(x: float, y: float) -> int:
    """int(x // y), Python's floor division, whose compiled form calls fmod: here only
    where x / y lies within a hair (a billionth of it, or of 1) of a whole number.
    Elsewhere the rounded quotient (off by a ten-millionth of the hair at most) has
    the exact quotient's floor. The searches ask this of every link they settle."""
    q = x / y
    f = math.floor(q)
    hair = 1e-9 * max(1.0, abs(q))
    if q - f > hair and f + 1.0 - q > hair:
        return int(f)
    return int(x // y)


@njit(cache=True)
def binned_time_s(by_bin: FloatArray, t0: float, bin_s: float, link: int, t: float) -> float:
    """The time on `link` of a vehicle entering at `t`: `by_bin[k, link]` is the time of
    one entering in bin k, [t0 + k bin_s, t0 + (k + 1) bin_s), the first and last bins
    holding on beyond (`set_time_dependent`'s bins, transposed)."""
    return by_bin[_bin_of(by_bin, t0, bin_s, t), link]


@njit(cache=True, inline="always")
def _bin_of(by_bin: FloatArray, t0: float, bin_s: float, t: float) -> int:
    """The bin of `binned_time_s` that time `t` falls in."""
    return min(max(_floor_div(t - t0, bin_s), 0), by_bin.shape[0] - 1)


# How far before a bin's end a capped entry falls (`_latest_entry_s`): far below what
# any time is reported to, far above the rounding of times of day.
_BIN_EDGE_S = 1e-6


@njit(cache=True)
def _latest_entry_s(by_bin: FloatArray, t0: float, bin_s: float, link: int,
                    leave_by: float) -> float:  # fmt: skip
    """The latest time one may enter `link` and leave it by `leave_by` (binned times:
    the latest bin whose time still fits, capped just before that bin's end)."""
    last = by_bin.shape[0] - 1
    k = _bin_of(by_bin, t0, bin_s, leave_by)
    while True:
        enter = leave_by - by_bin[k, link]
        if k == 0 or enter >= t0 + k * bin_s:
            if k == last or enter < t0 + (k + 1) * bin_s:
                return enter
            # Entering at the bin's end itself takes the next bin's time, so the link
            # before must be left before it, not at it: with the end itself, a link
            # before that is slower in the bin before would be timed as in this one.
            return t0 + (k + 1) * bin_s - _BIN_EDGE_S
        k -= 1


@njit(cache=True, parallel=True)
def _bounded_searches(
    indptr: NDArray[np.int32], indices: NDArray[np.int32], data: NDArray[np.float64],
    by_bin: FloatArray, t0: float, bin_s: float, sources: NDArray[np.int64],
    limits: NDArray[np.float64], deadlines: NDArray[np.float64], need_ptr: NDArray[np.int64],
    need: NDArray[np.int64], need_within: NDArray[np.float64], early: bool, out: FloatArray,
    out_rows: NDArray[np.int64],
) -> None:  # fmt: skip
    """One Dijkstra per source on the CSR graph into row `out_rows[k]` of `out`, not
    beyond its limit (inf there); with `early`, each stops once its
    `need[need_ptr[k]:need_ptr[k + 1]]` nodes are settled, or are farther than their
    `need_within` (no need to settle them). With binned times `by_bin` (a
    reverse graph; `binned_time_s`), the links are timed to reach the source by its deadline
    (`TravelTimeOracle.to_links_within`) instead of by `data`, where that deadline is
    finite. The searches are independent, so they run on all cores, each with its own
    heap."""
    for k in prange(sources.size):
        row = out[out_rows[k]]
        row[:] = np.inf
        lo, hi = need_ptr[k], need_ptr[k + 1]
        _bounded_search(indptr, indices, data, by_bin, t0, bin_s, sources[k], limits[k],
                        deadlines[k], need[lo:hi], need_within[lo:hi], early, row)  # fmt: skip


@njit(cache=True)
def _bounded_search(
    indptr: NDArray[np.int32], indices: NDArray[np.int32], data: NDArray[np.float64],
    by_bin: FloatArray, t0: float, bin_s: float, source: int, limit: float, deadline: float,
    need: NDArray[np.int64], need_within: NDArray[np.float64], early: bool, dist: FloatArray,
) -> None:  # fmt: skip
    """One search of `_bounded_searches` into `dist` (all inf on entry)."""
    timed = by_bin.shape[0] > 0 and deadline < np.inf
    via = 0.0
    n = indptr.size - 1
    # The radix heap: entry e holds link link_of[e] at time time_of[e] (its bits key_of[e])
    # and is followed in its bucket by after[e] (-1: last). Lazy deletion: at most one
    # entry per arc, plus the source, so entries are never reused.
    slots = data.size + 1
    key_of = np.empty(slots, np.uint64)
    time_of = np.empty(slots, np.float64)
    link_of = np.empty(slots, np.int64)
    after = np.empty(slots, np.int64)
    first = np.full(_RADIX_BUCKETS, -1, np.int64)  # per bucket, its first entry
    filled = uint64(0)  # bit b - 1 set: bucket b (>= 1) holds entries
    bits = np.zeros(1, np.float64)  # a time, to read its bits through `bits_u`
    bits_u = bits.view(np.uint64)
    last = uint64(0)  # the key taken last (the source's, 0.0, to begin with)
    # Per node, how far it is needed (-1: not, or settled); a node listed twice keeps the
    # larger time. `by_within` lists them nearest time first: once the search is past a
    # node's time, it need not wait for that node.
    within = np.full(n if early else 0, -1.0)
    dist[source] = 0.0
    key_of[0], time_of[0], link_of[0], after[0] = last, 0.0, source, -1
    first[0] = 0
    used = size = 1
    left = 0
    if early:
        for i in range(need.size):
            j, w = need[i], need_within[i]
            if w >= 0.0 and within[j] < 0.0:
                left += 1
            within[j] = max(within[j], w)
    by_within = np.argsort(need_within) if early else np.zeros(0, np.int64)
    passed = 0
    while size and (left > 0 or not early):
        if first[0] < 0:  # none at the last key: spread the lowest bucket's entries down
            b = int(trailing_zeros(filled)) + 1  # type: ignore[call-arg]
            filled &= ~(uint64(1) << uint64(b - 1))
            e = first[b]
            first[b] = -1
            last = key_of[e]
            f = after[e]
            while f >= 0:
                last = min(last, key_of[f])
                f = after[f]
            while e >= 0:  # each lands in a lower bucket, the smallest in bucket 0
                f = after[e]
                c = _radix_bucket(key_of[e], last)
                after[e], first[c] = first[c], e
                if c > 0:
                    filled |= uint64(1) << uint64(c - 1)
                e = f
        e = first[0]
        first[0] = after[e]
        size -= 1
        d, u = time_of[e], link_of[e]
        if d > dist[u]:
            continue
        if early:
            while passed < by_within.size and need_within[by_within[passed]] < d:
                j = need[by_within[passed]]
                if 0.0 <= within[j] < d:  # not settled, and no longer needed
                    within[j] = -1.0
                    left -= 1
                passed += 1
            if within[u] >= 0.0:
                within[u] = -1.0
                left -= 1
        if timed:  # arcs into u cost u's time, left on time
            via = deadline - _latest_entry_s(by_bin, t0, bin_s, u, deadline - d)
        for a in range(indptr[u], indptr[u + 1]):
            v = indices[a]
            nd = via if timed else d + data[a]
            if nd < dist[v] and nd <= limit:
                dist[v] = nd
                # Keyed no lower than d, the key taken: a key below it would break the
                # heap, and `via` rounded may fall a hair below d on a link of no time.
                bits[0] = max(nd, d)
                c = _radix_bucket(bits_u[0], last)
                key_of[used], time_of[used], link_of[used] = bits_u[0], nd, v
                after[used], first[c] = first[c], used
                if c > 0:
                    filled |= uint64(1) << uint64(c - 1)
                used += 1
                size += 1


@njit(cache=True)
def path_search(
    indptr: NDArray[np.int64] | NDArray[np.int32], indices: NDArray[np.int64] | NDArray[np.int32],
    data: NDArray[np.float64], by_bin: FloatArray, t0: float, bin_s: float, source: int,
    target: int, start: float,
) -> tuple[float, NDArray[np.int64]]:  # fmt: skip
    """Dijkstra from the end of `source` at `start` until `target` is settled; the
    arrival at the end of `target` and the path's nodes in order (inf and empty if
    unreachable). With binned times `by_bin` (`binned_time_s`), each link takes its time
    when entered (a label-setting search: exact where the times are FIFO), else the
    arc's `data`."""
    n = indptr.size - 1
    timed = by_bin.shape[0] > 0
    dist = np.full(n, np.inf)
    pred = np.full(n, -1, np.int64)
    heap_d = np.empty(indices.size + 1, np.float64)
    heap_v = np.empty(indices.size + 1, np.int64)
    dist[source] = start
    heap_d[0], heap_v[0] = start, source
    size = 1
    k = 0
    found = source == target
    while size and not found:
        d, u, size = heap_pop(heap_d, heap_v, size)
        if d > dist[u]:
            continue
        if u == target:
            found = True
            break
        if timed:  # every link entered from u is entered at d: one bin for them all
            k = _bin_of(by_bin, t0, bin_s, d)
        for e in range(indptr[u], indptr[u + 1]):
            v = indices[e]
            nd = d + (by_bin[k, v] if timed else data[e])
            if nd < dist[v]:
                dist[v] = nd
                pred[v] = u
                size = heap_push(heap_d, heap_v, size, nd, v)
    if not found:
        return np.inf, np.empty(0, np.int64)
    count = 1
    v = target
    while v != source:
        v = pred[v]
        count += 1
    out = np.empty(count, np.int64)
    v = target
    for k in range(count - 1, -1, -1):
        out[k] = v
        v = pred[v]
    return dist[target], out


_WORKER_GRAPH: sp.csr_matrix | None = None


def _init_worker(matrix: sp.csr_matrix) -> None:
    global _WORKER_GRAPH
    _WORKER_GRAPH = matrix


def _worker_chunk(rows: NDArray[np.int64], *, dtype: type[np.floating]) -> NDArray[np.floating]:
    # Cast before pickling: float32 halves what crosses the process boundary.
    return dijkstra(_WORKER_GRAPH, directed=True, indices=rows).astype(dtype)
