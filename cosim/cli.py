"""The ``cosim`` command."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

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
    return 0


def _config(args: argparse.Namespace, *extra: str) -> Config:
    from cosim.config import load_config

    return load_config(args.config, [*args.set, *extra])


def _demand(args: argparse.Namespace) -> int:
    from cosim.config import dumps
    from cosim.demand.build import build_demand, write_demand

    config = _config(args, *(["demand.strict=true"] if args.strict else []))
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
    print(f"wrote {args.out}/requests.csv, background.rou.xml.gz, demand.png, demand.json")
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
    result = run_partition(config, network=network, progress=True)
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
    print(f"wrote {out}/partition.json, regions.csv, figures/")
    return 0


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
    from cosim.supervisor import run_supervised

    config = _config(args)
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
    import json

    from cosim._io import atomic_path, ensure_output_dir
    from cosim.plots import plot_comparison

    summaries, labels = [], []
    for run in args.runs:
        path = Path(run) / "summary.json"
        try:
            summary = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise CosimError(f"{path}: not a finished run ({' '.join(str(exc).split())})") from exc
        if not isinstance(summary, dict) or not {"status", "policy"} <= summary.keys():
            raise CosimError(f"{path}: not a run summary (no 'status' and 'policy' keys)")
        summaries.append(summary)
        labels.append(f"{summaries[-1].get('policy')}/{summaries[-1].get('travel_times')}")
    print(_table(summaries, labels))
    out = ensure_output_dir(Path(args.out) if args.out else Path(args.runs[0]))
    fig, _ = plot_comparison(summaries, labels)
    with atomic_path(out / "comparison.png") as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
    print(f"wrote {out}/comparison.png")
    return 0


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
        description="Import .osm, .osm.xml, .osm.gz, .osm.xml.gz, .net.xml or .net.xml.gz; "
        "keep the largest strongly connected passenger component; write "
        "DIR/network.net.xml.gz, DIR/network.json and DIR/network.png.",
    )
    p.add_argument("input", help="network file")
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
    p.add_argument("runs", nargs="+", metavar="RUN_DIR")
    p.add_argument("--out", metavar="DIR", help="where comparison.png goes")
    p.set_defaults(func=_report)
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
