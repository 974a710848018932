"""The Ann Arbor-style default network, generated from a road skeleton.

The skeleton is a list of roads (polylines with a class, lanes, speed and
direction) loosely laid out after Ann Arbor: a freeway ring (I-94 south,
US-23 east, M-14 west and north) with interchanges, a mile grid of arterials
with a few diagonals (Washtenaw, Packard, Plymouth, Jackson), collectors at
the half mile, neighbourhood grids of local streets, a one-way downtown grid,
and the Huron River, which only a few roads bridge.

Surface roads are planarized (a junction wherever two of them cross); roads a
river crossing is not allowed for are cut at the river. Freeways and ramps
are grade separated: they meet surface roads only through their ramps. The
result is written as SUMO plain XML and built by netconvert through the same
component step as any import (`cosim.network.importer.build_from_plain`).
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosim._io import atomic_path, write_text_atomic
from cosim.graph import LinkGraph, load_link_graph
from cosim.network.importer import build_from_plain

Points = NDArray[np.float64]

SIZE_M = 10_000.0
# Geo-reference: a transverse Mercator centred on the south-west corner of
# the OSM export's bounding box, so (0, 0) is 42.2296 N, 83.7995 W.
LAT0, LON0 = 42.2296, -83.7995
PROJ = f"+proj=tmerc +lat_0={LAT0} +lon_0={LON0} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"


@dataclass(frozen=True)
class RoadClass:
    """A SUMO edge type: lanes per direction, speed, priority."""

    name: str
    lanes: int
    speed_mps: float
    priority: int
    grade_separated: bool = False


CLASSES = {
    c.name: c
    for c in (
        RoadClass("freeway", 3, 29.06, 14, grade_separated=True),
        RoadClass("ramp", 1, 15.65, 9, grade_separated=True),
        RoadClass("arterial", 2, 17.88, 12),
        RoadClass("collector", 1, 11.18, 10),
        RoadClass("downtown", 2, 11.18, 8),
        RoadClass("local", 1, 11.18, 3),
    )
}


@dataclass
class Road:
    """A polyline road of one class; `oneway` roads run in point order."""

    name: str
    kind: str
    points: Points
    oneway: bool = False
    bridge: bool = False
    lanes: int | None = None
    speed_mps: float | None = None
    trim_ends: bool = False  # extended past its end roads: drop the stubs
    splits: list[tuple[float, Points]] = field(default_factory=list)

    @property
    def cls(self) -> RoadClass:
        return CLASSES[self.kind]


def _poly(*xy: tuple[float, float]) -> Points:
    return np.array(xy, dtype=np.float64)


# ---------------------------------------------------------------- skeleton
RIVER = _poly(
    (0, 7600), (1500, 7300), (3000, 7000), (4200, 6500), (5000, 6350), (6000, 6500),
    (7000, 6200), (8000, 5600), (9000, 5300), (10000, 5100),
)  # fmt: skip

FREEWAYS = {
    "I-94": (_poly((0, 2600), (2600, 1300), (5000, 1000), (10000, 1000)), 3),
    "US-23": (_poly((9300, 0), (9300, 10000)), 2),
    "M-14": (_poly((700, 2250), (700, 8900), (2500, 9300), (9300, 9300)), 2),
}

# name: (points, bridges the river)
ARTERIALS: dict[str, tuple[Points, bool]] = {
    "Maple Rd": (_poly((1600, 200), (1600, 9700)), False),
    "Seventh St": (_poly((3000, 1450), (3000, 6800)), False),
    "Main St": (_poly((4300, 200), (4300, 9700)), True),
    "State St": (_poly((5100, 200), (5100, 6250)), False),
    "Huron Pkwy": (_poly((7300, 200), (7300, 9700)), True),
    "Carpenter Rd": (_poly((8600, 200), (8600, 5200)), False),
    "Ellsworth Rd": (_poly((200, 500), (9800, 500)), False),
    "Eisenhower Pkwy": (_poly((2300, 1900), (9000, 1900)), False),
    "Stadium Blvd": (_poly((500, 3500), (8600, 3500)), False),
    "Jackson Rd": (_poly((200, 6200), (1600, 5800), (3000, 5300), (6200, 5300)), False),
    "Washtenaw Ave": (_poly((5100, 4800), (8600, 3300), (9800, 2900)), False),
    "Packard St": (_poly((4300, 4700), (7300, 2400), (8600, 1900)), False),
    "Plymouth Rd": (_poly((4300, 6950), (7300, 7800), (9800, 8600)), False),
    "Barton Dr": (_poly((1600, 7700), (4300, 7700)), False),
    "Broadway": (_poly((4300, 6050), (4800, 6600), (5400, 7400)), True),
    "Fuller Rd": (_poly((5100, 6150), (6100, 6150), (6400, 7600)), True),
    "Dhu Varren Rd": (_poly((1600, 8600), (7300, 8600)), False),
}

COLLECTORS_X = [2300.0, 3650.0, 6200.0, 7950.0]
COLLECTORS_Y = [2700.0, 4400.0, 6050.0, 8100.0]

# (arterial, freeway) pairs with a diamond interchange.
INTERCHANGES = [
    ("Jackson Rd", "M-14"),
    ("Main St", "I-94"),
    ("State St", "I-94"),
    ("Huron Pkwy", "I-94"),
    ("Ellsworth Rd", "US-23"),
    ("Washtenaw Ave", "US-23"),
    ("Plymouth Rd", "US-23"),
    ("Main St", "M-14"),
]
FREEWAY_CROSSINGS = [("I-94", "US-23")]
FREEWAY_ENDS = [("M-14", "I-94", "start"), ("M-14", "US-23", "end")]

DOWNTOWN = (3650.0, 4400.0, 5100.0, 6050.0)  # x0, y0, x1, y1: the roads that bound it
DOWNTOWN_SPACING_M = 150.0

LOCATIONS = [
    # name, kind, x, y, weight, spread_m
    ("Downtown", "downtown", 4300, 5350, 0.12, 600),
    ("Central Campus", "campus", 5500, 4900, 0.10, 550),
    ("North Campus", "campus", 6800, 7500, 0.08, 600),
    ("Michigan Medicine", "medical", 4800, 6050, 0.07, 400),
    ("Briarwood Mall", "mall", 4900, 1650, 0.05, 400),
    ("Arborland", "mall", 8300, 3350, 0.04, 400),
    ("Research Park", "offices", 3600, 2300, 0.07, 500),
    ("State St Offices", "offices", 5400, 2700, 0.07, 450),
    ("Plymouth Rd Offices", "offices", 8900, 8300, 0.06, 500),
    ("Old West Side", "residential", 3300, 4600, 0.06, 500),
    ("Burns Park", "residential", 6100, 3900, 0.06, 500),
    ("Northside", "residential", 4500, 8300, 0.05, 600),
    ("West Side", "residential", 2200, 3000, 0.05, 600),
    ("Southeast", "residential", 7700, 2600, 0.04, 600),
    ("Northeast", "residential", 8200, 7200, 0.03, 600),
]


# ------------------------------------------------------------- geometry
def _cumlen(points: Points) -> Points:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])


def _point_at(points: Points, s: float) -> Points:
    cum = _cumlen(points)
    return np.array([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])])


def _project(points: Points, p: Points) -> float:
    """Arc length along `points` of the point nearest to `p`."""
    cum = _cumlen(points)
    a, b = points[:-1], points[1:]
    d = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    nearest = a + t[:, None] * d
    k = int(np.argmin(np.hypot(*(nearest - p).T)))
    return float(cum[k] + t[k] * math.hypot(*d[k]))


def _offset(points: Points, distance_m: float) -> Points:
    """The polyline shifted `distance_m` to its right (mitred corners)."""
    d = np.diff(points, axis=0)
    d /= np.hypot(*d.T)[:, None]
    normals = np.column_stack([d[:, 1], -d[:, 0]])
    vertex = np.vstack([normals[:1], normals[:-1] + normals[1:], normals[-1:]])
    vertex /= np.hypot(*vertex.T)[:, None]
    cos_half = np.ones(len(points))
    cos_half[1:-1] = np.einsum("ij,ij->i", vertex[1:-1], normals[1:])
    return points + distance_m * vertex / cos_half[:, None]


def _segment_hits(a: Points, b: Points) -> list[tuple[int, float, int, float]]:
    """Proper crossings of polylines a and b: (segment of a, t, segment of b, u)."""
    p, r = a[:-1, None, :], np.diff(a, axis=0)[:, None, :]
    q, s = b[None, :-1, :], np.diff(b, axis=0)[None, :, :]
    denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / denom
        u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / denom
    ok = (np.abs(denom) > 1e-9) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    return [
        (int(i), float(t[i, j]), int(j), float(u[i, j]))
        for i, j in zip(*np.nonzero(ok), strict=True)
    ]


def _crosses(a: Points, b: Points) -> bool:
    return bool(_segment_hits(a, b))


# ------------------------------------------------------------- skeleton
def _skeleton(rng: np.random.Generator) -> tuple[list[Road], list[Road]]:
    """(surface roads, grade-separated roads) before planarization."""
    surface: list[Road] = []
    for name, (points, bridge) in ARTERIALS.items():
        surface.append(Road(name, "arterial", points, bridge=bridge))
    for x in COLLECTORS_X:
        surface.append(Road(f"collector x{x:.0f}", "collector", _poly((x, 200), (x, 9700))))
    for y in COLLECTORS_Y:
        surface.append(Road(f"collector y{y:.0f}", "collector", _poly((200, y), (9800, y))))
    arterials = {road.name: road for road in surface}
    surface += _downtown()
    surface += _neighbourhoods(rng)
    return surface, _freeways(arterials)


def _downtown() -> list[Road]:
    """Alternating one-way streets (2 lanes) on a 150 m grid, meeting the bounding roads."""
    x0, y0, x1, y1 = DOWNTOWN
    roads = []
    # Main St and Huron St run through downtown as two-way arterials.
    xs = [x for x in _interior(x0, x1, DOWNTOWN_SPACING_M) if abs(x - 4300) > 50]
    ys = [y for y in _interior(y0, y1, DOWNTOWN_SPACING_M) if abs(y - 5300) > 50]
    for k, x in enumerate(xs):
        points = _poly((x, y0 - 1), (x, y1 + 1))
        roads.append(Road(f"downtown x{x:.0f}", "downtown", points[:: 1 if k % 2 else -1],
                          oneway=True, trim_ends=True))  # fmt: skip
    for k, y in enumerate(ys):
        points = _poly((x0 - 1, y), (x1 + 1, y))
        roads.append(Road(f"downtown y{y:.0f}", "downtown", points[:: 1 if k % 2 else -1],
                          oneway=True, trim_ends=True))  # fmt: skip
    return roads


def _neighbourhoods(rng: np.random.Generator) -> list[Road]:
    """Local street grids inside the cells of the arterial/collector grid."""
    xs = sorted({1600.0, 3000.0, 4300.0, 5100.0, 7300.0, 8600.0, *COLLECTORS_X, 200.0, 9300.0})
    ys = sorted({500.0, 1900.0, 3500.0, 5300.0, 7700.0, 8600.0, *COLLECTORS_Y, 9300.0})
    roads = []
    for cx0, cx1 in itertools.pairwise(xs):
        for cy0, cy1 in itertools.pairwise(ys):
            cell = _poly((cx0, cy0), (cx1, cy0), (cx1, cy1), (cx0, cy1), (cx0, cy0))
            spacing = _cell_spacing(cell, rng)
            if spacing is None:
                continue
            for x in _interior(cx0, cx1, spacing):
                roads.append(Road(f"local x{x:.0f}", "local", _poly((x, cy0 - 1), (x, cy1 + 1)),
                                  trim_ends=True))  # fmt: skip
            for y in _interior(cy0, cy1, spacing):
                roads.append(Road(f"local y{y:.0f}", "local", _poly((cx0 - 1, y), (cx1 + 1, y)),
                                  trim_ends=True))  # fmt: skip
    return roads


def _interior(lo: float, hi: float, spacing: float) -> list[float]:
    n = int((hi - lo) // spacing)
    if n < 2:
        return []
    step = (hi - lo) / n
    return [lo + k * step for k in range(1, n)]


def _cell_spacing(cell: Points, rng: np.random.Generator) -> float | None:
    """Local street spacing in a cell; None where there is no local grid.

    No grid downtown (it has its own), on freeway land, and in a fifth of the
    cells (parks, industry, open land); campuses get a sparse grid.
    """
    centre = cell[:4].mean(axis=0)
    x0, y0, x1, y1 = DOWNTOWN
    if x0 - 50 <= centre[0] <= x1 + 50 and y0 - 50 <= centre[1] <= y1 + 50:
        return None
    if any(_crosses(cell, points) for points, _ in FREEWAYS.values()):
        return None
    spacing = float(rng.choice([140.0, 160.0, 180.0, 200.0]))
    for _, kind, x, y, _, spread in LOCATIONS:
        if kind == "campus" and math.hypot(centre[0] - x, centre[1] - y) < spread:
            return 320.0
    return None if rng.random() < 0.2 else spacing


def _freeways(arterials: dict[str, Road]) -> list[Road]:
    """Both carriageways of every freeway, their interchanges and ramps.

    Ramp terminals are added to the arterials' split points.
    """
    carriage: dict[tuple[str, int], Road] = {}
    for name, (points, lanes) in FREEWAYS.items():
        for direction, suffix in ((1, "fwd"), (-1, "bwd")):
            shifted = _offset(points if direction == 1 else points[::-1], 15.0)
            carriage[name, direction] = Road(f"{name} {suffix}", "freeway", shifted, oneway=True,
                                             bridge=True, lanes=lanes)  # fmt: skip
    return list(carriage.values()) + _ramps(carriage, arterials)


def _ramps(carriage: dict[tuple[str, int], Road], arterials: dict[str, Road]) -> list[Road]:
    ramps: list[Road] = []

    def split(road: Road, s: float) -> Points:
        p = _point_at(road.points, s)
        road.splits.append((s, p))
        return p

    def along(road: Road, centre_s: float, freeway: str, shift_m: float) -> Points:
        """Split `road` (a carriageway) `shift_m` downstream of centreline arc length."""
        centre = FREEWAYS[freeway][0]
        s = _project(road.points, _point_at(centre, centre_s))
        return split(road, s + shift_m)

    def ramp(name: str, a: Points, b: Points) -> None:
        ramps.append(Road(name, "ramp", _poly(tuple(a), tuple(b)), oneway=True, bridge=True))

    for arterial_name, freeway in INTERCHANGES:
        art = arterials[arterial_name]
        centre = FREEWAYS[freeway][0]
        (i, t, j, u), *_ = _segment_hits(art.points, centre)
        s_art = _cumlen(art.points)[i] + t * math.hypot(*np.diff(art.points, axis=0)[i])
        s_fwy = _cumlen(centre)[j] + u * math.hypot(*np.diff(centre, axis=0)[j])
        d = np.diff(centre, axis=0)[j]
        right = np.array([d[1], -d[0]])
        a_dir = np.diff(art.points, axis=0)[i]
        sign = 1.0 if float(np.dot(a_dir, right)) > 0 else -1.0
        for direction in (1, -1):
            road = carriage[freeway, direction]
            # Right-hand side of this carriageway's travel direction.
            side = sign * direction
            terminal = split(art, s_art + side * 150.0)
            off = along(road, s_fwy, freeway, -400.0)
            on = along(road, s_fwy, freeway, 400.0)
            tag = f"{freeway} {'fwd' if direction == 1 else 'bwd'} / {arterial_name}"
            ramp(f"{tag} off", off, terminal)
            ramp(f"{tag} on", terminal, on)
    for main, other in FREEWAY_CROSSINGS:
        (_, _, j, u), *_ = _segment_hits(FREEWAYS[main][0], FREEWAYS[other][0])
        centre_o = FREEWAYS[other][0]
        s_o = _cumlen(centre_o)[j] + u * math.hypot(*np.diff(centre_o, axis=0)[j])
        centre_m = FREEWAYS[main][0]
        s_m = _project(centre_m, _point_at(centre_o, s_o))
        for dm in (1, -1):
            for do in (1, -1):
                a, b = carriage[main, dm], carriage[other, do]
                ramp(
                    f"{a.name} to {b.name}",
                    along(a, s_m, main, -600.0),
                    along(b, s_o, other, 600.0),
                )
                ramp(
                    f"{b.name} to {a.name}",
                    along(b, s_o, other, -300.0),
                    along(a, s_m, main, 300.0),
                )
    for branch, main, end in FREEWAY_ENDS:
        centre_b = FREEWAYS[branch][0]
        point = centre_b[0] if end == "start" else centre_b[-1]
        s_m = _project(FREEWAYS[main][0], point)
        outbound = carriage[branch, 1 if end == "start" else -1]
        inbound = carriage[branch, -1 if end == "start" else 1]
        for dm in (1, -1):
            m = carriage[main, dm]
            ramp(f"{m.name} to {outbound.name}", along(m, s_m, main, -400.0), outbound.points[0])
            ramp(f"{inbound.name} to {m.name}", inbound.points[-1], along(m, s_m, main, 400.0))
    # A freeway that leaves the map turns back there, as traffic would return
    # from beyond it; a dead-end carriageway would fall out of the component.
    attached = {(branch, end) for branch, _, end in FREEWAY_ENDS}
    for name in FREEWAYS:
        fwd, bwd = carriage[name, 1], carriage[name, -1]
        if (name, "start") not in attached:
            ramp(f"{name} turn at start", bwd.points[-1], fwd.points[0])
        if (name, "end") not in attached:
            ramp(f"{name} turn at end", fwd.points[-1], bwd.points[0])
    return ramps


# ---------------------------------------------------------- planarization
@dataclass
class _Nodes:
    """Junction registry that merges points closer than `tol_m`."""

    tol_m: float = 2.0
    xy: list[Points] = field(default_factory=list)
    grid: dict[tuple[int, int], list[int]] = field(default_factory=dict)

    def get(self, p: Points) -> int:
        cx, cy = int(p[0] // 10), int(p[1] // 10)
        for gx in (cx - 1, cx, cx + 1):
            for gy in (cy - 1, cy, cy + 1):
                for k in self.grid.get((gx, gy), []):
                    if math.hypot(*(self.xy[k] - p)) < self.tol_m:
                        return k
        self.xy.append(np.asarray(p, dtype=np.float64))
        self.grid.setdefault((cx, cy), []).append(len(self.xy) - 1)
        return len(self.xy) - 1


@dataclass
class _Edge:
    id: str
    road: Road
    from_node: int
    to_node: int
    shape: Points


def _planarize(
    surface: list[Road], separated: list[Road], rng: np.random.Generator
) -> tuple[_Nodes, list[_Edge]]:
    for a_idx, a in enumerate(surface):
        for b in surface[a_idx + 1 :]:
            for i, t, j, u in _segment_hits(a.points, b.points):
                p = a.points[i] + t * (a.points[i + 1] - a.points[i])
                a.splits.append(
                    (_cumlen(a.points)[i] + t * math.hypot(*(a.points[i + 1] - a.points[i])), p)
                )
                b.splits.append(
                    (_cumlen(b.points)[j] + u * math.hypot(*(b.points[j + 1] - b.points[j])), p)
                )
    nodes = _Nodes()
    edges: list[_Edge] = []
    for road_no, road in enumerate(surface + separated):
        edges += _road_edges(road, f"{road.kind[:3]}{road_no}", nodes, rng)
    return nodes, edges


def _road_edges(road: Road, slug: str, nodes: _Nodes, rng: np.random.Generator) -> list[_Edge]:
    cum = _cumlen(road.points)
    stops = sorted(
        [(0.0, road.points[0]), (float(cum[-1]), road.points[-1]), *road.splits],
        key=lambda sp: sp[0],
    )
    ids = [nodes.get(p) for _, p in stops]
    pieces = []
    for k in range(len(stops) - 1):
        s0, s1 = stops[k][0], stops[k + 1][0]
        if ids[k] == ids[k + 1]:
            continue
        inner = road.points[(cum > s0 + 1e-6) & (cum < s1 - 1e-6)]
        pieces.append(
            (ids[k], ids[k + 1], np.vstack([nodes.xy[ids[k]], inner, nodes.xy[ids[k + 1]]]))
        )
    if road.trim_ends and pieces:
        # The 1 m extension past the bounding roads leaves a stub at each end.
        pieces = [
            pc
            for n, pc in enumerate(pieces)
            if not ((n in (0, len(pieces) - 1)) and _cumlen(pc[2])[-1] < 5.0)
        ]
    edges = []
    for n, (a, b, shape) in enumerate(pieces):
        if not road.bridge and _crosses(shape, RIVER):
            continue
        if road.kind == "local" and rng.random() < 0.05:
            continue  # a missing block: cul-de-sacs and dead ends
        edges.append(_Edge(f"{slug}_{n}", road, a, b, shape))
        if not road.oneway:
            edges.append(_Edge(f"-{slug}_{n}", road, b, a, shape[::-1]))
    return edges


# ----------------------------------------------------------------- output
def _node_types(nodes: _Nodes, edges: list[_Edge]) -> list[str]:
    """Traffic lights where two arterials meet."""
    touching: dict[int, set[tuple[str, str]]] = {}
    for e in edges:
        for n in (e.from_node, e.to_node):
            touching.setdefault(n, set()).add((e.road.name, e.road.kind))
    types = []
    for k in range(len(nodes.xy)):
        roads = touching.get(k, set())
        arterials = sum(1 for _, kind in roads if kind == "arterial")
        types.append("traffic_light" if arterials >= 2 else "priority")
    return types


def _plain_xml(nodes: _Nodes, edges: list[_Edge]) -> tuple[str, str, str]:
    types = _node_types(nodes, edges)
    used = sorted({e.from_node for e in edges} | {e.to_node for e in edges})
    nod = io.StringIO()
    nod.write("<nodes>\n")
    lon1, lat1 = lonlat(SIZE_M, SIZE_M)
    nod.write(
        f'  <location netOffset="0.00,0.00" convBoundary="0.00,0.00,{SIZE_M:.2f},{SIZE_M:.2f}" '
        f'origBoundary="{LON0},{LAT0},{lon1:.6f},{lat1:.6f}" projParameter="{PROJ}"/>\n'
    )
    for k in used:
        x, y = nodes.xy[k]
        nod.write(f'  <node id="n{k}" x="{x:.2f}" y="{y:.2f}" type="{types[k]}"/>\n')
    nod.write("</nodes>\n")
    edg = io.StringIO()
    edg.write("<edges>\n")
    for e in edges:
        shape = " ".join(f"{x:.2f},{y:.2f}" for x, y in e.shape)
        extra = ""
        if e.road.lanes is not None:
            extra += f' numLanes="{e.road.lanes}"'
        edg.write(
            f'  <edge id="{e.id}" from="n{e.from_node}" to="n{e.to_node}" '
            f'type="{e.road.kind}" name="{e.road.name}" shape="{shape}"{extra}/>\n'
        )
    edg.write("</edges>\n")
    typ = io.StringIO()
    typ.write("<types>\n")
    for c in CLASSES.values():
        disallow = ' disallow="pedestrian bicycle moped"' if c.grade_separated else ""
        typ.write(f'  <type id="{c.name}" numLanes="{c.lanes}" speed="{c.speed_mps}" '
                  f'priority="{c.priority}"{disallow}/>\n')  # fmt: skip
    typ.write("</types>\n")
    return nod.getvalue(), edg.getvalue(), typ.getvalue()


def lonlat(x_m: float, y_m: float) -> tuple[float, float]:
    """Approximate geo coordinates of a network point (within about 10 m over the map)."""
    return (
        LON0 + x_m / (111_320.0 * math.cos(math.radians(LAT0))),
        LAT0 + y_m / 111_132.0,
    )


def locations_csv() -> str:
    """Locations of interest: name, kind, x_m, y_m, lon, lat, weight, spread_m."""
    total = sum(w for *_, w, _ in LOCATIONS)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["name", "kind", "x_m", "y_m", "lon", "lat", "weight", "spread_m"])
    for name, kind, x, y, weight, spread in LOCATIONS:
        lon, lat = lonlat(x, y)
        writer.writerow(
            [name, kind, x, y, f"{lon:.6f}", f"{lat:.6f}", f"{weight / total:.4f}", spread]
        )
    return out.getvalue()


def generate(out_dir: str | Path, *, seed: int = 1) -> dict[str, Any]:
    """Write the Ann Arbor-style network and its locations of interest into `out_dir`.

    Returns the network summary (network.json). Deterministic for a seed.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    surface, separated = _skeleton(rng)
    nodes, edges = _planarize(surface, separated, rng)
    nod, edg, typ = _plain_xml(nodes, edges)
    with tempfile.TemporaryDirectory(prefix="cosim-annarbor-") as tmp:
        plain = Path(tmp)
        for name, text in (
            ("annarbor.nod.xml", nod),
            ("annarbor.edg.xml", edg),
            ("annarbor.typ.xml", typ),
        ):
            (plain / name).write_text(text, encoding="utf-8")
        summary = build_from_plain(
            plain / "annarbor.nod.xml",
            plain / "annarbor.edg.xml",
            out,
            extra_options=["--type-files", str(plain / "annarbor.typ.xml")],
            source_label=f"cosim.network.annarbor seed={seed}",
        )
    write_text_atomic(out / "locations.csv", locations_csv())
    _plot_layout(out)
    return summary


def river_detour(
    graph: LinkGraph, *, pairs: int = 200_000, seed: int = 0
) -> dict[str, dict[str, float]]:
    """Median network / straight-line distance of random link pairs, by side of the river.

    Keys are straight-line distance bands; each gives the median ratio for
    pairs on the same side and across the river (link midpoints).
    """
    from cosim.paths import TravelTimeOracle

    mid = graph.midpoints_m
    north = mid[:, 1] > np.interp(mid[:, 0], RIVER[:, 0], RIVER[:, 1])
    rng = np.random.default_rng(seed)
    i = rng.integers(0, graph.n_links, pairs)
    j = rng.integers(0, graph.n_links, pairs)
    # Unit speeds turn travel time into network distance in metres.
    oracle = TravelTimeOracle(graph, speeds_mps=np.ones(graph.n_links))
    network_m = oracle.all_pairs(processes=None)[i, j]
    straight_m = np.hypot(*(mid[i] - mid[j]).T)
    across = north[i] != north[j]
    out = {}
    for lo, hi in ((300, 1000), (1000, 2000), (2000, 15000)):
        band = (straight_m >= lo) & (straight_m < hi)
        ratio = network_m / np.where(band, straight_m, 1.0)
        out[f"{lo}-{hi} m"] = {
            "same_side": round(float(np.median(ratio[band & ~across])), 3),
            "across": round(float(np.median(ratio[band & across])), 3),
        }
    return out


def _plot_layout(out: Path) -> None:
    """layout.png: the network with the river and the locations of interest."""
    from cosim.plots import plot_network

    graph = load_link_graph(out / "network.net.xml.gz")
    fig, ax = plot_network(graph, title="Ann Arbor-style network: river and locations of interest")
    ax.plot(RIVER[:, 0], RIVER[:, 1], color="tab:blue", lw=6, alpha=0.35, label="Huron River")
    markers = {"downtown": "*", "campus": "s", "medical": "P", "mall": "D", "offices": "^",
               "residential": "o"}  # fmt: skip
    for kind, marker in markers.items():
        rows = [loc for loc in LOCATIONS if loc[1] == kind]
        ax.scatter([r[2] for r in rows], [r[3] for r in rows], marker=marker, s=90,
                   color="tab:red", edgecolor="k", zorder=5, label=kind)  # fmt: skip
        for name, _, x, y, *_ in rows:
            ax.annotate(name, (x, y), xytext=(5, 5), textcoords="offset points", fontsize=7)
    ax.legend(loc="lower left", fontsize=7)
    with atomic_path(out / "layout.png") as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
