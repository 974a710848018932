"""A sweep of short runs on the local Dask cluster against the same runs one at a
time; one JSON line (DESIGN.md section 5: at least 1.6 times faster on 2 cores).

The runs: the default scenario cut short (5 minutes of requests after a
5-minute warm-up, a 5-minute drain, dynamic travel times), at `--runs` seeds.
Both passes start from empty output folders, so neither skips a run; the
background routes and the regions are cached before either is timed.

Usage: python tools/bench_sweep.py [--runs 8] [--workers N]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from cosim.sweep import load_sweep, run_sweep

SHORT = {
    "sim.duration_s": 300, "sim.drain_s": 300, "traffic.warmup_s": 300,
    "dispatch.travel_times": "dynamic",
}  # fmt: skip


def _sweep_file(folder: Path, seeds: list[int]) -> Path:
    lines = ["[set]", *(f'"{k}" = {json.dumps(v)}' for k, v in SHORT.items()),
             "[seeds]", f'"sim.seed" = {seeds}']  # fmt: skip
    path = folder / "bench.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        folder = Path(tmp)
        # A run of the same scenario first, so the caches (routes, regions) are warm.
        warm = load_sweep(_sweep_file(folder, [1000]))
        run_sweep(warm, folder / "warm", workers=1, progress=False)
        sweep = load_sweep(_sweep_file(folder, list(range(args.runs))))
        t0 = time.perf_counter()
        serial = run_sweep(sweep, folder / "serial", workers=1, progress=False)
        serial_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        parallel = run_sweep(sweep, folder / "parallel", workers=args.workers, progress=False)
        parallel_s = time.perf_counter() - t0
    complete = [sum(r["status"] == "complete" for r in rows) for rows in (serial, parallel)]
    print(json.dumps({
        "bench": "sweep", "runs": args.runs, "workers": args.workers, "cores": os.cpu_count(),
        "complete_serial": complete[0], "complete_parallel": complete[1],
        "serial_s": round(serial_s, 1), "parallel_s": round(parallel_s, 1),
        "speedup": round(serial_s / parallel_s, 2), "target_speedup": 1.6,
    }))  # fmt: skip
    return 0 if complete == [args.runs, args.runs] else 1


if __name__ == "__main__":
    sys.exit(main())
