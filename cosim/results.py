"""A run's result files, built from its events (and SUMO's person records).

summary.json, requests.csv and epochs.csv come from replaying events.jsonl
(`cosim.metrics.RunEvents`), whether the run completed, was interrupted or
its SUMO crashed; each file is written atomically, so a reader sees either
the previous version or the whole new one.
"""

from __future__ import annotations

import contextlib
import functools
import gc
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, ParamSpec, TypeVar

import numpy as np

from cosim._io import atomic_path, ensure_output_dir, write_csv_atomic, write_json_atomic
from cosim.events import EpochDone, read_events
from cosim.metrics import REQUEST_COLUMNS, Outcome, RunEvents, driven_log, summarize_run
from cosim.traffic.outputs import personinfo_rides
from cosim.traffic.traversals import TRAVERSALS_FILE, TraversalTable

EPOCH_COLUMNS = ["t", "n_new", "n_pool", "n_rv_edges", "n_trips", "ilp_s", "total_s",
                 "objective", "n_assigned", "n_rebalanced", "n_rejected", "n_skipped",
                 "ilp_status", "idle_share"]  # fmt: skip
RESULT_FILES = ("summary.json", "requests.csv", "epochs.csv")
P = ParamSpec("P")
R = TypeVar("R")


def epoch_row(e: EpochDone) -> list[Any]:
    """The row of epochs.csv (blank where SUMO's own dispatcher decided)."""
    return [e.t] + ["" if v is None else v for v in (
        e.n_new, e.n_pool, e.n_rv_edges, e.n_trips, e.ilp_s, e.total_s, e.objective,
        e.n_assigned, e.n_rebalanced)] + [e.n_rejected, e.n_skipped, e.ilp_status,
                                          round(e.idle_share, 4)]  # fmt: skip


def _gc_paused(f: Callable[P, R]) -> Callable[P, R]:
    """`f` with Python's cyclic collector paused. Replaying and summing up a run build
    millions of objects that live to its end: on the default run the collector took
    0.9-1.1 s of the results' time walking them over and over (0.01 s paused)."""

    @functools.wraps(f)
    def paused(*args: P.args, **kwargs: P.kwargs) -> R:
        if not gc.isenabled():
            return f(*args, **kwargs)
        gc.disable()
        try:
            return f(*args, **kwargs)
        finally:
            # What survives goes to the oldest generation unwalked (both calls only move
            # lists): else the first young pass after would walk all of it once more.
            gc.freeze()
            gc.unfreeze()
            gc.enable()

    return paused


@_gc_paused
def replay(out_dir: Path) -> RunEvents:
    """The run's events in `out_dir`, replayed (an empty run if there are none)."""
    path = out_dir / "events.jsonl"
    return RunEvents.replay(read_events(path)) if path.exists() else RunEvents()


@_gc_paused
def write_results(
    out_dir: Path, *, status: str, max_wait_s: float, max_delay_s: float, wall_time_s: float,
    figures: bool = True, extra_faults: dict[str, int] | None = None,
    run: RunEvents | None = None,
) -> tuple[RunEvents, dict[str, Any]]:  # fmt: skip
    """Write summary.json, requests.csv, epochs.csv (and the figures) of the run in
    `out_dir` that ended with `status` (`run`: its events, if already replayed);
    returns the replayed run and its summary."""
    run = replay(out_dir) if run is None else run
    rides = personinfo_rides(out_dir / "sumo" / "personinfo.xml")
    path = out_dir / TRAVERSALS_FILE
    table = TraversalTable.read(path) if path.exists() else None  # read once for both uses
    traversals = table.fleet() if table is not None else None
    graph = _network_of(run)
    if traversals is not None and graph is not None:
        run.log = driven_log(run.log, traversals, dict(zip(graph.link_ids, graph.length_m,
                                                           strict=True)))  # fmt: skip
    direct_s = (realized_direct_s(table, run, graph)
                if graph is not None and table is not None else None)  # fmt: skip
    results, summary = summarize_run(run, status=status, max_wait_s=max_wait_s,
                                     max_delay_s=max_delay_s, wall_time_s=wall_time_s,
                                     rides=rides, traversals=traversals,
                                     direct_s=direct_s)  # fmt: skip
    for kind, n in (extra_faults or {}).items():
        summary["faults"][kind] = summary["faults"].get(kind, 0) + n
    write_csv_atomic(out_dir / "requests.csv", REQUEST_COLUMNS, [o.row() for o in results])
    write_csv_atomic(out_dir / "epochs.csv", EPOCH_COLUMNS, [epoch_row(e) for e in run.epochs])
    if figures:
        _figures(out_dir, run, results, max_wait_s=max_wait_s, max_delay_s=max_delay_s,
                 traversals=traversals, graph=graph)  # fmt: skip
    write_json_atomic(out_dir / "summary.json", summary)  # last: it says the run is written
    return run, summary


def import_for_results() -> None:
    """Import the modules `write_results` loads lazily (matplotlib, numba's searches,
    the network's graph), so that a process waiting on its run can do it meanwhile: in
    a profile of the default run's results (cProfile) they took 1.3 of 8.2 s."""
    import importlib

    for name in ("cosim.graph", "cosim.ruler", "cosim.paths", "cosim.plots",
                 "matplotlib.pyplot"):  # fmt: skip
        with contextlib.suppress(Exception):  # the results' own import says what failed
            importlib.import_module(name)


def _network_of(run: RunEvents) -> Any:
    """The run's link graph, or None if the run never said, or its network is gone."""
    from cosim.graph import load_link_graph

    if run.started is None or not Path(run.started.network).exists():
        return None
    return load_link_graph(run.started.network)


def realized_direct_s(
    table: TraversalTable, run: RunEvents, graph: Any
) -> dict[str, float] | None:  # fmt: skip
    """Each request's direct time over the link times SUMO realized in the run (its
    traversals in `table`) on `graph` (`cosim.ruler`); None if there are none."""
    from cosim.ruler import direct_times_s, realized_profile

    index = {lid: i for i, lid in enumerate(graph.link_ids)}
    traversals = table.traversals(index)
    records = [r for r in run.ledger.records.values()
               if r.origin in index and r.destination in index]  # fmt: skip
    if not len(traversals) or not records:
        return None
    profile = realized_profile(traversals, graph.link_time_s(meso=True),
                               t0_s=float(traversals.t_in_s.min()),
                               t1_s=float(traversals.t_in_s.max()) + 1.0)  # fmt: skip
    direct = direct_times_s(
        graph, profile, np.array([index[r.origin] for r in records]),
        np.array([index[r.destination] for r in records]),
        np.array([r.t_request_s for r in records]),
    )  # fmt: skip
    return {r.id: float(d) for r, d in zip(records, direct, strict=True)}


def _figures(
    out_dir: Path, run: RunEvents, results: list[Outcome], *, max_wait_s: float,
    max_delay_s: float, traversals: Mapping[str, Sequence[tuple[str, float, float]]] | None,
    graph: Any,
) -> None:  # fmt: skip
    from cosim import plots

    folder = ensure_output_dir(out_dir / "figures")
    drawings = plots.run_figures(
        results, run.log, [e.t for e in run.epochs], [e.occupancy for e in run.epochs],
        max_wait_s=max_wait_s, max_delay_s=max_delay_s,
    )  # fmt: skip
    served = [o for o in results if o.status == "served"]
    rides = [(run.adherence.rides[o.request_id], o) for o in served
             if o.request_id in run.adherence.rides]  # fmt: skip
    solo = [(r.ride_s, o.t_dropoff - o.t_pickup) for r, o in rides if r.solo and r.ride_s > 0]
    picks = [(r.pickup_s - o.t_request, o.wait_s) for r, o in rides if r.pickup_s == r.pickup_s]
    if solo and picks:
        drawings["plan_adherence.png"] = plots.plot_plan_adherence(
            [a for a, _ in solo], [b for _, b in solo], [a for a, _ in picks],
            [b for _, b in picks],
        )  # fmt: skip
    if traversals and graph is not None:
        drawings["time_lost.png"] = plots.plot_time_lost(
            graph, _time_lost_h(graph, served, traversals))
    import matplotlib.pyplot as plt

    for name, (fig, _) in drawings.items():
        with atomic_path(folder / name) as tmp:
            fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
        plt.close(fig)  # a process that writes many runs' results keeps none of them


def _time_lost_h(
    graph: Any, served: Sequence[Outcome],
    traversals: Mapping[str, Sequence[tuple[str, float, float]]],
) -> Any:
    """Per link, the customer-hours spent riding on it beyond its free-flow time (a
    link driven with three on board counts three times)."""
    from cosim.adherence import BOUNDARY_S

    index = {lid: i for i, lid in enumerate(graph.link_ids)}
    free_s = graph.link_time_s(meso=True)
    lost = np.zeros(graph.n_links)
    for o in served:
        for link, t_in, t_out in traversals.get(o.vehicle, ()):
            k = index.get(link)
            if k is None or t_out != t_out:
                continue
            # Only the ride's part of it: a taxi idles at its last dropoff's link end.
            start, stop = max(t_in, o.t_pickup - BOUNDARY_S), min(t_out, o.t_dropoff)
            if stop > start:
                lost[k] += max(stop - start - free_s[k], 0.0)
    return lost / 3600.0


def clear_results(out_dir: Path) -> None:
    """Remove an earlier run's result files from `out_dir`, so that a run that fails
    early never leaves one that looks finished."""
    for name in RESULT_FILES:
        (out_dir / name).unlink(missing_ok=True)
