"""Rebuild the Ann Arbor-style default network into networks/annarbor/.

Usage: python tools/build_annarbor.py [--seed N] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cosim.errors import CosimError
from cosim.graph import load_link_graph
from cosim.network.annarbor import generate, river_detour

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seed", type=int, default=1, help="layout seed (default 1)")
    parser.add_argument("--out", type=Path, default=ROOT / "networks" / "annarbor")
    args = parser.parse_args()
    try:
        summary = generate(args.out, seed=args.seed)
    except CosimError as exc:
        print(f"build_annarbor: error: {exc}", file=sys.stderr)
        return 2
    summary["river_detour"] = river_detour(load_link_graph(args.out / "network.net.xml.gz"))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
