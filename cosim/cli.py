"""The ``cosim`` command."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import NoReturn

from cosim import __version__
from cosim.errors import CosimError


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
