"""Compare finished runs by travel-time mode over seeds: a Markdown table and one JSON line.

Reads each RUN_DIR's summary.json, groups the runs by policy and `travel_times`
(and whether the taxis drove SUMO's routes, `dispatch.follow_plan = false`), and
reports per group the mean and 95% t-interval over seeds of
on-time share, served share, solo ride ratio p90 and route match, each seed's
on-time, and the paired difference in on-time between every pair of groups
over the seeds both have.

Usage: python tools/modes_table.py RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np
from scipy import stats

KEYS = ("ontime_rate", "service_rate", "ride_ratio_solo_p90", "route_match_share")


def interval(values: list[float]) -> tuple[float, float]:
    """Mean and half-width of the 95% t-interval (nan half-width for one value)."""
    a = np.asarray(values, float)
    if a.size < 2:
        return float(a.mean()), float("nan")
    return float(a.mean()), float(stats.t.ppf(0.975, a.size - 1) * a.std(ddof=1) / np.sqrt(a.size))


def _follows_plan(run: Path) -> bool | None:
    """The run's dispatch.follow_plan, from its config.toml (None if it has none)."""
    import tomllib

    try:
        with open(run / "config.toml", "rb") as stream:
            value = tomllib.load(stream).get("dispatch", {}).get("follow_plan")
    except (OSError, tomllib.TOMLDecodeError):
        return None
    return value if isinstance(value, bool) else None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args()
    groups: dict[str, dict[int, dict]] = {}
    for run in args.runs:
        try:
            s = json.loads((run / "summary.json").read_text())
        except OSError as exc:
            print(f"modes_table: {run / 'summary.json'}: {exc.strerror}", file=sys.stderr)
            return 2
        except ValueError as exc:
            print(f"modes_table: {run / 'summary.json'}: not JSON ({exc})", file=sys.stderr)
            return 2
        if s.get("status") != "complete" or s.get("ontime_rate") is None:
            continue  # a partial run, or one with nothing decided, says nothing here
        name = f"{s['policy']}/{s['travel_times']}"
        if _follows_plan(run) is False:
            name += " (SUMO's routes)"
        groups.setdefault(name, {})[int(s["seed"])] = s
    out: dict[str, object] = {"groups": {}}
    print("| mode | seeds | on-time | served | solo ride ratio p90 | route match "
          "| on-time by seed |")
    print("|---|---|---|---|---|---|---|")
    for name, runs in sorted(groups.items()):
        seeds = sorted(runs)
        cells = []
        record: dict[str, object] = {"seeds": seeds}
        for key in KEYS:
            vals = [float(runs[k][key]) for k in seeds if runs[k].get(key) is not None]
            mean, half = interval(vals) if vals else (float("nan"), float("nan"))
            record[key] = [round(mean, 4), round(half, 4)]
            pct = key in ("ontime_rate", "service_rate", "route_match_share")
            cells.append(f"{100 * mean:.1f}% ± {100 * half:.1f}" if pct
                         else f"{mean:.2f} ± {half:.2f}")  # fmt: skip
        by_seed = ", ".join(f"{k}: {100 * runs[k]['ontime_rate']:.1f}" for k in seeds)
        print(f"| {name} | {len(seeds)} | " + " | ".join(cells) + f" | {by_seed} |")
        out["groups"][name] = record  # type: ignore[index]
    print()
    diffs = {}
    for a, b in itertools.combinations(sorted(groups), 2):
        common = sorted(set(groups[a]) & set(groups[b]))
        if len(common) < 2:
            continue
        d = [groups[a][k]["ontime_rate"] - groups[b][k]["ontime_rate"] for k in common]
        mean, half = interval(d)
        diffs[f"{a} - {b}"] = [round(mean, 4), round(half, 4), len(common)]
        print(f"- on-time, {a} minus {b}: {100 * mean:+.1f} points ± {100 * half:.1f} "
              f"(95% t-interval, {len(common)} paired seeds)")  # fmt: skip
    out["paired_ontime_differences"] = diffs
    print()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
