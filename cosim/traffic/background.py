"""Background traffic: the non-MoD trips as SUMO vehicles with precomputed routes.

Routing at departure dominates large meso runs, so the trips are routed once
by SUMO's duarouter (fastest free-flow routes) and the route file is cached
under a hash of everything that determines it: the network file, the trips
and the router's options. `traffic.background_scale` is applied by SUMO at
load time (``--scale``), so one cached route file serves every scale.
"""

from __future__ import annotations

import gzip
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from cosim import __version__
from cosim._io import atomic_path, file_digest
from cosim.demand.synthetic import Trips
from cosim.errors import NetworkError
from cosim.graph import LinkGraph
from cosim.network.netconvert import first_error, sumo_binary, sumo_version

ROUTER_OPTIONS = [
    "--ignore-errors",  # an unroutable trip is dropped, not fatal
    "--no-step-log",
    "--no-warnings",
    "--departlane", "best",
    "--departspeed", "max",
    "--departpos", "random_free",
    "--routing-algorithm", "CH",  # contraction hierarchies: 4x faster than dijkstra here
]  # fmt: skip


def cache_dir() -> Path:
    """Where routed background traffic is kept (COSIM_CACHE_DIR, else ~/.cache/cosim)."""
    return Path(os.environ.get("COSIM_CACHE_DIR", Path.home() / ".cache" / "cosim"))


def trips_xml(trips: Trips, graph: LinkGraph, *, prefix: str = "bg") -> str:
    """SUMO ``<trip>`` elements for `trips`, in departure order."""
    lines = ["<routes>"]
    for k, (t, o, d) in enumerate(zip(trips.t_s, trips.origin, trips.destination, strict=True)):
        ends = f'from="{graph.link_ids[o]}" to="{graph.link_ids[d]}"'
        lines.append(f'  <trip id="{prefix}{k}" depart="{t:.2f}" {ends}/>')
    lines.append("</routes>\n")
    return "\n".join(lines)


def routed_background(
    trips: Trips, graph: LinkGraph, net_path: Path, *, progress: bool = False
) -> tuple[Path, bool]:
    """The cached route file for the background `trips` (MoD trips excluded).

    Returns (path, True if it came from the cache). With `progress`, routing
    (the first time only) shows as a bar on stderr.
    """
    background = trips.subset(~trips.is_mod)
    text = trips_xml(background, graph)
    key = hashlib.sha256()
    # The thread count is left out: it changes the machine's speed, not the routes.
    for part in (
        file_digest(net_path),
        text,
        " ".join(ROUTER_OPTIONS),
        __version__,
        sumo_version(),
    ):
        key.update(part.encode())
    path = cache_dir() / "routes" / f"{key.hexdigest()[:20]}.rou.xml.gz"
    if path.exists():
        return path, True
    with tempfile.TemporaryDirectory(prefix="cosim-route-") as tmp:
        trips_file = Path(tmp) / "trips.xml"
        trips_file.write_text(text, encoding="utf-8")
        out = Path(tmp) / "routes.rou.xml.gz"
        cmd = [
            str(sumo_binary("duarouter")), "-n", str(net_path), "--route-files", str(trips_file),
            "-o", str(out), *ROUTER_OPTIONS, "--routing-threads", str(os.cpu_count() or 1),
        ]  # fmt: skip
        from tqdm import tqdm

        with tqdm(total=1, desc="routing background traffic (once)", disable=not progress) as bar:
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
            bar.update()
        if proc.returncode != 0:
            raise NetworkError(f"{net_path}: duarouter failed: {first_error(proc.stderr)}")
        with atomic_path(path) as tmp_path:
            shutil.copyfile(out, tmp_path)
    return path, False


def count_vehicles(route_file: Path) -> int:
    """Number of ``<vehicle`` elements in a (gzipped) route file."""
    with gzip.open(route_file, "rt", encoding="utf-8") as stream:
        return sum(line.lstrip().startswith("<vehicle ") for line in stream)
