"""A run of the background traffic alone, sampled like the co-simulation samples it."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from cosim.config import Config
from cosim.graph import LinkGraph
from cosim.traffic.speeds import SpeedSampler
from cosim.traffic.sumo import KernelStats, SumoKernel


@dataclass
class BackgroundRun:
    sampler: SpeedSampler
    stats: KernelStats
    wall_s: float
    sim_s: float
    snapshot_t_s: float
    snapshot_ratio: NDArray[np.float64]  # speed / free flow per link at the snapshot

    def window_speed_ratio(self, begin_s: float, end_s: float) -> float:
        """Mean of the sampled network speed ratios in (begin_s, end_s]."""
        values = [h.speed_ratio for h in self.sampler.history if begin_s < h.t_s <= end_s]
        return float(np.mean(values)) if values else float("nan")


def run_background(
    config: Config,
    graph: LinkGraph,
    net_path: Path,
    route_file: Path | None,
    *,
    begin_s: float,
    end_s: float,
    snapshot_s: float,
    progress: bool = False,
) -> BackgroundRun:
    """Simulate [begin_s, end_s) with the background routes, sampling link speeds."""
    traffic = config.traffic
    sampler = SpeedSampler(graph.speed_limit_mps, smoothing=traffic.speed_smoothing)
    snapshot = np.ones(graph.n_links)
    started = time.perf_counter()
    kernel = SumoKernel(
        net_path, graph.link_ids, route_files=[route_file] if route_file else [],
        begin_s=begin_s, end_s=end_s, scale=traffic.background_scale, seed=config.sim.seed,
    )  # fmt: skip
    with kernel, tqdm(total=end_s - begin_s, unit="sim s", disable=not progress) as bar:
        t = begin_s
        while t < end_s:
            step_to = min(t + traffic.speed_sample_s, end_s)
            kernel.step_to(step_to)
            bar.update(step_to - t)
            t = step_to
            raw, counts = kernel.link_states()
            sampler.update(t, raw, counts)
            if abs(t - snapshot_s) < traffic.speed_sample_s / 2:
                snapshot = sampler.last_reading_mps / graph.speed_limit_mps
    return BackgroundRun(
        sampler, kernel.stats, time.perf_counter() - started, end_s - begin_s, snapshot_s, snapshot
    )
