"""Import a road network (OSM or SUMO) into a routable passenger network.

Every path ends the same way: the largest strongly connected passenger
component is kept (netconvert drops the rest), and ``network.net.xml.gz``,
``network.json`` and ``network.png`` are written atomically into the output
folder.
"""

from __future__ import annotations

import gzip
import os
import tempfile
import time
from pathlib import Path
from typing import Any
from xml.parsers import expat

import numpy as np
from scipy.sparse.csgraph import connected_components

from cosim._io import atomic_path, ensure_output_dir, write_json_atomic
from cosim.errors import NetworkError
from cosim.graph import LinkGraph, load_link_graph
from cosim.network.netconvert import OSM_OPTIONS, osm_type_files, run_netconvert

OSM_SUFFIXES = (".osm", ".osm.xml", ".osm.gz", ".osm.xml.gz")
SUMO_SUFFIXES = (".net.xml", ".net.xml.gz")
SUMOCFG_SUFFIX = ".sumocfg"
NET_NAME = "network.net.xml.gz"

# Removing the minor components can strand a few links whose only way out
# ran through them, so the component step repeats until nothing changes.
_MAX_PRUNE_ROUNDS = 5
# Real road networks keep almost all their links in the component (OSM exports of
# Ann Arbor and the test town: 98%). Keeping less than this share means the input is
# broken (one-way tags, missing connections), not that it has a few detached streets.
MIN_COMPONENT_SHARE = 0.5


def input_kind(path: Path) -> str:
    """'osm', 'sumo' or 'sumocfg' from the file name; anything else is a NetworkError."""
    name = path.name.lower()
    if name.endswith(OSM_SUFFIXES):
        return "osm"
    if name.endswith(SUMO_SUFFIXES):
        return "sumo"
    if name.endswith(SUMOCFG_SUFFIX):
        return "sumocfg"
    accepted = ", ".join((*OSM_SUFFIXES, *SUMO_SUFFIXES, SUMOCFG_SUFFIX))
    raise NetworkError(f"{path}: unknown network file type (accepted: {accepted})")


def import_network(
    input_path: str | os.PathLike[str], out_dir: str | os.PathLike[str]
) -> dict[str, Any]:
    """Import an OSM or SUMO network file into `out_dir`; returns network.json's content."""
    started = time.perf_counter()
    source = Path(input_path)
    kind = input_kind(source)
    _check_readable(source)
    scenario: dict[str, Any] = {}
    if kind == "sumocfg":
        net, routes = read_sumocfg(source)
        scenario = {"sumocfg": str(source.resolve()), "route_files": [str(r) for r in routes]}
        source, kind = net, input_kind(net)
        _check_readable(source)
    if kind == "osm":
        _check_osm_root(source)
    ensure_output_dir(out_dir)
    with tempfile.TemporaryDirectory(prefix="cosim-net-") as tmp:
        if kind == "osm":
            raw = Path(tmp) / "raw.net.xml.gz"
            type_files = ",".join(str(p) for p in osm_type_files())
            run_netconvert(
                [
                    "--osm-files",
                    str(source),
                    "--type-files",
                    type_files,
                    *OSM_OPTIONS,
                    "--output-file",
                    str(raw),
                ],
                input_name=str(source),
            )
        else:
            raw = source
        return finish_network(raw, out_dir, source=str(source), work_dir=Path(tmp),
                              started=started, extra=scenario)  # fmt: skip


def read_sumocfg(path: Path) -> tuple[Path, list[Path]]:
    """The net file and route files a SUMO configuration names, relative to its folder."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise NetworkError(f"{path}: not a SUMO configuration ({exc})") from None

    def values(option: str) -> list[Path]:
        found = root.find(f"./input/{option}")
        if found is None:
            found = root.find(f".//{option}")
        text = "" if found is None else found.get("value", "")
        return [(path.parent / v.strip()).resolve() for v in text.split(",") if v.strip()]

    nets = values("net-file")
    if len(nets) != 1:
        raise NetworkError(f"{path}: names no <net-file> (a SUMO configuration's input)")
    return nets[0], values("route-files")


def build_from_plain(
    nodes_path: Path,
    edges_path: Path,
    out_dir: str | os.PathLike[str],
    *,
    extra_options: list[str] | None = None,
    source_label: str | None = None,
) -> dict[str, Any]:
    """Build SUMO plain XML (nodes, edges) with netconvert, then finish it as an import.

    `source_label` is what network.json records as the source (default: the edges file).
    """
    started = time.perf_counter()
    ensure_output_dir(out_dir)
    with tempfile.TemporaryDirectory(prefix="cosim-net-") as tmp:
        raw = Path(tmp) / "raw.net.xml.gz"
        run_netconvert(
            [
                "--node-files",
                str(nodes_path),
                "--edge-files",
                str(edges_path),
                *(extra_options or []),
                "--output-file",
                str(raw),
            ],
            input_name=str(edges_path),
        )
        label = source_label or str(edges_path)
        return finish_network(raw, out_dir, source=label, work_dir=Path(tmp), started=started)


def finish_network(
    raw_net: Path,
    out_dir: str | os.PathLike[str],
    *,
    source: str,
    work_dir: Path,
    started: float,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Keep the largest strongly connected component of `raw_net` and write the outputs
    (network.json holds `extra` too)."""
    graph = load_link_graph(raw_net)
    if graph.n_links == 0:
        raise NetworkError(f"{source}: no drivable passenger roads")
    n_raw_links = graph.n_links
    current = raw_net
    for round_no in range(_MAX_PRUNE_ROUNDS):
        keep = largest_component(graph)
        pruned = work_dir / f"pruned{round_no}.net.xml.gz"
        keep_file = work_dir / f"keep{round_no}.txt"
        keep_file.write_text("\n".join(graph.link_ids[i] for i in keep) + "\n")
        # Edges that carry no passenger lane at all are dropped with the rest.
        run_netconvert(
            [
                "--sumo-net-file",
                str(current),
                "--keep-edges.input-file",
                str(keep_file),
                "--output-file",
                str(pruned),
            ],
            input_name=str(source),
        )
        current = pruned
        graph = load_link_graph(current)
        if largest_component(graph).size == graph.n_links:
            break
    else:
        raise NetworkError(f"{source}: the largest strongly connected component did not settle")
    if graph.n_links < 2 or graph.n_links < MIN_COMPONENT_SHARE * n_raw_links:
        raise NetworkError(
            f"{source}: the largest strongly connected component has only {graph.n_links} of "
            f"{n_raw_links} passenger links ({graph.n_links / n_raw_links:.0%}; at least "
            f"{MIN_COMPONENT_SHARE:.0%} and 2 links are needed): check one-way streets and "
            "connections"
        )

    out = ensure_output_dir(out_dir)
    with atomic_path(out / NET_NAME) as tmp_net:
        _write_reproducible(current, tmp_net)
    graph = load_link_graph(out / NET_NAME)
    summary = network_summary(graph, source=source, raw_links=n_raw_links)
    summary["import_seconds"] = round(time.perf_counter() - started, 2)
    summary.update(extra or {})
    write_json_atomic(out / "network.json", summary)

    from cosim.plots import plot_network  # matplotlib only when a map is drawn

    with atomic_path(out / "network.png") as tmp_png:
        fig, _ = plot_network(graph, title=f"{Path(source).name}: {graph.n_links} links")
        fig.savefig(tmp_png, format="png", dpi=150, bbox_inches="tight")
    return summary


def largest_component(graph: LinkGraph) -> np.ndarray:
    """Indices of the links in the largest strongly connected component."""
    weights = np.ones(graph.n_arcs)
    n_comp, labels = connected_components(graph.csr(weights), directed=True, connection="strong")
    sizes = np.bincount(labels, minlength=n_comp)
    return np.flatnonzero(labels == int(np.argmax(sizes)))


def network_summary(graph: LinkGraph, *, source: str, raw_links: int) -> dict[str, Any]:
    """The keys of network.json (DESIGN.md section 2) for an imported graph."""
    summary: dict[str, Any] = {
        "source": source,
        "n_edges": graph.n_edges,
        "n_junctions": graph.n_junctions,
        "n_links": graph.n_links,
        "n_movements": graph.n_arcs,
        "bbox": [round(v, 2) for v in graph.conv_boundary],
        "lanes_total": int(graph.lanes.sum()),
        "largest_scc_fraction": round(graph.n_links / raw_links, 4),
        "links_before_component_step": raw_links,
        "length_km": round(float(graph.length_m.sum()) / 1000.0, 2),
    }
    if graph.orig_boundary is not None and graph.proj_parameter != "!":
        summary["bbox_lonlat"] = list(graph.orig_boundary)
    return summary


def _write_reproducible(src: Path, dst: Path) -> None:
    """Copy a gzipped net without netconvert's dated header and gzip timestamp.

    The header names the run's date and temporary paths; without it the same
    input always gives the same bytes, which caches keyed on the net rely on.
    """
    with gzip.open(src, "rt", encoding="utf-8") as stream:
        text = stream.read()
    start = text.find("<!-- generated on")
    if start != -1:
        end = text.find("-->", start)
        text = text[:start] + text[end + len("-->") :].lstrip("\n")
    with (
        open(dst, "wb") as raw,
        gzip.GzipFile(filename="", fileobj=raw, mode="wb", mtime=0) as stream,
    ):
        stream.write(text.encode("utf-8"))


class _RootFoundError(Exception):
    """Stops the parse at the first element."""


def _check_osm_root(path: Path) -> None:
    """NetworkError unless the file's first XML element is <osm> (netconvert would only
    say that it loaded no nodes)."""
    parser = expat.ParserCreate()
    root: list[str] = []

    def start(tag: str, attrib: dict[str, str]) -> None:
        root.append(tag)
        raise _RootFoundError

    parser.StartElementHandler = start
    opener = gzip.open if path.name.lower().endswith(".gz") else open
    try:
        with opener(path, "rb") as stream:
            while True:
                chunk = stream.read(1 << 16)
                parser.Parse(chunk, not chunk)
                if not chunk:
                    break
    except _RootFoundError:
        pass
    except (expat.ExpatError, OSError, EOFError) as exc:
        raise NetworkError(f"{path}: not a readable OpenStreetMap file ({_one_line(exc)})") from exc
    if not root:
        raise NetworkError(f"{path}: not an OpenStreetMap file (no XML element)")
    if root[0] != "osm":
        raise NetworkError(
            f"{path}: not an OpenStreetMap file (root element <{root[0]}>, expected <osm>)"
        )


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _check_readable(path: Path) -> None:
    if not path.exists():
        raise NetworkError(f"{path}: no such file")
    if not path.is_file():
        raise NetworkError(f"{path}: not a file")
    if not os.access(path, os.R_OK):
        raise NetworkError(f"{path}: permission denied")
    if path.stat().st_size == 0:
        raise NetworkError(f"{path}: file is empty")
