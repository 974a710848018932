"""Link traversals: when each vehicle entered and left each link as SUMO drove it,
and the link times the planner reads from them, queues included.

Pure numpy and dicts: the kernel reports every vehicle's link each step
(`TraversalRecorder.observe`). A traversal counts from the step a vehicle is
first seen on a link it entered from another link to the step it is first
seen on the next one; the link a vehicle departs on and the one it arrives on
are not traversals (it neither entered nor left them at an end).

A taxi's traversal is marked `stopped` if it held one of the taxi's stops (a
pickup, a dropoff, parking at its route's end): its time then is not the
link's. The kernel says so (`TraversalRecorder.mark_stopped`). The planner's
link times still use the background's traversals alone (docs/method.md).

`queue_aware_link_times` is the estimator the live modes plan on
(docs/method.md, "Link times"): SUMO's mean speed sees only part of a queue,
the time vehicles spend on a link sees all of it.
"""

from __future__ import annotations

import csv
import gzip
import zlib
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import repeat
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

BACKGROUND = -1  # the `vehicle` of a traversal by a vehicle outside the fleet


@dataclass(frozen=True)
class Traversals:
    """Finished traversals as parallel arrays."""

    link: NDArray[np.int64]
    t_in_s: NDArray[np.float64]
    t_out_s: NDArray[np.float64]
    vehicle: NDArray[np.int64]  # index into the fleet, BACKGROUND otherwise
    next_link: NDArray[np.int64] = None  # type: ignore[assignment]  # the link it left to; -1
    # a taxi's traversal that held one of its stops; never a background one
    stopped: NDArray[np.bool_] = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.next_link is None:
            object.__setattr__(self, "next_link", np.full(self.link.size, -1, np.int64))
        if self.stopped is None:
            object.__setattr__(self, "stopped", np.zeros(self.link.size, bool))

    @property
    def duration_s(self) -> NDArray[np.float64]:
        return self.t_out_s - self.t_in_s

    def __len__(self) -> int:
        return int(self.link.size)

    def where(self, mask: NDArray[np.bool_]) -> Traversals:
        return Traversals(self.link[mask], self.t_in_s[mask], self.t_out_s[mask],
                          self.vehicle[mask], self.next_link[mask], self.stopped[mask])  # fmt: skip

    @classmethod
    def empty(cls) -> Traversals:
        return cls(np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0, np.int64))

    @classmethod
    def concat(cls, parts: Iterable[Traversals]) -> Traversals:
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, f) for p in parts])
                     for f in ("link", "t_in_s", "t_out_s", "vehicle", "next_link",
                               "stopped")))  # fmt: skip


class TraversalRecorder:
    """Turns each step's (vehicle, link) readings into traversals.

    `fleet` maps the fleet's vehicle ids to their index; other vehicles are
    background. Roads off the link graph (internal edges) are ignored: the
    vehicle stays on its last link until it shows on the next one.
    """

    def __init__(self, link_index: Mapping[str, int], fleet: Mapping[str, int], *,
                 fleet_stops_known: bool = True) -> None:  # fmt: skip
        """`fleet_stops_known` False (SUMO's own dispatchers route the taxis out of our
        sight): every taxi traversal counts as `stopped`."""
        self.link_index = dict(link_index)
        self.fleet = dict(fleet)
        self.fleet_stops_known = fleet_stops_known
        # vehicle -> (link, entered at, whether it entered from another link)
        self.current: dict[str, tuple[int, float, bool]] = {}
        self._holds_stop: set[str] = set()  # taxis whose current traversal held a stop
        self._link: list[int] = []
        self._t_in: list[float] = []
        self._t_out: list[float] = []
        self._vehicle: list[int] = []
        self._next: list[int] = []
        self._stopped: list[bool] = []

    def mark_stopped(self, vehicle: str) -> None:
        """The vehicle stops (or parks) on the link it is on now."""
        if vehicle in self.current:
            self._holds_stop.add(vehicle)

    def _stopped_now(self, vehicle: str) -> bool:
        if vehicle not in self.fleet:
            return False
        return not self.fleet_stops_known or vehicle in self._holds_stop

    def observe(self, t_s: float, vehicles: Sequence[str], roads: Sequence[str],
                arrived: Iterable[str] = ()) -> list[tuple[str, str]]:  # fmt: skip
        """One step: each vehicle's road now; `arrived` left the simulation this step.
        Returns the (vehicle, road) of those first seen on a link, or on a new one."""
        current, index, fleet, holds = self.current, self.link_index, self.fleet, self._holds_stop
        moved: list[tuple[str, str]] = []
        # Bound once: this loop sees a million segment changes a run.
        add_link, add_in, add_out = self._link.append, self._t_in.append, self._t_out.append
        add_vehicle, add_next = self._vehicle.append, self._next.append
        add_stopped, known = self._stopped.append, self.fleet_stops_known
        for vehicle, road in zip(vehicles, roads, strict=True):
            link = index.get(road)
            if link is None:
                continue
            now = current.get(vehicle)
            if now is None:
                current[vehicle] = (link, t_s, False)
                moved.append((vehicle, road))
            elif now[0] != link:
                if now[2]:
                    add_link(now[0])
                    add_in(now[1])
                    add_out(t_s)
                    taxi = fleet.get(vehicle, BACKGROUND)
                    add_vehicle(taxi)
                    add_next(link)
                    # `_stopped_now`, inlined
                    add_stopped(taxi != BACKGROUND and (not known or vehicle in holds))
                holds.discard(vehicle)
                current[vehicle] = (link, t_s, True)
                moved.append((vehicle, road))
        for vehicle in arrived:
            current.pop(vehicle, None)
            self._holds_stop.discard(vehicle)
        return moved

    def take(self) -> Traversals:
        """The traversals finished since the last call."""
        out = Traversals(np.asarray(self._link, np.int64), np.asarray(self._t_in, np.float64),
                         np.asarray(self._t_out, np.float64), np.asarray(self._vehicle, np.int64),
                         np.asarray(self._next, np.int64),
                         np.asarray(self._stopped, bool))  # fmt: skip
        self._link, self._t_in, self._t_out, self._vehicle, self._next = [], [], [], [], []
        self._stopped = []
        return out

    def stuck(self, t_s: float, limit_s: float) -> list[str]:
        """Vehicles outside the fleet that have been on their link longer than `limit_s`."""
        return [v for v, (_, t_in, _) in self.current.items()
                if t_s - t_in > limit_s and v not in self.fleet]  # fmt: skip

    def lingering(self, t_s: float, min_s: float) -> list[tuple[str, int, float]]:
        """(vehicle, link, entered) of background vehicles that entered their link from
        another and have been on it longer than `min_s`."""
        return [(v, link, t_in) for v, (link, t_in, entered) in self.current.items()
                if entered and t_s - t_in > min_s and v not in self.fleet]  # fmt: skip

    def forget(self, vehicles: Iterable[str]) -> None:
        """These vehicles left the simulation without arriving."""
        for v in vehicles:
            self.current.pop(v, None)
            self._holds_stop.discard(v)

    def open_fleet(self) -> Traversals:
        """The fleet's links in progress, as traversals not yet left (t_out nan)."""
        rows = [(link, t_in, self.fleet[v], self._stopped_now(v))
                for v, (link, t_in, _) in self.current.items() if v in self.fleet]  # fmt: skip
        if not rows:
            return Traversals.empty()
        links, t_in, vehicle, stopped = zip(*rows, strict=True)
        return Traversals(np.asarray(links, np.int64), np.asarray(t_in, np.float64),
                          np.full(len(rows), np.nan), np.asarray(vehicle, np.int64),
                          np.full(len(rows), -1, np.int64), np.asarray(stopped, bool))  # fmt: skip

    def on_links(self, *, background_only: bool = True) -> tuple[NDArray[np.int64],
                                                                   NDArray[np.float64]]:
        """(link, entry time) of the vehicles on a link they entered from another one."""
        rows = [(link, t_in) for v, (link, t_in, entered) in self.current.items()
                if entered and not (background_only and v in self.fleet)]  # fmt: skip
        if not rows:
            return np.zeros(0, np.int64), np.zeros(0)
        links, t_in = zip(*rows, strict=True)
        return np.asarray(links, np.int64), np.asarray(t_in, np.float64)


def queue_aware_link_times(
    t_s: float, reading_s: NDArray[np.float64], exits: Traversals,
    on_link: tuple[NDArray[np.int64], NDArray[np.float64]], *, window_s: float,
) -> NDArray[np.float64]:  # fmt: skip
    """Per link, the time a vehicle entering now is expected to spend on it.

    Where background vehicles left the link in the last `window_s`: the larger of
    their mean time on it and the time at SUMO's mean-speed reading
    (`reading_s`). Where none left it: the larger of the reading and the longest
    time a background vehicle still on it has spent so far (a queue that is not
    discharging, behind a red light say, shows only there). The longest time is
    not used where vehicles do leave: it is an extreme of many, and planned
    routes add up the bias of every link (docs/method.md, "Link times").
    """
    out = np.asarray(reading_s, np.float64).copy()
    n = out.size
    recent = exits.where((exits.t_out_s > t_s - window_s) & (exits.vehicle == BACKGROUND))
    count = np.bincount(recent.link, minlength=n)
    has = count > 0
    if has.any():
        total = np.bincount(recent.link, weights=recent.duration_s, minlength=n)
        out[has] = np.maximum(out[has], total[has] / count[has])
    links, t_in = on_link
    if links.size:
        spent = np.zeros(n)
        np.maximum.at(spent, links, t_s - t_in)
        out[~has] = np.maximum(out[~has], spent[~has])
    return out


def movement_delays_s(
    t_s: float, link_s: NDArray[np.float64], tails: NDArray[np.int64],
    heads: NDArray[np.int64], exits: Traversals,
    waiting: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]], *,
    window_s: float,
) -> NDArray[np.float64]:  # fmt: skip
    """Per arc i -> j of the link graph, how much longer than `link_s[i]` a vehicle
    leaving link i towards j spends on it: the turn's own queue.

    Meso queues each turn of a link apart, so a blocked turn holds its vehicles
    while the others flow. Where background vehicles made the turn in the last
    `window_s`: their mean time on i, less `link_s[i]`; where none did: the
    longest time a vehicle waiting for the turn (`waiting`: its link, its next
    link, when it entered) has spent so far, less `link_s[i]`. Never below 0.
    """
    n = link_s.size
    keys = tails * n + heads
    order = np.argsort(keys, kind="stable")

    def arc_of(i: NDArray[np.int64], j: NDArray[np.int64]) -> NDArray[np.int64]:
        k = i * n + j
        at = np.minimum(np.searchsorted(keys[order], k), keys.size - 1)
        return np.where(keys[order][at] == k, order[at], -1)

    out = np.zeros(keys.size)
    recent = exits.where((exits.t_out_s > t_s - window_s) & (exits.vehicle == BACKGROUND)
                         & (exits.next_link >= 0))  # fmt: skip
    seen = np.zeros(keys.size, bool)
    if len(recent):
        arcs = arc_of(recent.link, recent.next_link)
        ok = arcs >= 0
        total = np.bincount(arcs[ok], weights=recent.duration_s[ok], minlength=keys.size)
        count = np.bincount(arcs[ok], minlength=keys.size)
        seen = count > 0
        out[seen] = total[seen] / count[seen] - link_s[tails[seen]]
    links, nexts, t_in = waiting
    if links.size:
        arcs = arc_of(links, nexts)
        ok = arcs >= 0
        spent = np.zeros(keys.size)
        np.maximum.at(spent, arcs[ok], t_s - t_in[ok])
        blocked = ~seen & (spent > 0)
        out[blocked] = spent[blocked] - link_s[tails[blocked]]
    return np.maximum(out, 0.0)


TRAVERSALS_FILE = "traversals.csv.gz"  # in a run's output folder
# vehicle: a taxi's id, or empty; next: the link it left to (empty at the end of the run);
# stopped: 1 if the taxi stopped or parked on the link, 0 if not, empty for background
TRAVERSAL_COLUMNS = ("link", "t_in", "t_out", "vehicle", "next", "stopped")
_FORMER_COLUMNS = 5  # files written before `stopped`: every taxi row counts as stopped


def append_traversals(path: Path, chunk: Traversals, link_ids: Sequence[str],
                      fleet_ids: Sequence[str]) -> None:  # fmt: skip
    """Append `chunk` to the gzipped CSV at `path` (header first if it is new).

    Each call writes one complete gzip member, so a run that dies mid-way leaves
    every earlier chunk readable.
    """
    new = not path.exists()
    lines = [",".join(TRAVERSAL_COLUMNS)] if new else []
    names = [*fleet_ids, ""]  # BACKGROUND (-1) indexes the empty name
    ids = [*link_ids, ""]  # -1 (no next link) indexes the empty name
    # Column by column, then joined: in a profile of the default run this writer took
    # 0.74 s, against 0.88 s for one f-string a row.
    vehicles = chunk.vehicle.tolist()
    flags = [("1" if stopped else "0") if vehicle != BACKGROUND else ""
             for vehicle, stopped in zip(vehicles, chunk.stopped.tolist(), strict=True)]
    lines += map(",".join, zip(
        [link_ids[link] for link in chunk.link.tolist()], _whole_s(chunk.t_in_s),
        _whole_s(chunk.t_out_s), [names[vehicle] for vehicle in vehicles],
        [ids[nxt] for nxt in chunk.next_link.tolist()], flags, strict=True,
    ))  # fmt: skip
    if not lines:
        return
    # Level 1, not gzip's default 9: on one run's traversals at background_scale 0.24
    # (11.8 MB of CSV) level 9 took 29 s and level 1 took 1.1 s on a busy machine, for
    # a file 40% larger (3.6 MB against 2.6 MB).
    with gzip.open(path, "at", compresslevel=1, encoding="utf-8", newline="") as stream:
        stream.write("\n".join(lines) + "\n")


def _whole_s(times_s: NDArray[np.float64]) -> list[str]:
    """Times as "%.0f" writes them (to the nearest second, ties to even)."""
    if np.all((times_s >= 0.0) & (times_s < 2.0**53)):  # no nan or inf, no minus sign
        return list(map(str, np.rint(times_s).astype(np.int64).tolist()))
    return [f"{t:.0f}" for t in times_s.tolist()]


class TraversalTable:
    """The rows of a traversal file (as `append_traversals` writes it), parsed once for
    every reading of them: each name (of a link, a next link or a taxi) as a number
    into `names`, the times as floats.

    A last member cut short by a crash is dropped with whatever it held.
    """

    def __init__(
        self, names: list[str], link: NDArray[np.int64], t_in_s: NDArray[np.float64],
        t_out_s: NDArray[np.float64], vehicle: NDArray[np.int64], next_link: NDArray[np.int64],
        stopped: NDArray[np.bool_] | None,
    ) -> None:  # fmt: skip
        """`stopped` None: a file from before that column (every taxi row counts)."""
        self.names = names
        self.link, self.t_in_s, self.t_out_s = link, t_in_s, t_out_s
        self.vehicle, self.next_link, self.stopped = vehicle, next_link, stopped

    @classmethod
    def read(cls, path: Path) -> TraversalTable:
        """The table of the file at `path` (empty if it holds no rows it can read)."""
        text = _complete_members(path).decode("utf-8")
        if "\r" in text:
            text = text.replace("\r\n", "\n")
        quoted = '"' in text
        lines = text.split("\n")
        del text
        if lines and not lines[-1]:
            lines.pop()
        first = 0
        if lines and tuple(lines[0].split(",")) in (TRAVERSAL_COLUMNS,
                                                    TRAVERSAL_COLUMNS[:_FORMER_COLUMNS]):
            first = 1  # fmt: skip
        columns = _Columns()
        widths = (len(TRAVERSAL_COLUMNS), _FORMER_COLUMNS)
        width = lines[first].count(",") + 1 if len(lines) > first else 0  # one file, one width
        if (width in widths and not quoted
                and set(map(str.count, lines[first:], repeat(","))) == {width - 1}):  # fmt: skip
            # Every row plain and whole, as our writer leaves them: one split for many
            # rows. Row by row (csv.reader, a list per row) took 1.0-1.4 s of the default
            # run's 578,700 rows. In chunks, so that the strings of few rows are held.
            for start in range(first, len(lines), _CHUNK_ROWS):
                flat = ",".join(lines[start:start + _CHUNK_ROWS]).split(",")
                columns.add([flat[k::width] for k in range(width)])
        elif len(lines) > first:
            rows = list(csv.reader(lines[first:]))
            width = len(rows[0])
            rows = [r for r in rows if len(r) == width]
            if width in widths and rows:
                columns.add([list(c) for c in zip(*rows, strict=True)])
        return columns.table(former=width == _FORMER_COLUMNS)

    def __len__(self) -> int:
        return int(self.link.size)

    def traversals(self, link_index: Mapping[str, int],
                   fleet_index: Mapping[str, int] | None = None) -> Traversals:  # fmt: skip
        """The rows on links of `link_index`. A taxi's row is the fleet's whether or
        not `fleet_index` names it (those it does not name are numbered after the ones
        it does, in the file's order)."""
        lut = np.array([link_index.get(name, -1) for name in self.names], np.int64)
        links = lut[self.link]
        keep = links >= 0
        if not keep.any():
            return Traversals.empty()
        vehicle = self.vehicle[keep]
        taxi_rows = vehicle != self._no_vehicle
        fleet = dict(fleet_index or {})
        codes, first_row = np.unique(vehicle[taxi_rows], return_index=True)
        numbers = np.full(len(self.names), BACKGROUND, np.int64)
        for code in codes[np.argsort(first_row)].tolist():  # in the file's order
            numbers[code] = fleet.setdefault(self.names[code], len(fleet))
        stopped = taxi_rows if self.stopped is None else taxi_rows & self.stopped[keep]
        return Traversals(links[keep], self.t_in_s[keep], self.t_out_s[keep], numbers[vehicle],
                          lut[self.next_link[keep]], stopped)  # fmt: skip

    def fleet(self) -> dict[str, list[tuple[str, float, float]]]:
        """Each taxi's rows as (link, entered, left), in the order it entered them; left
        is nan for the link it was on when the run ended."""
        out: dict[str, list[tuple[str, float, float]]] = {}
        rows = np.flatnonzero(self.vehicle != self._no_vehicle)
        names = self.names
        for v, link, a, b in zip(self.vehicle[rows].tolist(), self.link[rows].tolist(),
                                 self.t_in_s[rows].tolist(), self.t_out_s[rows].tolist(),
                                 strict=True):  # fmt: skip
            out.setdefault(names[v], []).append((names[link], a, b))
        for taxi in out.values():
            taxi.sort(key=lambda r: r[1])
        return out

    @property
    def _no_vehicle(self) -> int:
        """The number of the empty name, a background row's `vehicle`."""
        return self.names.index("") if "" in self.names else -1


_CHUNK_ROWS = 100_000


class _Columns:
    """A traversal table built chunk by chunk of string columns."""

    def __init__(self) -> None:
        self.codes: defaultdict[str, int] = defaultdict()
        self.codes.default_factory = self.codes.__len__  # a new name takes the next number
        self.parts: list[list[NDArray[Any]]] = []
        self.flags: list[NDArray[np.bool_]] = []

    def add(self, columns: list[list[str]]) -> None:
        code = self.codes.__getitem__
        self.parts.append([
            np.array(list(map(code, columns[0])), np.int64),
            np.array(columns[1], np.float64), np.array(columns[2], np.float64),
            np.array(list(map(code, columns[3])), np.int64),
            np.array(list(map(code, columns[4])), np.int64),
        ])  # fmt: skip
        if len(columns) > _FORMER_COLUMNS:
            self.flags.append(np.array([f == "1" for f in columns[5]], bool))

    def table(self, *, former: bool) -> TraversalTable:
        names = list(self.codes)
        if not self.parts:
            empty = np.zeros(0, np.int64)
            return TraversalTable(names, empty, np.zeros(0), np.zeros(0), empty, empty, None)
        link, t_in, t_out, vehicle, nxt = (np.concatenate(c) for c in zip(*self.parts, strict=True))
        stopped = None if former else np.concatenate(self.flags)
        return TraversalTable(names, link, t_in, t_out, vehicle, nxt, stopped)


def _complete_members(path: Path) -> bytes:
    """The contents of the gzip members of `path` that are whole."""
    data, parts = path.read_bytes(), []
    while data:
        member = zlib.decompressobj(wbits=31)  # 31: a gzip header and trailer
        try:
            part = member.decompress(data)
        except zlib.error:
            break  # not gzip from here on
        if not member.eof:
            break  # the crash's unfinished member
        parts.append(part)
        data = member.unused_data
    return b"".join(parts)


def read_traversals(path: Path, link_index: Mapping[str, int],
                    fleet_index: Mapping[str, int] | None = None) -> Traversals:  # fmt: skip
    """The traversals of `path` on links of `link_index` (`TraversalTable.traversals`)."""
    return TraversalTable.read(path).traversals(link_index, fleet_index)


def fleet_traversals(path: Path) -> dict[str, list[tuple[str, float, float]]] | None:
    """Each taxi's traversals in `path` (`TraversalTable.fleet`); None if the run wrote
    no such file."""
    return TraversalTable.read(path).fleet() if path.exists() else None
