"""A catalogue of bad inputs for every command, run as a user runs them.

Every bad case must end with exit status 2 and exactly one non-empty line on
stderr (``cosim COMMAND: error: ...``) that names the file, key or line and the
problem; no traceback anywhere; and no finished result in the output folder.
Each one fails before a simulation, a routing or a partition starts.

Decisions for request files (README, "Demand"): an invalid row (unknown link,
a lon,lat too far from any link, a duplicated request id, origin equal to
destination, a time outside the window, a short row) is skipped and listed in
demand.json; with ``--strict`` or ``demand.strict = true`` it is exit 2 naming
the file and line. A file with no valid request, and a file whose rows cannot
be told apart (a quote left open, a cut-off end inside a quoted field), are
exit 2 either way. Unsorted request times are not an error: the requests are
sorted on reading.
"""

from __future__ import annotations

import csv
import gzip
import json
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from cosim.network.netconvert import sumo_binary
from tests.conftest import DATA, run_cli

# What a finished command leaves in its output folder (DESIGN.md section 2).
FINISHED = {
    "run": ("summary.json", "requests.csv", "epochs.csv", "figures"),
    "demand": ("requests.csv", "demand.json", "background.rou.xml.gz", "demand.png"),
    "partition": ("partition.json", "regions.csv", "figures"),
    "import-net": ("network.net.xml.gz", "network.json", "network.png"),
    "report": ("comparison.png",),
}
TIMEOUT = 60  # seconds: every bad case fails in a few
BINARY = bytes(range(256)) * 8  # not UTF-8, not XML, not gzip
# A small scenario on the test town: cheap enough that a bad case never waits on it.
TOWN_SETS = ("demand.trips_per_hour=600", "fleet.size=2", "dispatch.policy=reactive")


def assert_bad(
    result: subprocess.CompletedProcess[str], command: str, *fragments: str, out: Path | None
) -> str:
    """Exit 2, one line on stderr holding every fragment, no traceback, no finished output."""
    assert "Traceback" not in result.stdout + result.stderr, result.stderr
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    line = lines[0]
    assert line.startswith(f"cosim {command}: error: "), line
    for fragment in fragments:
        assert fragment in line, (fragment, line)
    if out is not None:
        left = [name for name in FINISHED[command] if (out / name).exists()]
        assert not left, f"a failed {command} left {left} in {out}"
    return line


def _cli(*args: str | Path, timeout: float = TIMEOUT) -> subprocess.CompletedProcess[str]:
    """`run_cli` with a short timeout: a bad case that hangs fails fast."""
    return run_cli(*args, timeout=timeout)


def _sets(*items: str) -> list[str]:
    return [arg for item in items for arg in ("--set", item)]


# --------------------------------------------------------------------------- networks
@dataclass(frozen=True)
class Nets:
    """Small networks: the imported test town and raw SUMO nets built with netconvert."""

    town: Path  # folder of the imported small town (strongly connected, geo-referenced)
    town_net: Path  # its network.net.xml.gz
    pedestrian: Path  # a .net.xml whose every edge is for pedestrians or bicycles only
    tiny_scc: Path  # a .net.xml of 6 links whose largest strongly connected part has 2
    links: tuple[str, str, str]  # three link ids of the town


def _netconvert(folder: Path, name: str, nodes: str, edges: str) -> Path:
    nod, edg, net = folder / f"{name}.nod.xml", folder / f"{name}.edg.xml", folder / name
    nod.write_text(f"<nodes>\n{nodes}\n</nodes>\n")
    edg.write_text(f"<edges>\n{edges}\n</edges>\n")
    subprocess.run(
        [str(sumo_binary("netconvert")), "--no-warnings", "--node-files", str(nod),
         "--edge-files", str(edg), "--output-file", str(net)],
        check=True, capture_output=True,
    )  # fmt: skip
    return net


@pytest.fixture(scope="module")
def nets(small_town: Path, tmp_path_factory: pytest.TempPathFactory) -> Nets:
    folder = tmp_path_factory.mktemp("raw_nets")
    line = "".join(f'<node id="{k}" x="{100 * i}" y="0"/>' for i, k in enumerate("ABCDEF"))
    pedestrian = _netconvert(
        folder, "walk.net.xml", line,
        '<edge id="ab" from="A" to="B" allow="pedestrian"/>'
        '<edge id="ba" from="B" to="A" allow="pedestrian"/>'
        '<edge id="bc" from="B" to="C" allow="pedestrian bicycle"/>',
    )  # fmt: skip
    # A two-way street A-B and a one-way chain B-C-D-E-F: only ab and ba reach each other.
    chain = "".join(
        f'<edge id="{a}{b}" from="{a}" to="{b}"/>' for a, b in zip("BCDE", "CDEF", strict=True)
    )
    tiny = _netconvert(
        folder, "tiny.net.xml", line,
        '<edge id="ab" from="A" to="B"/><edge id="ba" from="B" to="A"/>' + chain,
    )  # fmt: skip
    net = small_town / "network.net.xml.gz"
    with gzip.open(net, "rt") as stream:
        text = stream.read()
    ids = [chunk.split('"', 1)[0] for chunk in text.split('<edge id="')[1:]]
    links = [i for i in ids if not i.startswith(":")]
    return Nets(small_town, net, pedestrian, tiny, (links[0], links[5], links[10]))


# -------------------------------------------------------------------------- import-net
def _town_net_text(nets: Nets) -> str:
    with gzip.open(nets.town_net, "rt") as stream:
        return stream.read()


def _half(data: bytes) -> bytes:
    return data[: len(data) // 2]


IMPORT_CASES: list[tuple[str, str, Callable[[Nets], bytes] | None, tuple[str, ...]]] = [
    # (id, input file name, its bytes (None: the file does not exist), message fragments)
    ("missing-osm", "nowhere.osm", None, ("no such file",)),
    ("empty-osm", "empty.osm", lambda n: b"", ("file is empty",)),
    ("empty-net-gz", "empty.net.xml.gz", lambda n: b"", ("file is empty",)),
    ("truncated-osm", "cut.osm", lambda n: _half((DATA / "small_town.osm").read_bytes()),
     ("netconvert failed", "XML line/column")),
    ("truncated-osm-gz", "cut.osm.gz",
     lambda n: _half(gzip.compress((DATA / "small_town.osm").read_bytes())),
     ("not a readable OpenStreetMap file", "Compressed file ended")),
    ("truncated-net", "cut.net.xml", lambda n: _half(_town_net_text(n).encode()),
     ("not a readable SUMO network",)),
    ("truncated-net-gz", "cut.net.xml.gz", lambda n: _half(n.town_net.read_bytes()),
     ("not a readable SUMO network",)),
    ("binary-osm", "photo.osm", lambda n: BINARY, ("not a readable OpenStreetMap file",)),
    ("binary-net", "photo.net.xml", lambda n: BINARY, ("not a readable SUMO network",)),
    ("xml-neither-as-osm", "routes.osm",
     lambda n: b'<routes><vehicle id="a" depart="0"/></routes>\n',
     ("not an OpenStreetMap file", "<routes>")),
    ("xml-neither-as-net", "routes.net.xml",
     lambda n: b'<routes><vehicle id="a" depart="0"/></routes>\n', ("<routes>", "expected <net>")),
    ("osm-named-net", "town.net.xml", lambda n: (DATA / "small_town.osm").read_bytes(),
     ("<osm>", "expected <net>", "cosim import-net")),
    ("osm-without-nodes", "blank.osm", lambda n: b'<osm version="0.6"></osm>\n',
     ("no drivable passenger roads",)),
    ("no-passenger-links", "walk.net.xml", lambda n: n.pedestrian.read_bytes(),
     ("no drivable passenger roads",)),
    ("tiny-largest-scc", "tiny.net.xml", lambda n: n.tiny_scc.read_bytes(),
     ("largest strongly connected component has only 2 of 6",)),
]  # fmt: skip


@pytest.mark.parametrize(
    ("name", "content", "fragments"),
    [pytest.param(name, content, frags, id=cid) for cid, name, content, frags in IMPORT_CASES],
)
def test_import_net_bad_input(
    nets: Nets,
    tmp_path: Path,
    name: str,
    content: Callable[[Nets], bytes] | None,
    fragments: tuple[str, ...],
) -> None:
    src = tmp_path / name
    if content is not None:
        src.write_bytes(content(nets))
    out = tmp_path / "out"
    result = _cli("import-net", src, "--out", out)
    assert_bad(result, "import-net", str(src), *fragments, out=out)


# ----------------------------------------------------------------- configuration files
CONFIG_FILES: list[tuple[str, bytes | None, tuple[str, ...]]] = [
    # (id, the file's bytes (None: no such file), message fragments)
    ("missing", None, ("no such file",)),
    ("empty", b"", ("empty file",)),
    ("blank-lines", b"\n  \n", ("empty file",)),
    ("truncated", b'[fleet]\nsize = 10\n[dispatch]\npolicy = "reac', ("not valid TOML",)),
    ("truncated-header", b"[fleet]\nsize = 10\n[dispa", ("not valid TOML",)),
    ("binary", BINARY, ("not a TOML text file", "NUL")),
    ("nul-bytes", b"[fleet]\nsize = 10\x00\n", ("not a TOML text file", "NUL")),
    ("not-utf8", b"[demand]\nsource = 'caf\xe9.csv'\n", ("not valid TOML", "utf-8")),
    ("unknown-section", b"[fleets]\nsize = 10\n", ("unknown section 'fleets'",)),
    ("unknown-key", b"[fleet]\nsize = 10\nsizes = 3\n", ("unknown key fleet.sizes",)),
    ("wrong-type-string", b'[fleet]\nsize = "ten"\n', ("fleet.size must be a number",)),
    ("wrong-type-bool", b"[demand]\nstrict = 1\n", ("demand.strict must be true or false",)),
    ("section-is-a-value", b"fleet = 3\n", ("'fleet' must be a [section]",)),
    ("nested-table", b"[fleet.extra]\na = 1\n", ("unknown key fleet.extra",)),
    ("zero-fleet", b"[fleet]\nsize = 0\n", ("fleet.size must be positive",)),
]


@pytest.mark.parametrize(
    ("content", "fragments"),
    [pytest.param(content, frags, id=cid) for cid, content, frags in CONFIG_FILES],
)
def test_run_config_file(tmp_path: Path, content: bytes | None, fragments: tuple[str, ...]) -> None:
    path = tmp_path / "study.toml"
    if content is not None:
        path.write_bytes(content)
    out = tmp_path / "out"
    result = _cli("run", "-c", path, "--out", out)
    assert_bad(result, "run", str(path), *fragments, out=out)


@pytest.mark.parametrize(
    ("command", "content", "fragments"),
    [
        pytest.param("demand", None, ("no such file",), id="missing-demand"),
        pytest.param("partition", None, ("no such file",), id="missing-partition"),
        pytest.param("demand", b"", ("empty file",), id="empty-demand"),
        pytest.param("partition", b"[partition]\ndims = 2.5\n",
                     ("partition.dims must be a whole number",), id="wrong-type-partition"),
    ],
)  # fmt: skip
def test_config_file_every_command(
    tmp_path: Path, command: str, content: bytes | None, fragments: tuple[str, ...]
) -> None:
    path = tmp_path / "study.toml"
    if content is not None:
        path.write_bytes(content)
    out = tmp_path / "out"
    result = _cli(command, "-c", path, "--out", out)
    assert_bad(result, command, str(path), *fragments, out=out)


SET_CASES: list[tuple[str, list[str], tuple[str, ...]]] = [
    # (id, --set items, message fragments)
    ("unknown-key", ["fleet.sizes=3"], ("--set", "unknown key fleet.sizes")),
    ("unknown-section", ["fleets.size=3"], ("--set", "unknown section 'fleets'")),
    ("wrong-type", ["fleet.size=many"], ("fleet.size must be a number",)),
    ("not-whole", ["fleet.capacity=2.5"], ("fleet.capacity must be a whole number",)),
    ("bool-as-word", ["demand.strict=yes"], ("demand.strict must be true or false",)),
    ("fleet-size-zero", ["fleet.size=0"], ("fleet.size must be positive",)),
    ("fleet-size-negative", ["fleet.size=-3"], ("fleet.size must be positive",)),
    ("capacity-zero", ["fleet.capacity=0"], ("fleet.capacity must be positive",)),
    ("epoch-zero", ["dispatch.epoch_s=0"], ("dispatch.epoch_s must be positive",)),
    ("max-wait-negative", ["dispatch.max_wait_s=-1"], ("dispatch.max_wait_s must be positive",)),
    ("max-delay-negative", ["dispatch.max_delay_s=-60"],
     ("dispatch.max_delay_s must be positive",)),
    ("reject-after-negative", ["dispatch.reject_after_s=-1"],
     ("dispatch.reject_after_s must be positive",)),
    ("horizon-below-one-epoch", ["sim.duration_s=20"],
     ("sim.duration_s (20)", "dispatch.epoch_s (30)")),
    ("horizon-of-one-epoch", ["sim.duration_s=60", "dispatch.epoch_s=60"],
     ("sim.duration_s (60)", "dispatch.epoch_s (60)")),
    ("warmup-before-time-0", ["sim.begin_s=600", "demand.begin_s=0", "demand.end_s=3600"],
     ("sim.begin_s (600)", "traffic.warmup_s (900)")),
    ("sim-after-demand-window", ["sim.begin_s=70000"],
     ("sim.begin_s", "demand window", "no request would be simulated")),
    ("bad-set-syntax", ["fleet.size"], ("--set fleet.size", "expected SECTION.KEY=VALUE")),
    ("empty-demand-source", ["demand.source="], ("--set: demand.source must not be empty",)),
    ("empty-network-path", ["network.path="], ("--set: network.path must not be empty",)),
]  # fmt: skip


@pytest.mark.parametrize(
    ("items", "fragments"),
    [pytest.param(items, frags, id=cid) for cid, items, frags in SET_CASES],
)
def test_run_bad_value(tmp_path: Path, items: list[str], fragments: tuple[str, ...]) -> None:
    out = tmp_path / "out"
    result = _cli("run", *_sets(*items), "--out", out)
    assert_bad(result, "run", *fragments, out=out)


@pytest.mark.parametrize(
    ("command", "items", "fragments"),
    [
        pytest.param("demand", ["sim.duration_s=10"], ("sim.duration_s (10)",),
                     id="horizon-below-epoch-demand"),
        pytest.param("partition", ["partition.dims=-2"], ("partition.dims must be positive",),
                     id="dims-partition"),
    ],
)  # fmt: skip
def test_bad_value_every_command(
    tmp_path: Path, command: str, items: list[str], fragments: tuple[str, ...]
) -> None:
    out = tmp_path / "out"
    result = _cli(command, *_sets(*items), "--out", out)
    assert_bad(result, command, "--set", *fragments, out=out)


# ------------------------------------------------------------------------ network.path
NETWORK_CASES: list[tuple[str, str, Callable[[Nets, Path], Path], tuple[str, ...]]] = [
    # (id, command, the network.path to give, message fragments)
    ("missing-run", "run", lambda n, t: t / "nowhere", ("network.path", "does not exist")),
    ("missing-demand", "demand", lambda n, t: t / "nowhere.net.xml",
     ("network.path", "does not exist")),
    ("folder-without-net", "partition", lambda n, t: t,
     ("network.path", "network.net.xml.gz does not exist")),
    ("empty", "run", lambda n, t: _put(t / "empty.net.xml", b""),
     ("not a readable SUMO network",)),
    ("truncated-gz", "demand", lambda n, t: _put(t / "cut.net.xml.gz",
                                                _half(n.town_net.read_bytes())),
     ("not a readable SUMO network",)),
    ("binary", "partition", lambda n, t: _put(t / "photo.net.xml", BINARY),
     ("not a readable SUMO network",)),
    ("osm-not-imported", "run", lambda n, t: DATA / "small_town.osm",
     ("expected <net>", "cosim import-net")),
    ("no-passenger-links-run", "run", lambda n, t: n.pedestrian,
     ("no link that allows passenger cars",)),
    ("no-passenger-links-partition", "partition", lambda n, t: n.pedestrian,
     ("no link that allows passenger cars",)),
    ("not-strongly-connected-demand", "demand", lambda n, t: n.tiny_scc,
     ("not strongly connected", "only 2 of 6")),
    ("not-strongly-connected-partition", "partition", lambda n, t: n.tiny_scc,
     ("not strongly connected",)),
]  # fmt: skip


def _put(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    ("command", "net", "fragments"),
    [pytest.param(cmd, net, frags, id=cid) for cid, cmd, net, frags in NETWORK_CASES],
)
def test_bad_network_path(
    nets: Nets,
    tmp_path: Path,
    command: str,
    net: Callable[[Nets, Path], Path],
    fragments: tuple[str, ...],
) -> None:
    folder = tmp_path / "in"
    folder.mkdir()
    path = net(nets, folder)
    out = tmp_path / "out"
    result = _cli(command, *_sets(f"network.path={path}", *TOWN_SETS), "--out", out)
    assert_bad(result, command, str(path), *fragments, out=out)


def test_partition_network_option_not_strongly_connected(nets: Nets, tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = _cli("partition", "--network", nets.tiny_scc, "--out", out)
    assert_bad(result, "partition", str(nets.tiny_scc), "not strongly connected", out=out)


@pytest.mark.parametrize(
    ("items", "fragments"),
    [
        pytest.param(["partition.dims=60"], ("partition.dims = 60", "has 45"), id="dims>links"),
        pytest.param(["partition.sweep_links=3"], ("partition.sweep_links = 3", "at least 4"),
                     id="sweep"),
    ],
)  # fmt: skip
def test_partition_settings_the_network_cannot_carry(
    nets: Nets, tmp_path: Path, items: list[str], fragments: tuple[str, ...]
) -> None:
    out = tmp_path / "out"
    result = _cli("partition", "--network", nets.town, *_sets(*items), "--out", out)
    assert_bad(result, "partition", *fragments, out=out)


def test_run_dpgmm_on_a_network_too_small_for_the_dims(nets: Nets, tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = _cli(
        "run", *_sets(f"network.path={nets.town}", "demand.trips_per_hour=600", "fleet.size=2",
                      "dispatch.policy=dpgmm", "partition.dims=60"),
        "--out", out, timeout=120,
    )  # fmt: skip
    assert_bad(result, "run", "partition.dims = 60", out=out)


# ----------------------------------------------------------------------- request files
def _csv(*rows: str) -> bytes:
    return ("t_request_s,origin,destination\n" + "".join(f"{r}\n" for r in rows)).encode()


def _persons(*people: tuple[str, str, str, str]) -> bytes:
    body = "".join(
        f'  <person id="{pid}" depart="{t}"><ride from="{o}" to="{d}" lines="taxi"/></person>\n'
        for pid, t, o, d in people
    )
    return f"<routes>\n{body}</routes>\n".encode()


FAR = '"-80.0,40.0"'  # lon,lat hundreds of km from the town
# Request rows: `{a}`, `{b}`, `{c}` are links of the town; the window is 17:00-18:00.
REQUEST_CASES: list[tuple[str, str, Callable[[str, str, str], bytes] | None, bool,
                          tuple[str, ...]]] = [
    # (id, file name, its bytes from three link ids (None: no file), strict, fragments)
    ("missing-csv", "none.csv", None, False, ("no such file",)),
    ("missing-xml", "none.xml", None, False, ("no such file",)),
    ("unknown-file-type", "requests.txt", lambda a, b, c: _csv(f"61300,{a},{b}"), False,
     ("unknown request file type",)),
    ("empty-csv", "empty.csv", lambda a, b, c: b"", False, ("empty file",)),
    ("header-only-csv", "head.csv", lambda a, b, c: _csv(), False, ("no request rows",)),
    ("truncated-in-quote-csv", "cut.csv",
     lambda a, b, c: _csv(f"61300,{a},{b}").rstrip() + b'\n61400,"-83.73', False,
     (":3:", "ends inside a quoted field")),
    ("unclosed-quote-csv", "quote.csv",
     lambda a, b, c: _csv(f'61300,"{a},{b}', f"61400,{b},{c}", f'61500,{c}",{a}',
                          f"61600,{a},{b}"), False,
     (":2:", "runs on to line 4")),
    ("truncated-row-strict-csv", "short.csv",
     lambda a, b, c: _csv(f"61300,{a},{b}").rstrip() + f"\n61400,{b}".encode(), True,
     (":3:", "expected 3 fields, got 2")),
    ("binary-csv", "photo.csv", lambda a, b, c: BINARY, False, ("not UTF-8",)),
    ("nul-bytes-csv", "nul.csv", lambda a, b, c: _csv(f"61300,{a}\x00,{b}"), False,
     (":2:", "NUL byte")),
    ("semicolons-csv", "semi.csv",
     lambda a, b, c: f"t_request_s;origin;destination\n61300;{a};{b}\n".encode(), False,
     ("missing column(s) t_request_s, origin, destination", "comma-separated")),
    ("empty-xml", "empty.xml", lambda a, b, c: b"", False, ("not a readable SUMO request file",)),
    ("truncated-xml", "cut.xml",
     lambda a, b, c: _half(_persons(("p1", "61300", a, b), ("p2", "61400", b, c))), False,
     ("not a readable SUMO request file",)),
    ("truncated-xml-gz", "cut.xml.gz",
     lambda a, b, c: _half(gzip.compress(_persons(
         *[(f"p{k}", str(61300 + k), a, b) for k in range(20)]))), False,
     ("not a readable SUMO request file",)),
    ("binary-xml", "photo.xml", lambda a, b, c: BINARY, False,
     ("not a readable SUMO request file",)),
    ("xml-without-persons", "town.xml", lambda a, b, c: (DATA / "small_town.osm").read_bytes(),
     False, ("no requests in <osm>",)),
    ("all-unknown-links", "unknown.csv",
     lambda a, b, c: _csv("61300,nowhere,gone", f"61400,{a},nowhere"), False,
     ("no valid request in 2 rows", "line 2: unknown link 'nowhere'")),
    ("unknown-link-strict", "unknown1.csv",
     lambda a, b, c: _csv(f"61300,{a},{b}", f"61400,{a},nowhere"), True,
     (":3:", "unknown link 'nowhere'")),
    ("unsnappable-lonlat-strict", "far.csv",
     lambda a, b, c: _csv(f"61300,{a},{b}", f"61400,{FAR},{b}"), True,
     (":3:", "from the nearest link", "snap limit 100 m")),
    ("all-unsnappable-lonlat", "far_all.csv",
     lambda a, b, c: _csv(f"61300,{FAR},{b}", f"61400,{a},{FAR}"), False,
     ("no valid request in 2 rows", "from the nearest link")),
    ("duplicate-person-ids-strict", "dup.xml",
     lambda a, b, c: _persons(("p1", "61300", a, b), ("p1", "61400", b, c)), True,
     (":3:", "duplicate request id 'p1'")),
    ("duplicate-request-ids-strict-csv", "dup.csv",
     lambda a, b, c: (f"request_id,t_request_s,origin,destination\nq1,61300,{a},{b}\n"
                      f"q1,61400,{b},{c}\n").encode(), True,
     (":3:", "duplicate request id 'q1'")),
    ("origin-is-destination-strict", "same.csv",
     lambda a, b, c: _csv(f"61300,{a},{b}", f"61400,{c},{c}"), True,
     (":3:", "destination equals origin")),
    ("all-origin-is-destination", "same_all.xml",
     lambda a, b, c: _persons(("p1", "61300", a, a), ("p2", "61400", b, b)), False,
     ("no valid request in 2 rows", "destination equals origin")),
    ("all-outside-window", "early.csv",
     lambda a, b, c: _csv(f"0,{a},{b}", f"30,{b},{c}"), False,
     ("no valid request in 2 rows", "outside the horizon [61200, 64800)")),
]  # fmt: skip


def _request_file(
    nets: Nets, tmp_path: Path, name: str, content: Callable[[str, str, str], bytes] | None
) -> Path:
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content(*nets.links))
    return path


@pytest.mark.parametrize(
    ("name", "content", "strict", "fragments"),
    [pytest.param(n, c, s, f, id=cid) for cid, n, c, s, f in REQUEST_CASES],
)
def test_demand_bad_request_file(
    nets: Nets,
    tmp_path: Path,
    name: str,
    content: Callable[[str, str, str], bytes] | None,
    strict: bool,
    fragments: tuple[str, ...],
) -> None:
    path = _request_file(nets, tmp_path, name, content)
    out = tmp_path / "out"
    args = _sets(f"network.path={nets.town}", f"demand.source={path}", *TOWN_SETS)
    result = _cli("demand", *args, *(["--strict"] if strict else []), "--out", out)
    assert_bad(result, "demand", str(path), *fragments, out=out)


@pytest.mark.parametrize(
    ("name", "content", "strict", "fragments"),
    [
        pytest.param(n, c, s, f, id=cid)
        for cid, n, c, s, f in REQUEST_CASES
        if cid in ("all-unknown-links", "unknown-link-strict", "duplicate-person-ids-strict",
                   "truncated-in-quote-csv")
    ],
)  # fmt: skip
def test_run_bad_request_file(
    nets: Nets,
    tmp_path: Path,
    name: str,
    content: Callable[[str, str, str], bytes] | None,
    strict: bool,
    fragments: tuple[str, ...],
) -> None:
    """`cosim run` reads request files as `cosim demand` does; strict via the key."""
    path = _request_file(nets, tmp_path, name, content)
    out = tmp_path / "out"
    args = _sets(f"network.path={nets.town}", f"demand.source={path}", *TOWN_SETS,
                 f"demand.strict={'true' if strict else 'false'}")  # fmt: skip
    assert_bad(_cli("run", *args, "--out", out), "run", str(path), *fragments, out=out)


def test_run_request_file_outside_the_simulated_window(nets: Nets, tmp_path: Path) -> None:
    a, b, c = nets.links
    path = tmp_path / "early.csv"
    path.write_bytes(_csv(f"61210,{a},{b}", f"61220,{b},{c}"))  # 17:00, before the 17:15 start
    out = tmp_path / "out"
    args = _sets(f"network.path={nets.town}", f"demand.source={path}", *TOWN_SETS,
                 "sim.duration_s=60", "traffic.warmup_s=60")  # fmt: skip
    result = _cli("run", *args, "--out", out, timeout=120)
    assert_bad(result, "run", str(path), "simulated window", out=out)


def test_lenient_request_file_skips_and_lists_invalid_rows(nets: Nets, tmp_path: Path) -> None:
    """Not strict: every kind of invalid row (a cut-off last row too) is skipped and listed
    with its line, and the valid rows, given out of time order, come out sorted."""
    a, b, c = nets.links
    path = tmp_path / "mine.csv"
    path.write_text(
        "request_id,t_request_s,origin,destination\n"
        f"q1,61500,{a},{b}\n"  # line 2: valid
        f"q2,61300,{b},{c}\n"  # line 3: valid, earlier than line 2
        f"q3,61400,{a},nowhere\n"  # line 4: unknown link
        f"q4,61400,{FAR},{b}\n"  # line 5: too far from any link
        f"q1,61450,{c},{a}\n"  # line 6: duplicate id
        f"q5,61460,{c},{c}\n"  # line 7: origin = destination
        f"q6,10,{a},{b}\n"  # line 8: outside the window
        f"q7,61350,{c},{a}\n"  # line 9: valid
        "q8,61400"  # line 10: cut off
    )
    out = tmp_path / "out"
    result = _cli(
        "demand", *_sets(f"network.path={nets.town}", f"demand.source={path}", *TOWN_SETS),
        "--out", out,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "demand.json").read_text())
    assert summary["requests"] == 3 and summary["requests_skipped"] == 6
    skipped = {row["line"]: row["reason"] for row in summary["skipped_rows"]}
    assert sorted(skipped) == [4, 5, 6, 7, 8, 10]
    assert "unknown link 'nowhere'" in skipped[4]
    assert "from the nearest link" in skipped[5]
    assert "duplicate request id 'q1'" in skipped[6]
    assert "destination equals origin" in skipped[7]
    assert "outside the horizon" in skipped[8]
    assert "expected 4 fields, got 2" in skipped[10]
    with open(out / "requests.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert [r["request_id"] for r in rows] == ["q2", "q7", "q1"]
    assert "skipped 6 of 9 request rows (first: line 4" in result.stdout


def test_strict_accepts_unsorted_valid_requests(nets: Nets, tmp_path: Path) -> None:
    a, b, c = nets.links
    path = tmp_path / "unsorted.xml"
    path.write_bytes(_persons(("p1", "61500", a, b), ("p2", "61300", b, c)))
    out = tmp_path / "out"
    result = _cli(
        "demand", *_sets(f"network.path={nets.town}", f"demand.source={path}", *TOWN_SETS),
        "--strict", "--out", out,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    with open(out / "requests.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert [r["request_id"] for r in rows] == ["p2", "p1"]


# ----------------------------------------------------------------------------- report
GOOD_SUMMARY = {
    "status": "complete", "policy": "reactive", "travel_times": "dynamic",
    "requests_total": 10, "requests_served": 8, "requests_rejected": 1,
    "requests_unfinished": 1, "service_rate": 0.8, "ontime_rate": 0.7,
}  # fmt: skip

REPORT_CASES: list[tuple[str, Callable[[Path], Path], tuple[str, ...]]] = [
    # (id, makes the RUN_DIR under a folder, message fragments)
    ("missing-dir", lambda t: t / "nowhere", ("not a finished run",)),
    ("no-summary", lambda t: _mkdir(t / "run"), ("summary.json", "not a finished run")),
    ("empty-summary", lambda t: _summary(t, b""), ("summary.json", "not a finished run")),
    ("truncated-summary", lambda t: _summary(t, _half(json.dumps(GOOD_SUMMARY).encode())),
     ("summary.json", "not a finished run")),
    ("binary-summary", lambda t: _summary(t, BINARY), ("summary.json", "not a finished run")),
    ("run-dir-is-a-file", lambda t: _put(t / "summary.json", json.dumps(GOOD_SUMMARY).encode()),
     ("not a finished run",)),
]  # fmt: skip


def _mkdir(path: Path) -> Path:
    path.mkdir()
    return path


def _summary(folder: Path, data: bytes) -> Path:
    run = _mkdir(folder / "run")
    (run / "summary.json").write_bytes(data)
    return run


@pytest.mark.parametrize(
    ("make", "fragments"), [pytest.param(make, f, id=cid) for cid, make, f in REPORT_CASES]
)
def test_report_bad_run_dir(
    tmp_path: Path, make: Callable[[Path], Path], fragments: tuple[str, ...]
) -> None:
    bad = make(tmp_path)
    out = tmp_path / "report"
    assert_bad(_cli("report", bad, "--out", out), "report", str(bad), *fragments, out=out)


@pytest.mark.parametrize("default_out", [False, True], ids=["out", "default-out"])
def test_report_good_run_then_a_bad_one(tmp_path: Path, default_out: bool) -> None:
    """One bad RUN_DIR fails the report: no comparison.png, in --out or the first run."""
    good = _summary(_mkdir(tmp_path / "good"), json.dumps(GOOD_SUMMARY).encode())
    bad = _summary(_mkdir(tmp_path / "bad"), b'{"status": "compl')
    out = tmp_path / "report"
    result = _cli("report", good, bad, *([] if default_out else ["--out", out]))
    assert_bad(result, "report", str(bad / "summary.json"), "not a finished run",
               out=good if default_out else out)  # fmt: skip
    assert not (good / "comparison.png").exists()


@pytest.mark.parametrize("content", [b"[1, 2]\n", b'"done"\n', b"{}\n"], ids=["list", "str", "{}"])
def test_report_summary_that_is_not_a_run_summary(tmp_path: Path, content: bytes) -> None:
    run = _summary(tmp_path, content)
    out = tmp_path / "report"
    result = _cli("report", run, "--out", out)
    assert_bad(result, "report", str(run / "summary.json"), "not a run summary", out=out)
