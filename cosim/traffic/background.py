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
import math
import os
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cosim import __version__
from cosim._io import atomic_path, cache_dir, file_digest
from cosim.config import check_route_files
from cosim.demand.synthetic import Trips
from cosim.errors import ConfigError, NetworkError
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
        error = _duarouter(net_path, trips_file, path, desc="routing background traffic (once)",
                           progress=progress)  # fmt: skip
    if error is not None:
        raise NetworkError(f"{net_path}: duarouter failed: {error}")
    return path, False


def _duarouter(net_path: Path, routes: Path, out: Path, *, desc: str, progress: bool) -> str | None:
    """Route `routes` on `net_path` into `out` (written atomically); duarouter's first
    error if it failed."""
    from tqdm import tqdm

    with tempfile.TemporaryDirectory(prefix="cosim-route-") as tmp:
        routed = Path(tmp) / "routes.rou.xml.gz"
        cmd = [
            str(sumo_binary("duarouter")), "-n", str(net_path), "--route-files", str(routes),
            "-o", str(routed), *ROUTER_OPTIONS, "--routing-threads", str(os.cpu_count() or 1),
        ]  # fmt: skip
        with tqdm(total=1, desc=desc, disable=not progress) as bar:
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
            bar.update()
        if proc.returncode != 0:
            return first_error(proc.stderr)
        with atomic_path(out) as tmp_path:
            shutil.copyfile(routed, tmp_path)
    return None


def count_vehicles(route_file: Path) -> int:
    """Number of ``<vehicle`` elements in a route file (gzipped or not)."""
    opener = gzip.open if Path(route_file).suffix == ".gz" else open
    with opener(route_file, "rt", encoding="utf-8") as stream:
        return sum(line.lstrip().startswith("<vehicle ") for line in stream)


@dataclass(frozen=True)
class RouteFileScan:
    """What a user's route file holds, as far as the co-simulation cares."""

    vehicles: int  # <vehicle> elements
    unrouted: int  # <trip>, and <flow> without a route: duarouter must route them
    flows: int
    persons: int  # <person> and <personFlow>: refused (they could book the fleet)
    depart_min_s: float
    depart_max_s: float  # latest departure (a flow's end)


def scan_route_file(path: Path) -> RouteFileScan:
    """Count the demand elements of a SUMO route file (plain or gzipped)."""
    counts = {"vehicle": 0, "unrouted": 0, "flow": 0, "person": 0}
    lo, hi = math.inf, -math.inf
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rb") as stream:
            depth_routed: list[bool] = []
            for event, elem in ET.iterparse(stream, events=("start", "end")):
                tag = elem.tag
                if event == "start":
                    if tag in ("vehicle", "trip", "flow"):
                        depth_routed.append("route" in elem.attrib)
                    elif tag == "route" and depth_routed:
                        depth_routed[-1] = True
                    continue
                if tag in ("vehicle", "trip", "flow"):
                    routed = depth_routed.pop()
                    if tag == "vehicle":
                        counts["vehicle"] += 1
                    else:
                        counts["flow"] += tag == "flow"
                        counts["unrouted"] += tag == "trip" or not routed
                    for key in ("depart", "begin", "end"):
                        value = _seconds(elem.attrib.get(key))
                        if value is not None:
                            lo, hi = min(lo, value), max(hi, value)
                elif tag in ("person", "personFlow", "container", "containerFlow"):
                    counts["person"] += 1
                if tag != "route":
                    elem.clear()
    except ET.ParseError as exc:
        raise ConfigError(f"{path}: not a SUMO route file ({exc})") from exc
    except (OSError, EOFError) as exc:
        raise ConfigError(f"{path}: cannot read ({exc})") from exc
    return RouteFileScan(counts["vehicle"], counts["unrouted"], counts["flow"],
                         counts["person"], lo, hi)  # fmt: skip


def _seconds(text: str | None) -> float | None:
    """A SUMO time attribute in seconds ("3600", "3600.5" or "1:00:00"), else None."""
    if not text:
        return None
    try:
        parts = [float(p) for p in text.split(":")]
    except ValueError:
        return None  # "triggered", "now", ...
    value = 0.0
    for part in parts:
        value = value * 60 + part
    return value if math.isfinite(value) else None


def user_background(
    route_files: Sequence[str | Path], net_path: Path, *, window_s: tuple[float, float],
    progress: bool = False,
) -> list[Path]:  # fmt: skip
    """A user's own SUMO demand as the background: the files to load, those holding
    trips routed once by duarouter and cached. A file that is missing, holds persons,
    or has no departure in `window_s` (what the run simulates) is an error."""
    scans = []
    for name in route_files:
        path = Path(name)
        where = f"traffic.route_files: {path}"
        check_route_files([path])
        scan = scan_route_file(path)
        if scan.persons:
            raise ConfigError(
                f"{where}: holds {scan.persons} persons or containers; the background "
                "takes vehicles only (persons could book the fleet)"
            )
        if scan.vehicles + scan.unrouted + scan.flows == 0:
            raise ConfigError(f"{where}: holds no vehicle, trip or flow")
        scans.append((path, scan))
    # Before routing, which can take long: departures given as times must reach the window.
    lo = min(scan.depart_min_s for _, scan in scans)
    hi = max(scan.depart_max_s for _, scan in scans)
    if math.isfinite(lo) and not (lo < window_s[1] and hi >= window_s[0]):
        raise ConfigError(
            f"traffic.route_files: departures span [{lo:g}, {hi:g}] s and miss the simulated "
            f"window [{window_s[0]:g}, {window_s[1]:g}) s (set sim.begin_s and "
            "demand.begin_s to the scenario's hours)"
        )
    return [_routed_file(path, net_path, progress=progress) if scan.unrouted else path
            for path, scan in scans]  # fmt: skip


def _routed_file(path: Path, net_path: Path, *, progress: bool) -> Path:
    """`path` with its trips and flows routed by duarouter, from the cache if it is there."""
    key = hashlib.sha256()
    for part in (file_digest(net_path), file_digest(path), " ".join(ROUTER_OPTIONS),
                 __version__, sumo_version()):  # fmt: skip
        key.update(part.encode())
    cached = cache_dir() / "routes" / f"user-{key.hexdigest()[:20]}.rou.xml.gz"
    if cached.exists():
        return cached
    error = _duarouter(net_path, path, cached, desc=f"routing {path.name} (once)",
                       progress=progress)  # fmt: skip
    if error is not None:
        raise ConfigError(f"traffic.route_files: {path}: duarouter failed: {error}")
    return cached
