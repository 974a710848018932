"""Request files: CSV and SUMO XML round trips, and every kind of invalid row."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.demand.requests import Requests, read_requests, write_requests_csv, write_requests_xml
from cosim.errors import DemandError
from cosim.geo import Projection
from tests.conftest import run_cli

BEGIN, END = 61200.0, 64800.0


@pytest.fixture(scope="module")
def sample(style_graph) -> Requests:
    rng = np.random.default_rng(3)
    n = 50
    origin = rng.integers(0, style_graph.n_links, n)
    dest = (origin + 1 + rng.integers(0, style_graph.n_links - 1, n)) % style_graph.n_links
    t = np.sort(rng.uniform(BEGIN, END, n))
    t[-1] = np.nextafter(END, BEGIN)  # the last instant of the window must survive a round trip
    return Requests([f"q{k}" for k in range(n)], t, origin, dest)


def _read(path: Path, graph, **kw):
    return read_requests(path, graph, begin_s=BEGIN, end_s=END, **kw)


@pytest.mark.parametrize("suffix", ["csv", "xml"])
def test_round_trip(tmp_path: Path, style_graph, sample: Requests, suffix: str) -> None:
    path = tmp_path / f"requests.{suffix}"
    (write_requests_csv if suffix == "csv" else write_requests_xml)(path, sample, style_graph)
    back, report = _read(path, style_graph)
    assert report.skipped == 0 and report.rows == len(sample)
    assert back.ids == sample.ids
    np.testing.assert_array_equal(back.t_s, sample.t_s)
    np.testing.assert_array_equal(back.origin, sample.origin)
    np.testing.assert_array_equal(back.destination, sample.destination)


def test_lon_lat_endpoints_snap_to_links(tmp_path: Path, style_graph) -> None:
    projection = Projection(style_graph)
    mid = style_graph.midpoints_m
    a, b = 100, 2000
    (lon_a, lat_a), (lon_b, lat_b) = projection.to_lonlat(mid[[a, b]])
    path = tmp_path / "geo.csv"
    path.write_text(
        "t_request_s,origin,destination\n"
        f'61300,"{lon_a:.7f},{lat_a:.7f}","{lon_b:.7f},{lat_b:.7f}"\n'
        f'61400,{style_graph.link_ids[a]},"{lon_b:.7f},{lat_b:.7f}"\n'
    )
    requests, report = _read(path, style_graph)
    assert report.skipped == 0
    # A midpoint may be shared with the link of the opposite direction.
    for k in range(2):
        assert np.hypot(*(mid[requests.origin[k]] - mid[a])) < 1.0
        assert np.hypot(*(mid[requests.destination[k]] - mid[b])) < 1.0


BAD_ROWS = {
    # line number in the file: (row text, words the reason must contain)
    3: ("61300,nosuchlink,{b}", "unknown link"),
    4: ('61300,"-80.0,40.0",{b}', "from the nearest link"),
    5: ("61300,{a},{a}", "destination equals origin"),
    6: ("50000,{a},{b}", "outside the horizon"),
    7: ("soon,{a},{b}", "not a number"),
    8: ("61300,{a}", "expected 3 fields"),
    9: ('61300,"abc,def",{b}', "neither a link id nor lon,lat"),
}


def _bad_file(tmp_path: Path, graph) -> Path:
    a, b = graph.link_ids[10], graph.link_ids[20]
    lines = ["t_request_s,origin,destination", f"61250,{a},{b}"]
    lines += [BAD_ROWS[n][0].format(a=a, b=b) for n in sorted(BAD_ROWS)]
    lines.append(f"61500,{b},{a}")
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_every_invalid_row_reported_with_its_line(tmp_path: Path, style_graph) -> None:
    requests, report = _read(_bad_file(tmp_path, style_graph), style_graph, snap_max_m=100.0)
    assert len(requests) == 2
    assert report.rows == 2 + len(BAD_ROWS)
    assert [line for line, _ in report.problems] == sorted(BAD_ROWS)
    for line, reason in report.problems:
        assert BAD_ROWS[line][1] in reason, (line, reason)


def test_strict_stops_at_the_first_bad_row(tmp_path: Path, style_graph) -> None:
    path = _bad_file(tmp_path, style_graph)
    with pytest.raises(DemandError, match=rf"{path}:3: unknown link"):
        _read(path, style_graph, strict=True)


def test_xml_rows_have_line_numbers(tmp_path: Path, style_graph) -> None:
    a, b = style_graph.link_ids[10], style_graph.link_ids[20]
    path = tmp_path / "persons.xml"
    path.write_text(
        "<routes>\n"
        f'  <person id="p1" depart="61300"><ride from="{a}" to="{b}" lines="taxi"/></person>\n'
        f'  <person id="p2" depart="61301">\n'
        f'    <personTrip from="{a}" to="nowhere"/>\n  </person>\n'
        f'  <trip id="t1" depart="61302" from="{b}" to="{a}"/>\n'
        "</routes>\n"
    )
    requests, report = _read(path, style_graph)
    assert requests.ids == ["p1", "t1"]
    assert report.problems == [(3, "unknown link 'nowhere'")]


def test_unreadable_request_files(tmp_path: Path, style_graph) -> None:
    with pytest.raises(DemandError, match="no such file"):
        _read(tmp_path / "none.csv", style_graph)
    wrong = tmp_path / "wrong.csv"
    wrong.write_text("time,from,to\n1,2,3\n")
    with pytest.raises(DemandError, match="missing column"):
        _read(wrong, style_graph)
    broken = tmp_path / "broken.xml"
    broken.write_text("<routes><person id='a'")
    with pytest.raises(DemandError, match="not a readable SUMO request file"):
        _read(broken, style_graph)


def test_cli_strict_bad_row_is_one_line(tmp_path: Path, style_graph) -> None:
    path = _bad_file(tmp_path, style_graph)
    result = run_cli(
        "demand", "--set", f"demand.source={path}", "--set", "demand.trips_per_hour=2000",
        "--strict", "--out", tmp_path / "out",
    )  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"cosim demand: error: {path}:3: unknown link 'nosuchlink'"
    ]
    assert "Traceback" not in result.stderr


def test_spreadsheet_exports_and_bad_encodings(tmp_path: Path, style_graph) -> None:
    a, b = style_graph.link_ids[10], style_graph.link_ids[20]
    bom = tmp_path / "excel.csv"
    bom.write_bytes(f"t_request_s,origin,destination\r\n61300,{a},{b}\r\n".encode("utf-8-sig"))
    requests, _ = _read(bom, style_graph)
    assert len(requests) == 1
    latin = tmp_path / "latin.csv"
    latin.write_bytes(f"t_request_s,origin,destination\n61300,{a},caf\xe9\n".encode("latin-1"))
    with pytest.raises(DemandError, match="not UTF-8"):
        _read(latin, style_graph)
    with pytest.raises(DemandError, match="cannot read"):
        _read(_folder_named(tmp_path), style_graph)


def _folder_named(tmp_path: Path) -> Path:
    folder = tmp_path / "folder.csv"
    folder.mkdir()
    return folder


def test_a_file_without_one_valid_request_is_an_error(tmp_path: Path, style_graph) -> None:
    path = tmp_path / "none.csv"
    path.write_text("t_request_s,origin,destination\n61300,nowhere,gone\n")
    with pytest.raises(DemandError, match=r"no valid request in 1 rows \(line 2: unknown link"):
        _read(path, style_graph)
