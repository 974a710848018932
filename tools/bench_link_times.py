"""Live link times against what vehicles then spent on the links; one JSON line.

Runs the default scenario's background traffic alone in SUMO meso (17:00 to
18:00, every vehicle's link read each step) and, at every reading of the
dispatch window (each `dispatch.epoch_s` from 17:15 to 17:45), compares two
estimates of each link's time with the mean time the vehicles entering it in
the next epoch actually spent on it:

- the peer: SUMO's mean speed on the link (`edge.getLastStepMeanSpeed`), as
  a meso link time (`cosim.graph.meso_link_time_s`);
- ours: `cosim.traffic.traversals.queue_aware_link_times` on the same reading.

Errors are weighted by the vehicles entering; "queued" are the link-epochs
where those vehicles took more than 3 times the link's free-flow time.

Usage: python tools/bench_link_times.py [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from cosim.traffic.traversals import BACKGROUND, Traversals


def _errors(est: np.ndarray, truth: np.ndarray, weight: np.ndarray) -> tuple[float, float]:
    """Weighted mean absolute error and mean error (bias)."""
    if not weight.sum():
        return float("nan"), float("nan")
    return (float(np.sum(np.abs(est - truth) * weight) / weight.sum()),
            float(np.sum((est - truth) * weight) / weight.sum()))  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()

    from cosim.config import load_config
    from cosim.demand.build import build_demand
    from cosim.errors import CosimError
    from cosim.traffic.background import routed_background
    from cosim.traffic.speeds import MIN_SPEED_MPS
    from cosim.traffic.sumo import SumoKernel
    from cosim.traffic.traversals import TraversalRecorder, queue_aware_link_times

    try:
        cfg = load_config(None, args.set)
        demand = build_demand(cfg)
    except CosimError as exc:
        print(f"bench_link_times: {exc}", file=sys.stderr)
        return 2
    graph = demand.graph
    routes, _ = routed_background(demand.trips, graph, demand.net_path)
    begin = cfg.sim.begin_s
    end = begin + cfg.sim.duration_s
    epoch = cfg.dispatch.epoch_s
    window = max(60.0, 2 * epoch)
    kernel = SumoKernel(demand.net_path, graph.link_ids, route_files=[routes],
                        begin_s=begin - cfg.traffic.warmup_s, end_s=end + 900,
                        scale=cfg.traffic.background_scale, seed=cfg.sim.seed,
                        extra_options=["--time-to-teleport", "-1"])  # fmt: skip
    rec = TraversalRecorder({lid: i for i, lid in enumerate(graph.link_ids)}, {})
    kernel.recorder = rec
    free_s = graph.link_time_s(meso=True)
    started = time.perf_counter()
    readings = []
    parts = []
    recent = Traversals.empty()
    with kernel:
        t = begin - cfg.traffic.warmup_s
        while t < end + 900:  # on past the window: the last entrants must leave to count
            t += epoch
            kernel.step_to(t)
            chunk = rec.take()
            parts.append(chunk)
            if not begin <= t <= end:
                continue
            recent = Traversals.concat([recent.where(recent.t_out_s > t - window), chunk])
            speeds, _ = kernel.link_states()
            reading = graph.link_time_s(np.clip(speeds, MIN_SPEED_MPS, graph.speed_limit_mps),
                                        meso=True)  # fmt: skip
            ours = queue_aware_link_times(t, reading, recent, rec.on_links(), window_s=window)
            readings.append((t, reading, ours))
    wall = time.perf_counter() - started
    done = Traversals.concat(parts)
    done = done.where(done.vehicle == BACKGROUND)
    n = graph.n_links
    rows: dict[str, list[np.ndarray]] = {
        k: [] for k in ("peer", "ours", "truth", "weight", "queued")
    }
    for t, reading, ours in readings:
        entering = (done.t_in_s >= t) & (done.t_in_s < t + epoch)
        total = np.bincount(done.link[entering], weights=done.duration_s[entering], minlength=n)
        count = np.bincount(done.link[entering], minlength=n)
        has = count > 0
        truth = total[has] / count[has]
        rows["peer"].append(reading[has])
        rows["ours"].append(ours[has])
        rows["truth"].append(truth)
        rows["weight"].append(count[has].astype(float))
        rows["queued"].append(truth > 3 * free_s[has])
    cat = {k: np.concatenate(v) for k, v in rows.items()}
    q = cat["queued"]
    line: dict[str, object] = {"bench": "link_times", "readings": len(readings),
                               "link_epochs": int(cat["truth"].size),
                               "queued_link_epochs": int(q.sum())}  # fmt: skip
    for name in ("peer", "ours"):
        mae, bias = _errors(cat[name], cat["truth"], cat["weight"])
        mae_q, bias_q = _errors(cat[name][q], cat["truth"][q], cat["weight"][q])
        line |= {f"{name}_mae_s": round(mae, 2), f"{name}_bias_s": round(bias, 2),
                 f"{name}_queued_mae_s": round(mae_q, 1),
                 f"{name}_queued_bias_s": round(bias_q, 1)}  # fmt: skip
    line["queued_mae_ratio_ours_to_peer"] = round(
        float(line["ours_queued_mae_s"]) / float(line["peer_queued_mae_s"]), 3)  # type: ignore[arg-type]
    line["peer"] = "SUMO edge mean speed"
    line["wall_time_s"] = round(wall, 1)
    print(json.dumps(line))
    return 0


if __name__ == "__main__":
    sys.exit(main())
