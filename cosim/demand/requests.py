"""Request files: CSV and SUMO person XML, in and out.

CSV columns: ``t_request_s, origin, destination`` (more columns are kept
out of the way). An origin or destination is a link id, or ``lon,lat``
(quoted in the CSV) snapped to the nearest passenger link when it lies within
``snap_max_m`` of one. SUMO XML: ``<person depart=...>`` with a ``<ride>`` or
``<personTrip>`` (``from`` / ``to`` edges), or ``<trip depart from to>``.

Invalid rows are reported with their line number. By default they are
skipped and counted; with ``strict`` the first one is a DemandError.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat

import numpy as np
from numpy.typing import NDArray

from cosim._io import atomic_path, write_csv_atomic
from cosim.demand.locations import LinkLocator
from cosim.errors import DemandError, NetworkError
from cosim.geo import Projection
from cosim.graph import LinkGraph

CSV_COLUMNS = ("t_request_s", "origin", "destination")


@dataclass(frozen=True)
class Requests:
    """MoD requests sorted by time; `ids` are unique strings."""

    ids: list[str]
    t_s: NDArray[np.float64]
    origin: NDArray[np.int64]
    destination: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.ids)


@dataclass
class ReadReport:
    """What a read kept and what it skipped: (line, reason) per invalid row."""

    source: str
    rows: int = 0
    problems: list[tuple[int, str]] = field(default_factory=list)

    @property
    def skipped(self) -> int:
        return len(self.problems)


class _Resolver:
    """Turns a CSV endpoint (link id or lon,lat) into a link index."""

    def __init__(self, graph: LinkGraph, snap_max_m: float) -> None:
        self.graph = graph
        self.snap_max_m = snap_max_m
        self._projection: Projection | None = None
        self._locator: LinkLocator | None = None

    def link(self, text: str) -> int:
        text = text.strip()
        if text in self.graph.index:
            return self.graph.index[text]
        if "," not in text:
            raise ValueError(f"unknown link {text!r}")
        try:
            lon, lat = (float(v) for v in text.split(","))
        except ValueError:
            raise ValueError(f"neither a link id nor lon,lat: {text!r}") from None
        if not (-180 <= lon <= 180 and -90 <= lat <= 90):
            raise ValueError(f"lon,lat out of range: {text!r}")
        if self._projection is None or self._locator is None:
            try:
                self._projection = Projection(self.graph)
            except NetworkError as exc:
                raise ValueError(f"lon,lat given, but {exc}") from None
            self._locator = LinkLocator(self.graph)
        links, dist = self._locator.nearest(self._projection.to_xy([lon], [lat]))
        if dist[0] > self.snap_max_m:
            limit = f"snap limit {self.snap_max_m:g} m"
            raise ValueError(f"{text} is {dist[0]:.0f} m from the nearest link ({limit})")
        return int(links[0])


def read_requests(
    path: str | Path,
    graph: LinkGraph,
    *,
    begin_s: float,
    end_s: float,
    snap_max_m: float = 100.0,
    strict: bool = False,
) -> tuple[Requests, ReadReport]:
    """Read a CSV or SUMO XML request file; requests must fall in [begin_s, end_s)."""
    path = Path(path)
    if not path.exists():
        raise DemandError(f"{path}: no such file")
    name = path.name.lower()
    try:
        if name.endswith(".csv"):
            rows = _csv_rows(path)
        elif name.endswith((".xml", ".xml.gz")):
            rows = _xml_rows(path)
        else:
            raise DemandError(f"{path}: unknown request file type (expected .csv or SUMO .xml)")
    except UnicodeDecodeError as exc:
        raise DemandError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    except OSError as exc:
        raise DemandError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    resolver = _Resolver(graph, snap_max_m)
    report = ReadReport(str(path))
    ids: list[str] = []
    times, origins, dests = [], [], []
    seen: set[str] = set()
    for row in rows:
        report.rows += 1
        line = row.line
        try:
            if row.error:
                raise ValueError(row.error)
            t = _time(row.t_text, begin_s, end_s)
            origin = resolver.link(row.origin_text)
            dest = resolver.link(row.dest_text)
            if origin == dest:
                raise ValueError("destination equals origin")
            rid = row.request_id or f"r{line}"
            if rid in seen:
                raise ValueError(f"duplicate request id {rid!r}")
        except ValueError as exc:
            if strict:
                raise DemandError(f"{path}:{line}: {exc}") from None
            report.problems.append((line, str(exc)))
            continue
        seen.add(rid)
        ids.append(rid)
        times.append(t)
        origins.append(origin)
        dests.append(dest)
    if not ids:
        first = (
            f" (line {report.problems[0][0]}: {report.problems[0][1]})" if report.problems else ""
        )
        raise DemandError(f"{path}: no valid request in {report.rows} rows{first}")
    order = np.argsort(np.array(times, dtype=np.float64), kind="stable")
    requests = Requests(
        ids=[ids[i] for i in order],
        t_s=np.array(times, dtype=np.float64)[order],
        origin=np.array(origins, dtype=np.int64)[order],
        destination=np.array(dests, dtype=np.int64)[order],
    )
    return requests, report


def _time(text: str, begin_s: float, end_s: float) -> float:
    try:
        t = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"request time is not a number: {text!r}") from None
    if not math.isfinite(t) or not begin_s <= t < end_s:
        raise ValueError(f"request time {text} outside the horizon [{begin_s:g}, {end_s:g})")
    return t


@dataclass(frozen=True)
class _Row:
    line: int
    request_id: str
    t_text: str
    origin_text: str
    dest_text: str
    error: str = ""  # a row that could not even be split into its fields


def _csv_rows(path: Path) -> list[_Row]:
    with open(path, newline="", encoding="utf-8-sig") as stream:  # -sig: spreadsheet BOMs
        text = stream.read()
    if not text.strip():
        raise DemandError(f"{path}: empty file")
    nul = text.find("\x00")
    if nul != -1:
        line = text.count("\n", 0, nul) + 1
        raise DemandError(f"{path}:{line}: NUL byte: not a CSV text file")
    # With a final line break, a quote left open at the end shows as one in a field.
    reader = csv.reader(io.StringIO(text if text.endswith("\n") else text + "\n", newline=""))
    header = [h.strip() for h in next(reader)]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        hint = ""
        if len(header) == 1 and any(sep in header[0] for sep in ";\t|"):
            hint = " (the header has no commas: the columns must be comma-separated)"
        raise DemandError(f"{path}: missing column(s) {', '.join(missing)}{hint}")
    col = {name: header.index(name) for name in (*CSV_COLUMNS, "request_id") if name in header}
    rows: list[_Row] = []
    previous = reader.line_num
    for record in reader:
        first, line = previous + 1, reader.line_num
        previous = line
        if any("\n" in v or "\r" in v for v in record):
            # No field of ours holds a line break: a quote was left open, and every
            # row after it was read into one field. Which rows were meant is unknown.
            if next(reader, None) is None:
                raise DemandError(
                    f"{path}:{first}: the file ends inside a quoted field (is it cut off?)"
                )
            raise DemandError(
                f"{path}:{first}: a quoted field runs on to line {line} (an unclosed quote)"
            )
        if not any(v.strip() for v in record):
            continue
        if len(record) != len(header):
            error = f"expected {len(header)} fields, got {len(record)}"
            rows.append(_Row(line, "", "", "", "", error))
            continue
        rid = record[col["request_id"]].strip() if "request_id" in col else ""
        rows.append(
            _Row(
                line,
                rid,
                record[col["t_request_s"]],
                record[col["origin"]],
                record[col["destination"]],
            )
        )
    if not rows:
        raise DemandError(f"{path}: no request rows below the header")
    return rows


def _xml_rows(path: Path) -> list[_Row]:
    """A person's first ride or person trip, and vehicle trips, with their line numbers."""
    rows: list[_Row] = []
    parser = expat.ParserCreate()
    person: list[_Row] = []  # the open <person>, as a row still missing its ends
    legs = [0]

    root: list[str] = []

    def start(tag: str, attrib: dict[str, str]) -> None:
        line = parser.CurrentLineNumber
        if not root:
            root.append(tag)
        if tag == "person":
            person[:] = [_Row(line, attrib.get("id", ""), attrib.get("depart", ""), "", "")]
            legs[0] = 0
        elif tag in ("ride", "personTrip") and person:
            if legs[0] == 0:
                head = person[0]
                rows.append(
                    _Row(
                        head.line,
                        head.request_id,
                        head.t_text,
                        attrib.get("from", ""),
                        attrib.get("to", ""),
                    )
                )
            legs[0] += 1
        elif tag == "trip":
            rows.append(
                _Row(line, attrib.get("id", ""), attrib.get("depart", ""),
                     attrib.get("from", ""), attrib.get("to", ""))
            )  # fmt: skip

    def end(tag: str) -> None:
        if tag == "person":
            person.clear()

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    opener = gzip.open if path.name.lower().endswith(".gz") else open
    try:
        with opener(path, "rb") as stream:
            parser.ParseFile(stream)
    except (expat.ExpatError, OSError, EOFError) as exc:
        reason = " ".join(str(exc).split())
        raise DemandError(f"{path}: not a readable SUMO request file ({reason})") from exc
    if not rows:
        raise DemandError(
            f"{path}: no requests in <{root[0]}> (expected <person> with a <ride> or "
            "<personTrip>, or <trip>)"
        )
    return rows


def write_requests_csv(path: str | Path, requests: Requests, graph: LinkGraph) -> None:
    """Write `requests` as CSV (request_id, t_request_s, origin, destination link ids)."""
    rows = zip(requests.ids, requests.t_s, requests.origin, requests.destination, strict=True)
    write_csv_atomic(
        path, ["request_id", *CSV_COLUMNS],
        ([rid, repr(float(t)), graph.link_ids[o], graph.link_ids[d]] for rid, t, o, d in rows),
    )  # fmt: skip


def write_requests_xml(path: str | Path, requests: Requests, graph: LinkGraph) -> None:
    """Write `requests` as SUMO persons riding a taxi (``lines="taxi"``)."""
    root = ET.Element("routes")
    for rid, t, o, d in zip(
        requests.ids, requests.t_s, requests.origin, requests.destination, strict=True
    ):
        person = ET.SubElement(root, "person", id=rid, depart=repr(float(t)))
        ET.SubElement(
            person,
            "ride",
            attrib={"from": graph.link_ids[o], "to": graph.link_ids[d], "lines": "taxi"},
        )
    ET.indent(root)
    with atomic_path(path) as tmp:
        ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)
