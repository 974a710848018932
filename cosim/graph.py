"""The link graph of a SUMO network.

Nodes are SUMO edges ("links": not internal, passenger allowed), arcs are SUMO
connections between them. One CSR structure carries two weightings:

- the capacity-normalized weight of the paper's eq. 5,
  ``w_ij = (l_i / (v_i n_i) + l_j / (v_j n_j)) / 2``, used by the partition;
- travel time: an arc i -> j costs ``t_j = l_j / v_j``, the time to traverse
  link j. A shortest path from a to b is then the time from the downstream
  end of link a to the downstream end of link b; a vehicle part-way along a
  adds its remaining time on a.

Speeds are the posted limits unless a per-link speed array is supplied.
"""

from __future__ import annotations

import contextlib
import gzip
import hashlib
import os
import pickle
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, cast

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from cosim._io import atomic_path, cache_dir, file_digest
from cosim.errors import NetworkError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class LinkGraph:
    """Links of a SUMO network and the movements between them, as CSR arrays.

    Arc k goes from link ``tails[k]`` to link ``indices[k]``; the arcs leaving
    link i are ``indptr[i]:indptr[i + 1]``.
    """

    source: str
    link_ids: list[str]
    length_m: FloatArray
    speed_limit_mps: FloatArray
    lanes: IntArray
    road_type: list[str]
    shapes: list[FloatArray]
    indptr: IntArray
    indices: IntArray
    n_edges: int
    n_junctions: int
    conv_boundary: tuple[float, float, float, float]
    orig_boundary: tuple[float, float, float, float] | None
    proj_parameter: str
    net_offset: tuple[float, float] = (0.0, 0.0)
    index: dict[str, int] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "index", {lid: i for i, lid in enumerate(self.link_ids)})

    @classmethod
    def from_arcs(
        cls,
        arcs: list[tuple[int, int]] | np.ndarray,
        *,
        length_m: FloatArray,
        speed_limit_mps: FloatArray,
        lanes: IntArray | None = None,
        source: str = "<arrays>",
    ) -> LinkGraph:
        """A graph from plain arrays, for tests and SUMO-free tools (straight 1-D shapes)."""
        length = np.asarray(length_m, dtype=np.float64)
        n = length.size
        pairs = np.unique(np.asarray(arcs, dtype=np.int64).reshape(-1, 2), axis=0)
        if pairs.size and (pairs.min() < 0 or pairs.max() >= n):
            raise NetworkError(f"{source}: arc names a link outside 0..{n - 1}")
        indptr = np.concatenate([[0], np.cumsum(np.bincount(pairs[:, 0], minlength=n))])
        graph = cls(
            source=source,
            link_ids=[str(i) for i in range(n)],
            length_m=length,
            speed_limit_mps=np.asarray(speed_limit_mps, dtype=np.float64),
            lanes=np.ones(n, dtype=np.int64) if lanes is None else np.asarray(lanes, np.int64),
            road_type=[""] * n,
            shapes=[np.array([[0.0, 0.0], [float(v), 0.0]]) for v in length],
            indptr=indptr.astype(np.int64),
            indices=pairs[:, 1].copy(),
            n_edges=n,
            n_junctions=0,
            conv_boundary=(0.0, 0.0, 0.0, 0.0),
            orig_boundary=None,
            proj_parameter="!",
        )
        graph.validate()
        return graph

    def validate(self) -> None:
        """Raise NetworkError unless lengths and speeds are positive and arcs are in range."""
        for name, values in (("length", self.length_m), ("speed", self.speed_limit_mps)):
            bad = np.flatnonzero(~(values > 0) | ~np.isfinite(values))
            if bad.size:
                raise NetworkError(
                    f"{self.source}: link {self.link_ids[bad[0]]} has non-positive {name}"
                )
        if np.any(self.lanes < 1):
            raise NetworkError(f"{self.source}: a link has no passenger lane")

    @property
    def n_links(self) -> int:
        """Number of links (graph nodes)."""
        return len(self.link_ids)

    @property
    def n_arcs(self) -> int:
        """Number of movements (graph arcs)."""
        return int(self.indices.size)

    @property
    def tails(self) -> IntArray:
        """Origin link of every arc, aligned with `indices`."""
        return np.repeat(np.arange(self.n_links, dtype=np.int64), np.diff(self.indptr))

    @property
    def midpoints_m(self) -> FloatArray:
        """(n_links, 2) point half-way along each link's shape, in network metres."""
        return np.array([_point_along(shape, 0.5) for shape in self.shapes])

    def link_time_s(
        self, speeds_mps: FloatArray | None = None, *, meso: bool = False
    ) -> FloatArray:
        """Traversal time of every link at `speeds_mps` (default: speed limits).

        Plain l / v, or with `meso` the time SUMO's mesoscopic model takes
        (`meso_link_time_s`).
        """
        speeds = self._checked_speeds(speeds_mps)
        if meso:
            return meso_link_time_s(self.length_m, speeds)
        return self.length_m / speeds

    def travel_time_weights(
        self, speeds_mps: FloatArray | None = None, *, meso: bool = False
    ) -> FloatArray:
        """Arc weights t_j (the head link's traversal time), aligned with `indices`."""
        return self.link_time_s(speeds_mps, meso=meso)[self.indices]

    def capacity_weights(self, speeds_mps: FloatArray | None = None) -> FloatArray:
        """Arc weights of paper eq. 5, aligned with `indices` (seconds per lane)."""
        per_link = self.link_time_s(speeds_mps) / self.lanes
        return 0.5 * (per_link[self.tails] + per_link[self.indices])

    def csr(self, weights: FloatArray) -> sp.csr_matrix:
        """The graph as a scipy CSR matrix carrying `weights` (one per arc)."""
        if weights.shape != self.indices.shape:
            raise ValueError(f"expected {self.n_arcs} arc weights, got {weights.shape}")
        n = self.n_links
        return sp.csr_matrix((weights, self.indices, self.indptr), shape=(n, n))

    def _checked_speeds(self, speeds_mps: FloatArray | None) -> FloatArray:
        if speeds_mps is None:
            return self.speed_limit_mps
        speeds = np.asarray(speeds_mps, dtype=np.float64)
        if speeds.shape != (self.n_links,):
            raise ValueError(f"expected {self.n_links} link speeds, got shape {speeds.shape}")
        if not np.all(np.isfinite(speeds) & (speeds > 0)):
            raise ValueError("link speeds must be finite and positive")
        return speeds


MESO_SEGMENT_M = 98.0  # SUMO's --meso-edgelength default
MESO_STEP_S = 1.0  # the simulation step: a vehicle leaves a segment at a whole step


def meso_link_time_s(
    length_m: FloatArray, speeds_mps: FloatArray, *, segment_m: float = MESO_SEGMENT_M,
    step_s: float = MESO_STEP_S,
) -> FloatArray:  # fmt: skip
    """Link traversal time in SUMO meso: ceil(l / segment_m) segments, each taking its
    l / v rounded up to a whole step.

    On empty roads, single vehicles took a median 1.12 times sum(l / v) over 60
    random routes on the Ann Arbor-style network, and 1.016 times this model
    (10-90%: 0.99-1.07).
    """
    segments = np.maximum(1.0, np.ceil(length_m / segment_m))
    per_segment = np.ceil(length_m / segments / speeds_mps / step_s - 1e-9) * step_s
    return segments * per_segment


def load_link_graph(path: str | os.PathLike[str]) -> LinkGraph:
    """Read a SUMO ``.net.xml`` (optionally gzipped) into a validated LinkGraph.

    The graph is kept in the cache, keyed by the file's bytes and this module's
    code: parsing the default network took 0.54 s, and a run reads it
    up to three times (the loop, its reference run's profile, the results).
    """
    path = Path(path)
    try:
        cached = _cached_graph_path(path)
    except OSError:
        cached = None  # unreadable: the parse below says why
    if cached is not None:
        with contextlib.suppress(OSError, pickle.UnpicklingError, EOFError, AttributeError,
                                 TypeError, ValueError):  # fmt: skip  # a stale or torn entry
            with open(cached, "rb") as stream:
                graph = pickle.load(stream)
            if isinstance(graph, LinkGraph):
                return replace(graph, source=str(path))
    graph = _load_link_graph(path)
    if cached is not None:
        # A cache that cannot be written is no error.
        with contextlib.suppress(OSError), atomic_path(cached) as tmp, open(tmp, "wb") as stream:
            pickle.dump(graph, stream, protocol=pickle.HIGHEST_PROTOCOL)
    return graph


def _cached_graph_path(path: Path) -> Path:
    code = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:12]
    return cache_dir() / "graphs" / f"{file_digest(path)[:24]}-{code}.pickle"


def _load_link_graph(path: Path) -> LinkGraph:
    try:
        return _build(path, _parse_net(path))
    except FileNotFoundError as exc:
        raise NetworkError(f"{path}: no such file") from exc
    except (ET.ParseError, EOFError, gzip.BadGzipFile, OSError, UnicodeDecodeError) as exc:
        raise NetworkError(f"{path}: not a readable SUMO network ({_one_line(exc)})") from exc
    except KeyError as exc:
        raise NetworkError(f"{path}: an element lacks the attribute {exc}") from exc
    except (ValueError, IndexError) as exc:
        raise NetworkError(f"{path}: malformed attribute value ({_one_line(exc)})") from exc


@dataclass
class _Parsed:
    edges: dict[str, dict[str, object]] = field(default_factory=dict)
    connections: list[tuple[str, str, int, int]] = field(default_factory=list)
    n_edges: int = 0
    n_junctions: int = 0
    location: dict[str, str] = field(default_factory=dict)
    root_tag: str = ""


def _open(path: Path) -> IO[bytes]:
    with open(path, "rb") as probe:
        magic = probe.read(2)
    if magic == b"\x1f\x8b":
        return cast(IO[bytes], gzip.open(path, "rb"))
    return open(path, "rb")


def _parse_net(path: Path) -> _Parsed:
    out = _Parsed()
    with _open(path) as stream:
        context = ET.iterparse(stream, events=("start", "end"))
        for event, elem in context:
            if event == "start":
                if not out.root_tag:
                    out.root_tag = elem.tag
                continue
            tag = elem.tag
            if tag == "edge":
                _read_edge(elem, out)
                elem.clear()
            elif tag == "connection":
                attrib = elem.attrib
                out.connections.append(
                    (attrib["from"], attrib["to"], int(attrib["fromLane"]), int(attrib["toLane"]))
                )
                elem.clear()
            elif tag == "junction":
                if elem.get("type") != "internal":
                    out.n_junctions += 1
                elem.clear()
            elif tag == "location":
                out.location = dict(elem.attrib)
    if out.root_tag != "net":
        hint = "; import OpenStreetMap files with cosim import-net" if out.root_tag == "osm" else ""
        raise ET.ParseError(f"root element is <{out.root_tag}>, expected <net>{hint}")
    return out


def _read_edge(elem: ET.Element, out: _Parsed) -> None:
    if elem.get("function") == "internal":
        return
    out.n_edges += 1
    lanes = sorted(elem.findall("lane"), key=lambda lane: int(lane.get("index", "0")))
    if not lanes:
        return
    allowed = [passenger_allowed(lane.get("allow"), lane.get("disallow")) for lane in lanes]
    passenger_lanes = [lane for lane, ok in zip(lanes, allowed, strict=True) if ok]
    shape_text = elem.get("shape") or lanes[len(lanes) // 2].get("shape") or ""
    out.edges[elem.attrib["id"]] = {
        "allowed_lanes": allowed,
        "n_passenger_lanes": len(passenger_lanes),
        "length_m": float(lanes[0].get("length", "0")),
        "speed_mps": max((float(lane.get("speed", "0")) for lane in passenger_lanes), default=0.0),
        "type": elem.get("type", ""),
        "shape": _parse_shape(shape_text),
    }


def passenger_allowed(allow: str | None, disallow: str | None) -> bool:
    """SUMO lane permission rule for vehicle class ``passenger``."""
    if allow is not None:
        classes = allow.split()
        return "passenger" in classes or "all" in classes
    if disallow is not None:
        classes = disallow.split()
        return "passenger" not in classes and "all" not in classes
    return True


def _parse_shape(text: str) -> FloatArray:
    points = [tuple(map(float, pair.split(",")[:2])) for pair in text.split()]
    return np.array(points, dtype=np.float64).reshape(-1, 2)


def _point_along(shape: FloatArray, fraction: float) -> FloatArray:
    if len(shape) == 1:
        return shape[0]
    seg = np.hypot(*np.diff(shape, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    target = fraction * cum[-1]
    return np.array([np.interp(target, cum, shape[:, 0]), np.interp(target, cum, shape[:, 1])])


def _build(path: Path, parsed: _Parsed) -> LinkGraph:
    links = [eid for eid, e in parsed.edges.items() if e["n_passenger_lanes"]]
    index = {lid: i for i, lid in enumerate(links)}
    arcs: set[tuple[int, int]] = set()
    for from_id, to_id, from_lane, to_lane in parsed.connections:
        if from_id.startswith(":"):
            continue  # internal lanes' own connections: the movement is listed too
        for edge_id in (from_id, to_id):
            if edge_id not in parsed.edges:
                raise NetworkError(
                    f"{path}: connection {from_id} -> {to_id} names unknown edge {edge_id}"
                )
        if from_id not in index or to_id not in index:
            continue
        if _lane_ok(parsed, from_id, from_lane) and _lane_ok(parsed, to_id, to_lane):
            arcs.add((index[from_id], index[to_id]))
    order = sorted(arcs)
    tails = np.array([a for a, _ in order], dtype=np.int64)
    heads = np.array([b for _, b in order], dtype=np.int64)
    indptr = np.zeros(len(links) + 1, dtype=np.int64)
    np.add.at(indptr, tails + 1, 1)
    indptr = np.cumsum(indptr)

    edges = [parsed.edges[lid] for lid in links]
    loc = parsed.location
    graph = LinkGraph(
        source=str(path),
        link_ids=links,
        length_m=np.array([e["length_m"] for e in edges], dtype=np.float64),
        speed_limit_mps=np.array([e["speed_mps"] for e in edges], dtype=np.float64),
        lanes=np.array([e["n_passenger_lanes"] for e in edges], dtype=np.int64),
        road_type=[str(e["type"]) for e in edges],
        shapes=[e["shape"] for e in edges],  # type: ignore[misc]
        indptr=indptr,
        indices=heads,
        n_edges=parsed.n_edges,
        n_junctions=parsed.n_junctions,
        conv_boundary=_boundary(loc.get("convBoundary")) or (0.0, 0.0, 0.0, 0.0),
        orig_boundary=_boundary(loc.get("origBoundary")),
        proj_parameter=loc.get("projParameter", "!"),
        net_offset=_offset(loc.get("netOffset")),
    )
    graph.validate()
    return graph


def _lane_ok(parsed: _Parsed, edge_id: str, lane: int) -> bool:
    allowed = parsed.edges[edge_id]["allowed_lanes"]
    assert isinstance(allowed, list)
    return 0 <= lane < len(allowed) and bool(allowed[lane])


def _boundary(text: str | None) -> tuple[float, float, float, float] | None:
    if not text:
        return None
    values = [float(v) for v in text.split(",")]
    return (values[0], values[1], values[2], values[3])


def _offset(text: str | None) -> tuple[float, float]:
    if not text:
        return (0.0, 0.0)
    x, y = (float(v) for v in text.split(",")[:2])
    return (x, y)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
