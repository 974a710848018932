"""The default co-simulation against SUMO's greedyShared dispatcher; one JSON line per run.

Runs, each as `cosim run` in a fresh process: the default scenario (DESIGN.md
section 3: dpgmm policy, the default travel-time mode, 30 simulated minutes and
the drain; a predictive run's training run is cached and, if absent, runs first
and counts in `process_wall_s` only), then ours
and SUMO's greedyShared on the same scenario over a shorter horizon
(`--peer-duration-s`, default 600 s), since SUMO's dispatchers are slow at
this scale (DESIGN.md 4b). The peer line carries the wall-time ratio against
ours over the same horizon.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

KEYS = ["wall_time_s", "sim_time_s", "dispatch_time_p50_s", "dispatch_time_p95_s",
        "service_rate", "ontime_rate", "wait_mean_s", "distance_per_served_km",
        "requests_total", "requests_served", "requests_unfinished"]  # fmt: skip


def run(label: str, out: Path, sets: list[str]) -> dict[str, Any]:
    args = [sys.executable, "-m", "cosim.cli", "run", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    started = time.perf_counter()
    done = subprocess.run(args, capture_output=True, text=True, check=False)
    process_s = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"{label}: cosim run failed ({done.returncode}): {done.stderr[-500:]}")
    summary = json.loads((out / "summary.json").read_text())
    line = {"run": label, "policy": summary["policy"], "travel_times": summary["travel_times"]}
    line |= {k: summary.get(k) for k in KEYS}
    line["real_time_factor"] = round(summary["sim_time_s"] / summary["wall_time_s"], 2)
    # The whole command, interpreter start-up and the supervised child included.
    line["process_wall_s"] = round(process_s, 2)
    line["process_real_time_factor"] = round(summary["sim_time_s"] / process_s, 2)
    return line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peer-duration-s", type=float, default=600.0)
    parser.add_argument("--skip-default", action="store_true", help="only the short runs")
    parser.add_argument("--skip-peer", action="store_true",
                        help="only the default run (no SUMO dispatcher, which is slow)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-cosim-") as tmp:
        base = Path(tmp)
        if not args.skip_default:
            line = run("default", base / "default", []) | {"target_wall_s": 300}
            print(json.dumps(line), flush=True)
        if args.skip_peer:
            return
        short = [f"sim.duration_s={args.peer_duration_s}"]
        ours = run("ours_short", base / "ours", short)
        print(json.dumps(ours), flush=True)
        peer = run("sumo_greedyShared_short", base / "peer",
                   [*short, "dispatch.policy=sumo:greedyShared"])  # fmt: skip
        peer["wall_ratio_vs_ours"] = round(peer["wall_time_s"] / ours["wall_time_s"], 2)
        print(json.dumps(peer), flush=True)


if __name__ == "__main__":
    main()
