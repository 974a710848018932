"""Score finished runs again from their events and SUMO's outputs, with today's metrics.

A run keeps everything its scores are computed from (events.jsonl, sumo/, and
traversals.csv.gz), so a change to a metric needs no new simulation: this
rewrites each run's summary.json, requests.csv and epochs.csv (and, with
--figures, its figures), keeping its status, wall time and recorded faults.
Written for the change of fleet distances from SUMO's meso odometer (about
twice the distance driven) to the links driven; prints one JSON line per run.

Usage: python tools/rescore.py RUN_DIR [RUN_DIR ...] [--figures]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cosim.config import load_config
from cosim.errors import CosimError
from cosim.results import write_results


def rescore(run_dir: Path, *, figures: bool = False) -> dict[str, object]:
    """Rewrite the scores of the run in `run_dir`; the old and new distance figures."""
    try:
        old = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise CosimError(f"{run_dir}: not a finished run (no readable summary.json)") from exc
    config = load_config(run_dir / "config.toml")
    _, new = write_results(
        run_dir, status=old["status"], max_wait_s=config.dispatch.max_wait_s,
        max_delay_s=config.dispatch.max_delay_s, wall_time_s=old["wall_time_s"],
        figures=figures, extra_faults={k: v for k, v in old.get("faults", {}).items()
                                       if k not in _replayed_faults(run_dir)},
    )  # fmt: skip
    return {"run": str(run_dir), "status": new["status"],
            "vkt_km": [old.get("vkt_km"), new.get("vkt_km")],
            "distance_per_served_km": [old.get("distance_per_served_km"),
                                       new.get("distance_per_served_km")]}  # fmt: skip


def _replayed_faults(run_dir: Path) -> set[str]:
    """The fault kinds the events record (write_results counts those again)."""
    from cosim.results import replay

    return set(replay(run_dir).faults)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--figures", action="store_true", help="draw the figures again too")
    args = parser.parse_args()
    try:
        for run_dir in args.runs:
            print(json.dumps(rescore(run_dir, figures=args.figures)), flush=True)
    except CosimError as exc:
        print(f"rescore: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
