"""The paper's results beside ours, over seeds: writes OUT/paper.md and OUT/paper/*.png.

Huang and Peng report, on their Ann Arbor network: MDS MAPE 5% at 18 dims, K = 30
regions, in-cluster travel time more than 10% below the geometric baseline, a
per-cluster standard deviation of 11.82 s against 16.88 s; and, for 900 vehicles
of capacity 4 over 30 minutes (Fig. 7), all customers served, 87% within the
limits, more customers per vehicle, less distance per served customer and a
larger idle fleet with DPGMM than with the reactive policy, at 12% more mean wait.

This tool runs, at every seed of --seeds:

- the partition of the default network (`partition.seed`);
- a sweep (`cosim.sweep`, resumable, in --sweep-dir): `reactive` and `dpgmm`,
  each on `static` (the paper's assumption) and the default travel times; and
  `dpgmm` on `dynamic` travel times at each `dispatch.w_r` of --w-r, at the
  default fleet and at --small-fleet (where rides are shared), with `reactive`
  as w_r = 0 (where dpgmm plans exactly as reactive does);

then writes each figure as the paper's, ours (mean and 95% t-interval over the
seeds), the difference, and a word on why (`NOTES`, written from the results).

Usage: python tools/reproduce_paper.py [--seeds 0 1 2 3 4] [--w-r 0 1 5 20 100]
       [--fleet 900] [--small-fleet 300] [--workers N] [--sweep-dir DIR]
       [--out results/reference] [--skip-partition] [--reuse SWEEP_DIR]
       [--set KEY=VALUE ...]
       (--set: any key but fleet.size, which --fleet and --small-fleet set)
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cosim._io import ensure_output_dir, write_text_atomic
from cosim.config import earlier_values, load_config
from cosim.report import Estimate, estimate, number
from cosim.sweep import SWEEP_CSV, load_sweep, read_sweep_csv, run_dir_of, run_sweep

ROOT = Path(__file__).resolve().parents[1]
PAPER = {
    "mape": 0.05, "k": 30, "tt_below_kmeans": 0.10, "std_dpgmm_s": 11.82, "std_kmeans_s": 16.88,
    "served": 1.0, "ontime_static": 0.87, "wait_change": 0.12,
}  # fmt: skip
# A word on why ours differs, per row; written after looking at the results
# (results/reference/paper.md, 2026-12-17; the partition's on 2026-12-18).
_WEAK = ("at the default w_r = 1 dpgmm plans nearly as reactive does (the difference is "
         "within its interval); the w_r table shows the paper's direction from w_r = 20 "
         "to 100 at 900 taxis")  # fmt: skip
NOTES: dict[str, str] = {
    "mape": "the paper's objective (p = 2, 18 dims) on our network: it matches",
    "k": "fewer regions than the paper's: K of the coarsened posterior (each trip end "
         "weighs n_eff / n), concentration and prior scale drawn with the labels "
         "(docs/partition.md)",
    "tt": "regions built around medoid centres by travel time; given the same construction "
          "k-means' groups score lower still (docs/partition.md), so the margin is the "
          "construction's, not the mixture's",
    "std": "seconds on another network; as in the paper, the DPGMM's regions are more "
           "even than k-means'",
    **{f"{key}{mode}": _WEAK for mode in ("static", "predictive")
       for key in ("customers_per_vehicle_mean", "distance_per_served_km", "idle_share_mean",
                   "wait")},
    **{f"service_rate{mode}": "the rest were rejected: no taxi could reach them within "
       "dispatch.reject_after_s" for mode in ("static", "predictive")},
    "ontime_ratestatic": "static plans on the link speeds at the end of the warm-up, held "
                         "fixed, while SUMO's link times change through the evening peak "
                         "(dynamic times: 92-94% on time)",
    "ontime_ratepredictive": "the default forecast of link times (issue 11) removes most "
                             "of the static plans' lateness",
}  # fmt: skip


PARTITION_KEYS = ("mape", "k", "tt_dp", "tt_km", "std_dp", "std_km")
# The sweep's runs were made with the partition as it was before docs/partition.md's
# settings became the defaults; these keep them (and their run ids) the sweep's. The
# partition rows of the table are today's. A --set of the same key wins.
EARLIER_PARTITION = {f"partition.{key}": value if isinstance(value, str) else json.dumps(value)
                     for key, value in earlier_values("partition").items()}  # fmt: skip
# And SUMO routed their taxis on its adapted link weights (traffic.sumo_weights).
EARLIER_SUMO = {"traffic.sumo_weights": earlier_values("traffic")["sumo_weights"]}


def _partition_rows(seeds: Sequence[int], sets: list[str], cache: Path
                    ) -> dict[str, list[float]]:  # fmt: skip
    """The partition's figures at each `partition.seed`; each seed's are kept in `cache`
    (a JSON file) and not made again for the same --set."""
    from cosim.partition.pipeline import run_partition

    kept: dict[str, Any] = json.loads(cache.read_text()) if cache.is_file() else {}
    # Rows made under other partition settings (other --set, or other defaults) are stale.
    settings = load_config(None, sets).hashed_dict()["partition"]
    settings.pop("seed", None)
    if kept.get("sets") != sets or kept.get("partition") != settings:
        kept = {"sets": sets, "partition": settings, "seeds": {}}
    for seed in seeds:
        if str(seed) in kept["seeds"]:
            continue
        config = load_config(None, [*sets, f"partition.seed={seed}"])
        # Only the DPGMM's own K is compared: the table needs no other.
        s = run_partition(config, progress=True, comparison_k=()).summary
        k = s["dpgmm"]["n_clusters"]
        rows = {(r["method"], r["space"]): r for r in s["comparison"] if r["k"] == k}
        dp, km = rows[("dpgmm", "mds")], rows.get(("kmeans", "cartesian"), {})
        kept["seeds"][str(seed)] = {
            "mape": s["mds"]["mape"], "k": k,
            "tt_dp": number(dp.get("mean_tt_to_center_s")),
            "tt_km": number(km.get("mean_tt_to_center_s")),
            "std_dp": number(dp.get("std_cluster_tt_s")),
            "std_km": number(km.get("std_cluster_tt_s")),
        }  # fmt: skip
        write_text_atomic(cache, json.dumps(kept, indent=1))
    return {k: [kept["seeds"][str(seed)][k] for seed in seeds] for k in PARTITION_KEYS}


def _sweep_file(path: Path, seeds: Sequence[int], w_r: Sequence[float], fleets: Sequence[int],
                sets: list[str]) -> Path:  # fmt: skip
    pairs = dict(s.split("=", 1) for s in sets)
    earlier = {**EARLIER_PARTITION, **EARLIER_SUMO}
    pairs = {**{k: v for k, v in earlier.items() if k not in pairs}, **pairs}
    fixed = "\n".join(f'"{k}" = {_literal(v)}' for k, v in pairs.items())
    positive = [float(w) for w in w_r if w != 0]
    text = f"""seeds = {list(seeds)}
[set]
{fixed}

[[group]]
name = "fig7"
set = {{ "fleet.size" = {fleets[0]} }}
product = {{ "dispatch.policy" = ["reactive", "dpgmm"], "dispatch.travel_times" = ["static", "predictive"] }}
"""  # noqa: E501
    # The w_r sweep plans on live link times: a predictive run would need a training run
    # per w_r and fleet, and the regularizer's effect is not the forecast's.
    if positive:
        text += f"""
[[group]]
name = "w_r"
set = {{ "dispatch.policy" = "dpgmm", "dispatch.travel_times" = "dynamic" }}
product = {{ "dispatch.w_r" = {positive}, "fleet.size" = {list(fleets)} }}
"""
    # dpgmm at w_r = 0 plans exactly as reactive does (tests/test_dispatch.py), so the
    # w_r = 0 point is the reactive run, which the congestion study has at the default fleet.
    if len(positive) < len(w_r):
        text += f"""
[[group]]
name = "w_r0"
set = {{ "dispatch.policy" = "reactive", "dispatch.travel_times" = "dynamic" }}
product = {{ "fleet.size" = {list(fleets)} }}
"""
    write_text_atomic(path, text)
    return path


def _literal(text: str) -> str:
    try:
        json.loads(text)
        return text
    except ValueError:
        return json.dumps(text)


def _runs(rows: list[dict[str, Any]], **match: Any) -> list[dict[str, Any]]:
    return [r for r in rows if r["status"] == "complete"
            and all(str(r.get(k)) == str(v) for k, v in match.items())]  # fmt: skip


def _est(rows: list[dict[str, Any]], key: str) -> Estimate:
    return estimate([number(r.get(key)) for r in rows])


WAIT_BIN_S = 5.0  # the Fig. 7(c) histogram's bins; on-time waits are within max_wait_s


def _ontime_wait_counts(sweep_dir: Path, rows: list[dict[str, Any]]) -> tuple[list[int], int]:
    """The histogram (WAIT_BIN_S bins from 0) of the waits of customers served within
    both limits, summed over `rows`, and how many runs it holds. A run's counts are
    kept in `ontime_waits.json` beside the sweep, for when its folder is gone."""
    cache = sweep_dir / "ontime_waits.json"
    kept = json.loads(cache.read_text()) if cache.is_file() else {}
    # Counts made with other bins are of no use here: they are made again, or dropped.
    stored: dict[str, list[int]] = kept.get("runs", {}) if kept.get("bin_s") == WAIT_BIN_S else {}
    total: list[int] = []
    held = 0
    for r in rows:
        run = run_dir_of(sweep_dir, r)
        if (run / "requests.csv").is_file():
            config = load_config(run / "config.toml")
            fresh = [0] * math.ceil(config.dispatch.max_wait_s / WAIT_BIN_S)
            with open(run / "requests.csv", newline="") as stream:
                for q in csv.DictReader(stream):
                    wait = float(q["wait_s"]) if q["status"] == "served" else math.inf
                    if (wait <= config.dispatch.max_wait_s
                            and float(q["delay_s"]) <= config.dispatch.max_delay_s):  # fmt: skip
                        fresh[min(int(wait // WAIT_BIN_S), len(fresh) - 1)] += 1
            stored[r["run_id"]] = fresh
        counts = stored.get(r["run_id"])
        if counts is None:
            continue
        held += 1
        total += [0] * (len(counts) - len(total))
        for i, c in enumerate(counts):
            total[i] += c
    write_text_atomic(cache, json.dumps({"bin_s": WAIT_BIN_S, "runs": stored},
                                        sort_keys=True) + "\n")  # fmt: skip
    return total, held


def _w_r_runs(rows: list[dict[str, Any]], fleet: int, w_r: float) -> list[dict[str, Any]]:
    """The w_r sweep's runs at `fleet` and `w_r` (the reactive runs at 0)."""
    if w_r == 0:
        return _runs(rows, group="w_r0", **{"fleet.size": fleet})
    return _runs(rows, group="w_r", **{"fleet.size": fleet, "dispatch.w_r": float(w_r)})


def _paired_diff(base: list[dict[str, Any]], runs: list[dict[str, Any]], key: str
                 ) -> Estimate:  # fmt: skip
    """The difference of `key` from `base` to `runs`, paired by seed."""
    at = {r["sim.seed"]: number(r.get(key)) for r in base}
    return estimate([number(r.get(key)) - at[r["sim.seed"]] for r in runs
                     if r["sim.seed"] in at])  # fmt: skip


def _paired_change(base: list[dict[str, Any]], runs: list[dict[str, Any]], key: str
                   ) -> Estimate:  # fmt: skip
    """The relative change of `key` from `base` to `runs`, paired by seed."""
    at = {r["sim.seed"]: number(r.get(key)) for r in base}
    return estimate([number(r.get(key)) / at[r["sim.seed"]] - 1 for r in runs
                     if math.isfinite(at.get(r["sim.seed"], math.nan))
                     and at[r["sim.seed"]] != 0])  # fmt: skip


def _signed(text: str) -> str:
    return text if text.startswith(("-", "+")) else f"+{text}"


def _pct(e: Estimate, *, digits: int = 1) -> str:
    if e.n == 0:
        return "-"
    if e.n < 2:
        return f"{100 * e.mean:.{digits}f}%"
    return f"{100 * e.mean:.{digits}f}% ± {100 * e.half_width:.{digits}f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--w-r", type=float, nargs="+", default=[0.0, 1.0, 5.0, 20.0, 100.0])
    parser.add_argument("--fleet", type=int, default=900, help="the paper's fleet")
    parser.add_argument("--small-fleet", type=int, default=300)
    parser.add_argument("--workers", type=int)
    parser.add_argument("--sweep-dir", type=Path,
                        default=ROOT / "results" / "reference" / "paper_sweep")  # fmt: skip
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "reference")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--skip-partition", action="store_true")
    parser.add_argument("--skip-sweep", action="store_true",
                        help="run no run: write the table from the sweep as it stands")
    parser.add_argument("--reuse", action="append", type=Path, metavar="SWEEP_DIR",
                        help="take runs complete in another sweep from there (default: the "
                        "congestion study's, where it is)")  # fmt: skip
    args = parser.parse_args()
    out = ensure_output_dir(args.out)
    figures = ensure_output_dir(out / "paper")
    sweep_dir = ensure_output_dir(args.sweep_dir)
    part = None if args.skip_partition else _partition_rows(
        args.seeds, args.set, sweep_dir / "partition_rows.json")
    path = _sweep_file(ensure_output_dir(sweep_dir) / "paper_sweep.toml", args.seeds,
                       args.w_r, (args.fleet, args.small_fleet), args.set)  # fmt: skip
    reuse = args.reuse
    if reuse is None:  # its runs at the default level are the Fig. 7 runs
        congestion = ROOT / "results" / "reference" / "congestion"
        reuse = [congestion] if (congestion / "sweep.csv").is_file() else []
    sweep = load_sweep(path)
    if args.skip_sweep:
        wanted = {run.run_id for run in sweep.runs}
        csv_path = sweep_dir / SWEEP_CSV
        rows = [r for r in read_sweep_csv(csv_path) if r["run_id"] in wanted] \
            if csv_path.is_file() else []  # fmt: skip
    else:
        rows = run_sweep(sweep, sweep_dir, workers=args.workers, reuse=reuse)
    try:
        where = sweep_dir.resolve().relative_to(ROOT)
    except ValueError:
        where = sweep_dir
    lines = ["# The paper, side by side", "",
             f"Seeds {args.seeds}; ours: mean ± half-width of the 95% t-interval over the "
             "seeds complete (n); a difference between policies is paired by seed. Made by "
             f"`python tools/reproduce_paper.py` (sweep in `{where}`). The partition rows "
             "use today's defaults; the sweep's `dpgmm` runs were made with the partition "
             "before docs/partition.md's settings became the defaults, which the sweep pins.",
             "",
             "| figure | paper | ours | difference | n | why |",
             "|---|---|---|---|---|---|"]  # fmt: skip

    def row(key: str, name: str, paper: str, ours: str, diff: str, n: int) -> None:
        lines.append(f"| {name} | {paper} | {ours} | {diff} | {n} | {NOTES.get(key, '')} |")

    if part is not None:
        mape, k = estimate(part["mape"]), estimate(part["k"])
        below = estimate([1 - d / m for d, m in zip(part["tt_dp"], part["tt_km"], strict=True)])
        std_dp, std_km = estimate(part["std_dp"]), estimate(part["std_km"])
        n = mape.n
        row("mape", "MDS MAPE at 18 dims", "5%", _pct(mape, digits=2),
            f"{100 * (mape.mean - 0.05):+.2f} pt", n)  # fmt: skip
        row("k", "K (regions)", "30", str(k), f"{k.mean - 30:+.1f}", n)
        row("tt", "in-cluster travel time, DPGMM below k-means at the same K", "> 10%",
            _pct(below), f"{100 * (below.mean - 0.10):+.1f} pt", n)  # fmt: skip
        row("std", "per-cluster std, DPGMM / k-means (s)", "11.82 / 16.88",
            f"{std_dp} / {std_km}", f"{std_dp.mean - 11.82:+.1f} / {std_km.mean - 16.88:+.1f}",
            n)  # fmt: skip
    for mode in ("static", "predictive"):
        re, dp = _runs(rows, group="fig7", policy="reactive", travel_times=mode), \
            _runs(rows, group="fig7", policy="dpgmm", travel_times=mode)  # fmt: skip
        # Both policies over the seeds where both ran, so that their columns compare.
        both = {r["sim.seed"] for r in re} & {r["sim.seed"] for r in dp}
        re, dp = [r for r in re if r["sim.seed"] in both], [r for r in dp if r["sim.seed"] in both]
        if not both:
            continue
        tag = f" ({mode})"
        for key, name, paper in (
            ("customers_per_vehicle_mean", "customers per vehicle", "DPGMM higher"),
            ("distance_per_served_km", "km per served customer", "DPGMM lower"),
            ("idle_share_mean", "idle share of the fleet", "DPGMM larger"),
            ("service_rate", "served share", "100%"),
            ("ontime_rate", "on-time share", "87% (static)"),
        ):  # fmt: skip
            share = key in ("service_rate", "ontime_rate")
            a, b = _est(re, key), _est(dp, key)
            diff = _paired_diff(re, dp, key)
            ours = f"{_pct(a)} / {_pct(b)}" if share else f"{a} / {b}"
            shown = _signed(_pct(diff).replace("%", " pt", 1) if share else str(diff))
            row(key + mode, f"{name}: reactive / dpgmm{tag}", paper, ours,
                f"dpgmm {shown}", diff.n)  # fmt: skip
        change = _paired_change(re, dp, "wait_mean_s")
        row("wait" + mode, f"mean wait, dpgmm over reactive{tag}", "+12%",
            _signed(_pct(change)),
            f"{100 * (change.mean - 0.12):+.1f} pt against the paper", change.n)  # fmt: skip
        (re_counts, re_n), (dp_counts, dp_n) = (_ontime_wait_counts(sweep_dir, runs)
                                                for runs in (re, dp))  # fmt: skip
        if re_n < len(re) or dp_n < len(dp):
            # A figure from fewer runs than the table's would not be the table's.
            print(f"reproduce_paper: fig7c_{mode}.png left as it was: the waits of "
                  f"{len(re) - re_n + len(dp) - dp_n} of its {len(re) + len(dp)} runs are "
                  "not here (no run folder, and not in ontime_waits.json)", file=sys.stderr)
        else:
            _wait_figure(figures / f"fig7c_{mode}.png", re_counts, dp_counts, mode,
                         runs=re_n + dp_n)  # fmt: skip
    lines += ["", "## dispatch.w_r (dpgmm, dynamic travel times; w_r = 0 is reactive)", "",
              "| fleet | w_r | customers per vehicle | km per served customer | mean wait (s) "
              "| mean wait vs w_r = 0 | on time | idle share | n |",
              "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for fleet in (args.fleet, args.small_fleet):
        base = _w_r_runs(rows, fleet, 0.0)
        for w in args.w_r:
            runs = _w_r_runs(rows, fleet, w)
            cells = [str(_est(runs, k)) for k in ("customers_per_vehicle_mean",
                     "distance_per_served_km", "wait_mean_s")]  # fmt: skip
            cells.append(_signed(_pct(_paired_change(base, runs, "wait_mean_s")))
                         if w != 0 else "(the baseline)")  # fmt: skip
            cells.append(_pct(_est(runs, "ontime_rate")))
            cells.append(str(_est(runs, "idle_share_mean")))
            cells.append(str(len(runs)))
            lines.append(f"| {fleet} | {w:g} | " + " | ".join(cells) + " |")
    _w_r_figure(figures / "w_r.png", rows, args.w_r, (args.fleet, args.small_fleet))
    write_text_atomic(out / "paper.md", "\n".join(lines) + "\n")
    print(json.dumps({"tool": "reproduce_paper", "runs": len(rows),
                      "complete": sum(r["status"] == "complete" for r in rows),
                      "wrote": str(out / "paper.md")}))  # fmt: skip
    return 0


def _wait_figure(path: Path, reactive: list[int], dpgmm: list[int], mode: str, *,
                 runs: int) -> None:  # fmt: skip
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    width = WAIT_BIN_S / 2.5
    for offset, counts, label in ((-width / 2, reactive, "reactive"), (width / 2, dpgmm, "dpgmm")):
        density = np.asarray(counts, float) / max(sum(counts), 1) / WAIT_BIN_S
        centres = (np.arange(len(counts)) + 0.5) * WAIT_BIN_S
        ax.bar(centres + offset, density, width=width, label=label)
    ax.set_xlabel("wait of customers served on time (s)")
    ax.set_ylabel("density")
    ax.set_title(f"paper Fig. 7(c), {mode} travel times ({runs} runs)")
    ax.legend()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def _w_r_figure(path: Path, rows: list[dict[str, Any]], w_r: Sequence[float],
                fleets: Sequence[int]) -> None:  # fmt: skip
    import matplotlib.pyplot as plt

    keys = [("customers_per_vehicle_mean", "customers per vehicle"),
            ("distance_per_served_km", "km per served customer"),
            ("wait_mean_s", "mean wait (s)"), ("idle_share_mean", "idle share")]  # fmt: skip
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6))
    for ax, (key, title) in zip(axes, keys, strict=True):
        for fleet in fleets:
            ests = [_est(_w_r_runs(rows, fleet, w), key) for w in w_r]
            mean = np.array([e.mean for e in ests])
            half = np.array([e.half_width if e.n > 1 else 0.0 for e in ests])
            (line,) = ax.plot(range(len(w_r)), mean, marker="o", label=f"{fleet} taxis")
            ax.fill_between(range(len(w_r)), mean - half, mean + half, alpha=0.15,
                            color=line.get_color())  # fmt: skip
        ax.set_xticks(range(len(w_r)), [f"{w:g}" for w in w_r])
        ax.set_xlabel("dispatch.w_r")
        ax.set_title(title)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
