"""The ``cosim`` command."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from cosim import __version__
from cosim._io import write_text_atomic
from cosim.errors import CosimError

if TYPE_CHECKING:
    from cosim.config import Config


class _Parser(argparse.ArgumentParser):
    """argparse with the project's one-line usage errors (exit status 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _import_net(args: argparse.Namespace) -> int:
    from cosim.network import import_network

    summary = import_network(args.input, args.out)
    print(
        f"{summary['n_links']} links, {summary['n_movements']} movements, "
        f"{summary['n_junctions']} junctions, {summary['length_km']} km "
        f"(largest strongly connected component: {summary['largest_scc_fraction']:.1%} of links) "
        f"in {summary['import_seconds']} s"
    )
    print(f"wrote {args.out}/network.net.xml.gz, network.json, network.png")
    if summary.get("route_files"):
        # The scenario's own traffic becomes the background with one setting.
        files = ",".join(summary["route_files"])
        print(f"its traffic as the background: --set traffic.route_files={files}")
    return 0


def _config(args: argparse.Namespace, *extra: str) -> Config:
    from cosim.config import load_config

    return load_config(args.config, [*args.set, *extra])


def _demand(args: argparse.Namespace) -> int:
    from cosim.config import check_route_files, dumps
    from cosim.demand.build import build_demand, write_demand

    config = _config(args, *(["demand.strict=true"] if args.strict else []))
    check_route_files(config.traffic.route_files)
    demand = build_demand(config)
    summary = write_demand(demand, args.out, progress=True)
    write_text_atomic(Path(args.out) / "config.toml", dumps(config))
    print(
        f"{summary['trips']} trips: {summary['requests']} requests "
        f"({summary['requests_per_epoch_mean']:.1f} per {config.dispatch.epoch_s:g} s epoch), "
        f"{summary['background_vehicles']} background vehicles at scale "
        f"{config.traffic.background_scale:g}"
    )
    if demand.report is not None and demand.report.skipped:
        first_line, first_reason = demand.report.problems[0]
        print(
            f"skipped {demand.report.skipped} of {demand.report.rows} request rows "
            f"(first: line {first_line}: {first_reason}); all are listed in demand.json"
        )
    background = "" if config.traffic.route_files else " background.rou.xml.gz,"
    print(f"wrote {args.out}/requests.csv,{background} demand.png, demand.json")
    return 0


def _partition(args: argparse.Namespace) -> int:
    from cosim.config import dumps
    from cosim.partition.pipeline import run_partition, write_partition

    config = _config(args)
    network = None
    if args.network:
        network = Path(args.network)
        if network.is_dir():
            network = network / "network.net.xml.gz"
        if not network.exists():
            raise CosimError(f"{args.network}: no such network (import one with cosim import-net)")
    out = Path(args.out) if args.out else Path("results") / "partition" / config.run_id()
    result = run_partition(config, network=network, progress=True, chains=args.chains)
    write_partition(result, out)
    write_text_atomic(out / "config.toml", dumps(config))
    s = result.summary
    print(
        f"{s['n_links']} links; MDS {s['mds']['dims']} dims: MAPE {100 * s['mds']['mape']:.2f}% "
        f"(paper: 5% at 18); DPGMM: K = {s['dpgmm']['n_clusters']} regions (paper: 30)"
    )
    k = s["dpgmm"]["n_clusters"]
    header = f"{'method':<8} {'space':<10} {'k':>3} {'mean tt to centre (s)':>22}"
    print(f"{header} {'std over clusters (s)':>22}")
    for row in s["comparison"]:
        if row["k"] != k:
            continue
        mean = "-" if row["mean_tt_to_center_s"] is None else f"{row['mean_tt_to_center_s']:.1f}"
        std = "-" if row["std_cluster_tt_s"] is None else f"{row['std_cluster_tt_s']:.1f}"
        name = f"{row['method']:<8} {row['space']:<10} {row['k']:>3}"
        print(f"{name} {mean:>22} {std:>22}  {row['status']}")
    for line in _paper_table(s):
        print(line)
    print(f"wrote {out}/partition.json, regions.csv, figures/")
    return 0


def _paper_table(summary: dict[str, Any]) -> list[str]:
    """The partition beside the paper's figures (Section II), as markdown rows."""
    dp = summary["dpgmm"]
    k = dp["n_clusters"]
    at_k = {(r["method"], r["space"]): r for r in summary["comparison"] if r["k"] == k}
    ours, kmeans, em = (at_k.get(key, {}) for key in (("dpgmm", "mds"), ("kmeans", "cartesian"),
                                                       ("gmm", "mds")))  # fmt: skip
    built = {(r["method"], r["space"]): r for r in summary.get("comparison_same_construction", [])}

    def versus(key: str, other: dict[str, Any]) -> str:
        a, b = ours.get(key), other.get(key)
        if a is None or b is None:
            return "-"
        if b == 0:  # one region has no spread to compare with
            return f"{a:.1f} s vs {b:.1f} s"
        change = 100.0 * (a - b) / b
        return f"{a:.1f} s vs {b:.1f} s ({abs(change):.1f}% {'lower' if change < 0 else 'higher'})"

    chains = dp.get("chains", [])
    posterior = dp.get("posterior_k", {})
    spread = (f"; components over the chain's second half: {min(map(int, posterior))}-"
              f"{max(map(int, posterior))}" if posterior else "")  # fmt: skip
    left_out = dp.get("background_components", 0)
    broad = f"; {left_out} broader than all trip ends, left out" if left_out else ""
    mds = summary["mds"]
    rows = [
        ("", "paper", "ours"),
        ("---", "---", "---"),
        (f"MDS MAPE at {mds['dims']} dims, p = {mds['p']:g}", "5%", f"{100 * mds['mape']:.2f}%"),
        ("K (regions)", "30", f"{k} ({dp['components']} components{spread}{broad})"),
        ("mean travel time to centre vs k-means at the same K", "more than 10% lower",
         versus("mean_tt_to_center_s", kmeans)),
        ("the same vs EM-GMM in the MDS space", "-", versus("mean_tt_to_center_s", em)),
        ("per-cluster std vs k-means", "11.82 s vs 16.88 s", versus("std_cluster_tt_s", kmeans)),
    ]  # fmt: skip
    if len(chains) > 1:
        import statistics

        comps = [c["components"] for c in chains]
        large = ", ".join(str(c["large_components"]) for c in chains)
        rows.append((f"components at the last sweep over {len(chains)} chains "
                     f"(of at least {dp['min_region_points']} trip ends)", "-",
                     f"{', '.join(map(str, comps))} ({large}); mean {statistics.mean(comps):.1f}, "
                     f"sd {statistics.stdev(comps):.1f}"))  # fmt: skip
    if built:
        how = f"centre {dp.get('centre', 'mean')}, link rule {dp['link_rule']}"
        rows += [
            (f"mean travel time vs k-means given the same construction ({how})", "-",
             versus("mean_tt_to_center_s", built.get(("kmeans", "cartesian"), {}))),
            ("the same vs EM-GMM in MDS given the same construction", "-",
             versus("mean_tt_to_center_s", built.get(("gmm", "mds"), {}))),
        ]  # fmt: skip
    ari = dp.get("ari_regions_vs_locations")
    rows += [
        ("ARI of the regions against the demand's locations", "-",
         "- (fewer than two named locations)" if ari is None else f"{ari:.2f}"),
    ]  # fmt: skip
    return ["| " + " | ".join(cells) + " |" for cells in rows]


SUMMARY_ROWS = [
    ("requests_total", "requests"),
    ("requests_served", "served"),
    ("requests_rejected", "rejected"),
    ("requests_unfinished", "unfinished"),
    ("service_rate", "service rate"),
    ("ontime_rate", "on-time rate"),
    ("wait_mean_s", "mean wait (s)"),
    ("wait_p95_s", "p95 wait (s)"),
    ("delay_mean_s", "mean delay (s)"),
    ("customers_per_vehicle_mean", "customers per vehicle"),
    ("distance_per_served_km", "km per served customer"),
    ("vkt_km", "fleet km"),
    ("empty_km", "empty km"),
    ("vehicles_used", "vehicles used"),
    ("dispatch_time_p50_s", "dispatch p50 (s)"),
    ("dispatch_time_p95_s", "dispatch p95 (s)"),
    ("wall_time_s", "wall time (s)"),
]


def _table(summaries: list[dict], labels: list[str]) -> str:
    """The summaries side by side, one row per key."""

    def cell(v: object) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
        return str(v)

    width = max(12, *(len(label) for label in labels))
    lines = [f"{'':<24}" + "".join(f"{label:>{width + 2}}" for label in labels)]
    for key, name in SUMMARY_ROWS:
        lines.append(f"{name:<24}" + "".join(f"{cell(s.get(key)):>{width + 2}}" for s in summaries))
    return "\n".join(lines)


def _run(args: argparse.Namespace) -> int:
    from cosim.config import check_route_files
    from cosim.supervisor import run_supervised

    config = _config(args)
    check_route_files(config.traffic.route_files)  # before any work, as other bad input
    out = Path(args.out) if args.out else Path("results") / "runs" / config.run_id()
    outcome = run_supervised(config, out)
    label = f"{config.dispatch.policy}/{config.dispatch.travel_times}"
    print(_table([outcome.summary], [label]))
    if outcome.exit_status:
        print(f"cosim run: {outcome.message}", file=sys.stderr)
        return outcome.exit_status
    print(f"wrote {out}/summary.json, requests.csv, epochs.csv, events.jsonl, config.toml, "
          "figures/")  # fmt: skip
    return 0


def _report(args: argparse.Namespace) -> int:
    from cosim.sweep import SWEEP_CSV

    if len(args.runs) == 1 and (Path(args.runs[0]) / SWEEP_CSV).exists():
        return _report_sweep(Path(args.runs[0]), args.out)
    return _report_runs(args.runs, args.out)


def _report_runs(runs: list[str], out_dir: str | None) -> int:
    """Runs side by side; runs of one setting at several seeds as a mean and interval."""
    import contextlib
    import json
    import tomllib

    from cosim._io import atomic_path, ensure_output_dir
    from cosim.plots import COMPARISON_KEYS, plot_comparison
    from cosim.report import estimate, flat_config, group_runs, number

    summaries, configs = [], []
    for run in runs:
        path = Path(run) / "summary.json"
        try:
            summary = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise CosimError(f"{path}: not a finished run ({' '.join(str(exc).split())})") from exc
        if not isinstance(summary, dict) or not {"status", "policy"} <= summary.keys():
            raise CosimError(f"{path}: not a run summary (no 'status' and 'policy' keys)")
        summaries.append(summary)
        config = {"dispatch.policy": summary.get("policy"),
                  "dispatch.travel_times": summary.get("travel_times")}  # fmt: skip
        # What differs between runs names them; a run without its config.toml has less.
        with contextlib.suppress(OSError, ValueError):
            config.update(flat_config(tomllib.loads((Path(run) / "config.toml").read_text())))
        configs.append(config)
    groups, labels = group_runs(configs)
    keys = {key for key, _ in SUMMARY_ROWS} | {key for key, _ in COMPARISON_KEYS}
    estimates = [{key: estimate([number(summaries[i].get(key)) for i in members])
                  for key in keys} for members in groups]  # fmt: skip
    width = max(12, *(len(label) for label in labels))
    lines = [f"{'':<24}" + "".join(f"{label:>{width + 2}}" for label in labels)]
    for key, name in SUMMARY_ROWS:
        lines.append(f"{name:<24}" + "".join(f"{e[key]!s:>{width + 2}}" for e in estimates))
    print("\n".join(lines))
    if any(len(g) > 1 for g in groups):
        print("(a group of n runs: mean ± half-width of the 95% interval over its seeds)")
    out = ensure_output_dir(Path(out_dir) if out_dir else Path(runs[0]))
    fig, _ = plot_comparison(estimates, labels)
    with atomic_path(out / "comparison.png") as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
    print(f"wrote {out}/comparison.png")
    return 0


def _report_sweep(sweep_dir: Path, out_dir: str | None) -> int:
    """Every summary metric against the sweep's varied key (figures/), the main ones in
    sweep.png, and the on-time table."""
    from cosim._io import write_csv_atomic, write_text_atomic
    from cosim.report import SWEEP_PANELS, paired_contrasts, sweep_table, write_sweep_figures
    from cosim.sweep import SWEEP_CSV, read_sweep_csv, varied_keys

    try:
        rows = read_sweep_csv(sweep_dir / SWEEP_CSV)
    except (OSError, ValueError) as exc:
        raise CosimError(f"{sweep_dir / SWEEP_CSV}: cannot read ({exc})") from exc
    out = Path(out_dir) if out_dir else sweep_dir
    x_key, lines = write_sweep_figures(rows, varied_keys(sweep_dir), out)
    done = sum(r.get("status") == "complete" for r in rows)
    print(f"{len(rows)} runs: {done} complete, {len(rows) - done} not (see "
          f"{sweep_dir / SWEEP_CSV}); on-time rate, mean ± 95% interval over seeds:")  # fmt: skip
    for line in lines:
        points = ", ".join(f"{x}: {e}" for x, e in zip(line.x, line.y, strict=True))
        print(f"  {line.label}  [{x_key}]  {points}")
    contrasts = paired_contrasts(rows, varied_keys(sweep_dir), "ontime_rate")
    if contrasts:
        print("on-time rate, alternative minus baseline, paired by seed (mean ± 95% interval):")
    for c in contrasts:
        print(f"  {c.alternative} - {c.baseline}  {c.setting}: {c.difference} "
              f"(n={c.difference.n})")  # fmt: skip
    write_csv_atomic(out / "contrasts.csv",
                     ["key", "baseline", "alternative", "setting", "metric", "mean",
                      "half_width", "n"],
                     [[c.key, c.baseline, c.alternative, c.setting, "ontime_rate",
                       _figure(c.difference.mean), _figure(c.difference.half_width),
                       c.difference.n] for c in contrasts])  # fmt: skip
    tables = [f"# {title}, mean ± 95% interval over seeds (n = seeds complete)\n\n"
              + sweep_table(rows, varied_keys(sweep_dir), key, percent=key in PERCENT)
              for key, title in SWEEP_PANELS]  # fmt: skip
    write_text_atomic(out / "table.md", "\n".join(tables))
    print(f"wrote {out}/sweep.png, figures/, contrasts.csv, table.md")
    return 0


PERCENT = {"ontime_rate", "service_rate"}  # shares, shown in per cent in table.md


def _figure(value: float) -> float | str:
    """A table cell: blank where there is no number (one seed has no interval)."""
    return "" if value != value else round(value, 5)


def _sweep(args: argparse.Namespace) -> int:
    from cosim.report import write_sweep_figures
    from cosim.sweep import SWEEP_CSV, load_sweep, run_sweep, varied_keys

    sweep = load_sweep(args.config)
    out = Path(args.out) if args.out else Path("results") / "sweeps" / Path(args.config).stem
    print(f"{len(sweep.runs)} runs ({', '.join(sweep.varied) or 'nothing'} varied) into {out}",
          file=sys.stderr)  # fmt: skip
    rows = run_sweep(sweep, out, scheduler=args.scheduler, workers=args.workers,
                     reuse=args.reuse, groups=args.group)  # fmt: skip
    mine = {run.run_id for run in sweep.runs if run.in_groups(args.group)}
    failed = [r for r in rows if r["status"] != "complete" and r["run_id"] in mine]
    for r in failed[:5]:
        print(f"  {r['run_id']}: {r['status']}: {r.get('error') or '-'}", file=sys.stderr)
    write_sweep_figures([{k: str(v) for k, v in r.items()} for r in rows], varied_keys(out), out)
    complete = sum(r["status"] == "complete" for r in rows)
    of_groups = (f" ({', '.join(args.group)}: {len(mine) - len(failed)} of {len(mine)})"
                 if args.group else "")  # fmt: skip
    print(f"{complete} of {len(rows)} runs complete{of_groups}; wrote {out}/{SWEEP_CSV}, "
          "sweep.png, figures/")  # fmt: skip
    return 0 if not failed else 1


def _add_config_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("-c", "--config", metavar="FILE.toml", help="configuration file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a configuration key, e.g. demand.seed=3; repeatable")  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cosim", description=__doc__)
    parser.add_argument("--version", action="version", version=f"cosim {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser(
        "import-net",
        help="import an OSM or SUMO network into a routable passenger network",
        description="Import .osm, .osm.xml, .osm.gz, .osm.xml.gz, .net.xml or .net.xml.gz, "
        "or the net of a .sumocfg; "
        "keep the largest strongly connected passenger component; write "
        "DIR/network.net.xml.gz, DIR/network.json and DIR/network.png.",
    )
    p.add_argument("input", help="network file, or a SUMO configuration (its net-file)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(func=_import_net)

    p = sub.add_parser(
        "demand",
        help="the scenario's requests and background traffic",
        description="Generate (or read, with --set demand.source=FILE) the requests and route "
        "the background traffic; write DIR/requests.csv, background.rou.xml.gz, demand.png, "
        "demand.json and config.toml.",
    )
    _add_config_options(p)
    p.add_argument("--strict", action="store_true", help="an invalid request row is fatal")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(func=_demand)

    p = sub.add_parser(
        "partition",
        help="partition the network: MDS, DPGMM, regions and the comparison",
        description="Shortest paths on the capacity-normalized graph, MDS, DPGMM on the demand's "
        "trip ends, regions for every link, and the comparison with k-means and EM-GMM. "
        "Writes DIR/partition.json, regions.csv, config.toml and figures/.",
    )
    _add_config_options(p)
    p.add_argument(
        "--network", metavar="PATH", help="network folder or .net.xml(.gz) (default: network.path)"
    )
    p.add_argument(
        "--out", metavar="DIR", help="output folder (default results/partition/<run id>)"
    )
    p.add_argument(
        "--chains", type=int, default=2, metavar="N",
        help="DPGMM chains from different seeds, to see whether they agree on K (default 2; "
        "the extra ones run beside the first, in other processes; the regions are the first's)",
    )  # fmt: skip
    p.set_defaults(func=_partition)

    p = sub.add_parser(
        "run",
        help="one co-simulation (the default scenario without options)",
        description="SUMO meso with the fleet and the background traffic, dispatched every "
        "epoch. Writes DIR/summary.json, requests.csv, epochs.csv, events.jsonl, config.toml "
        "and figures/.",
    )
    _add_config_options(p)
    p.add_argument("--out", metavar="DIR", help="output folder (default results/runs/<run id>)")
    p.set_defaults(func=_run)

    p = sub.add_parser(
        "report",
        help="a comparison table and figure for finished runs",
        description="Read RUN_DIR/summary.json of each run; print a table side by side and "
        "write comparison.png (into --out, default the first run's folder).",
    )
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders, or one sweep folder")
    p.add_argument("--out", metavar="DIR", help="where comparison.png goes")
    p.set_defaults(func=_report)

    p = sub.add_parser(
        "sweep",
        help="many runs on dask.distributed: a product of keys over seeds, resumable",
        description="Expand SWEEP.toml (a base configuration, keys to vary as a product and "
        "as zipped lists, and seeds) into runs; run those not complete yet on a local Dask "
        "cluster (or --scheduler); write DIR/sweep.csv, sweep.png and figures/. "
        "cosim report DIR draws it again.",
    )
    p.add_argument("-c", "--config", required=True, metavar="SWEEP.toml", help="sweep file")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a Dask scheduler (default: a LocalCluster on localhost)")  # fmt: skip
    p.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes (default: one per core)")  # fmt: skip
    p.add_argument("--out", metavar="DIR", help="output folder (default results/sweeps/<name>)")
    p.add_argument("--reuse", action="append", default=[], metavar="SWEEP_DIR",
                   help="take runs another sweep's folder holds complete; repeatable")  # fmt: skip
    p.add_argument("--group", action="append", default=[], metavar="NAME",
                   help="run only this group's runs (the others' rows stand); "
                   "repeatable")  # fmt: skip
    p.set_defaults(func=_sweep)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: bad input exits 2 with one line on stderr; internal errors exit 1."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except CosimError as exc:
        print(f"cosim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"cosim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
