"""Link times ahead: the profiles of earlier runs, and the forecast built on them.

`dispatch.travel_times = "oracle"` plans on the link times a finished run of
the same scenario and seed realized (`cosim.ruler.LinkTimeProfile`): nobody
has these in practice; they show how close a mode comes to perfect knowledge.
`"predictive"` plans on a forecast from the live reading and a time-of-day
profile learned from a training run of the same scenario with another seed
(sim.seed + TRAINING_SEED_OFFSET):

    F(t + h) = P(t + h) * (L(t) / P(t)) ** exp(-h / ANOMALY_TAU_S)

per link, for h up to LOOKAHEAD_S (held there beyond): the live reading's
departure from the profile fades as the horizon grows, and the profile
carries the time of day (docs/method.md, "Link times ahead"). Both modes
time each leg of a plan, and the route the taxi is sent on, with the link
times of when each link is reached (time-dependent searches, `cosim.paths`);
what needs one set of link times (rebalancing, a request's planned direct
time, a leg without a deadline) takes those `LOOKAHEAD_S` from now.

The runs behind a profile are ordinary `cosim run`s in `dynamic` mode,
kept with their profile in the cache (like the routed background traffic)
under the id of their configuration, so each is run once.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from cosim._io import cache_dir, exclusive
from cosim.config import Config
from cosim.errors import CosimError
from cosim.ruler import LinkTimeProfile, realized_profile
from cosim.traffic.traversals import TRAVERSALS_FILE, read_traversals

if TYPE_CHECKING:
    from cosim.graph import LinkGraph

LOOKAHEAD_S = 240.0  # how far the forecast reaches; one set of times is taken there
ANOMALY_TAU_S = 150.0
TRAINING_SEED_OFFSET = 100
PROFILE_MODES = ("oracle", "predictive")
PROFILE_VERSION = 2  # 1 counted the taxis' own traversals (their idle stops) in the profile


def reference_config(config: Config) -> Config:
    """The run whose realized link times a profile mode plans on: the same scenario in
    dynamic mode, at the same seed (oracle) or at the training seed (predictive)."""
    seed = config.sim.seed
    if config.dispatch.travel_times == "predictive":
        seed += TRAINING_SEED_OFFSET
    return dataclasses.replace(
        config,
        dispatch=dataclasses.replace(config.dispatch, travel_times="dynamic"),
        sim=dataclasses.replace(config.sim, seed=seed),
    )


def profile_path(config: Config) -> Path:
    """Where the profile of `config`'s reference run is kept."""
    # The version names how profiles are made: a change to it rebuilds them.
    return (cache_dir() / f"profiles-v{PROFILE_VERSION}" / reference_config(config).run_id()
            / "profile.npz")  # fmt: skip


def ensure_profile(config: Config, run: Callable[[Config, Path], int]) -> Path:
    """The profile `config` plans on, running its reference run first if it is not
    cached (`run(config, out_dir)` returns the run's exit status)."""
    path = profile_path(config)
    if path.exists():
        return path
    # Runs of a sweep may want one reference at once: one runs it, the others wait for it.
    with exclusive(path.with_suffix(".lock")):
        if path.exists():
            return path
        _make_profile(config, path, run)
    return path


def adopt_reference(config: Config, run_dir: Path) -> bool:
    """Cache the profile of `config` from `run_dir`, a complete run of its reference
    (a sweep's dynamic run, say), instead of running that again; whether it is cached
    now. Never waits: while another process makes the profile, it leaves it be."""
    path = profile_path(config)
    if path.exists():
        return True
    with exclusive(path.with_suffix(".lock"), wait=False) as held:
        if not held or path.exists():
            return path.exists()
        _save_profile(reference_config(config), run_dir, path)
    return True


def _make_profile(config: Config, path: Path, run: Callable[[Config, Path], int]) -> None:
    reference = reference_config(config)
    out = path.parent / "run"
    status = run(reference, out)
    traversals = out / TRAVERSALS_FILE
    if status != 0 or not traversals.exists():
        raise CosimError(f"the reference run for dispatch.travel_times = "
                         f"{config.dispatch.travel_times} did not finish (exit status "
                         f"{status}; its outputs are in {out})")  # fmt: skip
    _save_profile(reference, out, path)


def _save_profile(reference: Config, out: Path, path: Path) -> None:
    from cosim.demand.build import network_file
    from cosim.graph import load_link_graph

    graph = load_link_graph(network_file(reference))
    profile = profile_of_run(out, graph)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, t0_s=profile.t0_s, bin_s=profile.bin_s, times_s=profile.times_s,
                        links=_links_digest(graph))  # fmt: skip
    tmp.replace(path)


def profile_of_run(out_dir: Path, graph: LinkGraph) -> LinkTimeProfile:
    """The realized profile of the finished run in `out_dir`."""
    index = {lid: i for i, lid in enumerate(graph.link_ids)}
    traversals = read_traversals(out_dir / TRAVERSALS_FILE, index)
    if not len(traversals):
        raise CosimError(f"{out_dir / TRAVERSALS_FILE}: no link traversals to learn from")
    return realized_profile(traversals, graph.link_time_s(meso=True),
                            t0_s=float(traversals.t_in_s.min()),
                            t1_s=float(traversals.t_in_s.max()) + 1.0)  # fmt: skip


def load_profile(path: Path, graph: LinkGraph) -> LinkTimeProfile:
    """A cached profile, checked against the network it is for."""
    with np.load(path) as data:
        if str(data["links"]) != _links_digest(graph):
            raise CosimError(f"{path}: a profile of another network; delete it to rebuild")
        return LinkTimeProfile(float(data["t0_s"]), float(data["bin_s"]),
                               np.asarray(data["times_s"], np.float64))  # fmt: skip


def forecast_s(live_s: NDArray[np.float64], profile: LinkTimeProfile, t_s: float,
               horizon_s: float) -> NDArray[np.float64]:  # fmt: skip
    """Per link, the forecast time for a vehicle entering `horizon_s` from `t_s`."""
    now, ahead = profile.at(t_s), profile.at(t_s + horizon_s)
    weight = float(np.exp(-horizon_s / ANOMALY_TAU_S))
    return ahead * (np.asarray(live_s, np.float64) / now) ** weight


def forecast_profile(live_s: NDArray[np.float64], profile: LinkTimeProfile, t_s: float, *,
                     max_horizon_s: float = LOOKAHEAD_S) -> LinkTimeProfile:  # fmt: skip
    """The forecast made at `t_s` for every bin of the profile, each bin at the horizon
    of its middle: bins already begun take the live reading, and bins beyond
    `max_horizon_s` hold the forecast at that horizon (farther ahead the training
    run's own jams would stand in for this run's; docs/method.md)."""
    n_bins = profile.times_s.shape[1]
    mids = profile.t0_s + (np.arange(n_bins) + 0.5) * profile.bin_s
    horizons = np.clip(mids - t_s, 0.0, max_horizon_s)
    cols = np.clip(((t_s + horizons - profile.t0_s) // profile.bin_s).astype(np.int64),
                   0, n_bins - 1)  # fmt: skip
    anomaly = np.asarray(live_s, np.float64) / profile.at(t_s)
    # Bins begun and bins beyond the horizon share their column and weight: each
    # distinct pair is computed once (the powers were most of an epoch's forecast).
    pairs, inverse = np.unique(np.stack([cols.astype(np.float64), horizons]), axis=1,
                               return_inverse=True)  # fmt: skip
    distinct = (profile.times_s[:, pairs[0].astype(np.int64)]
                * anomaly[:, None] ** np.exp(-pairs[1] / ANOMALY_TAU_S))  # fmt: skip
    return LinkTimeProfile(profile.t0_s, profile.bin_s, distinct[:, inverse.reshape(-1)])


def _links_digest(graph: LinkGraph) -> str:
    return hashlib.sha256("\n".join(graph.link_ids).encode()).hexdigest()[:16]
