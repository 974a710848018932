"""Shared fixtures: small networks built with the real netconvert."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

DATA = Path(__file__).with_name("data")
SHARED = Path(__file__).resolve().parents[1].parent / "shared"
ANN_ARBOR_OSM = SHARED / "data" / "annarbor" / "annarbor_city.osm.xml.gz"


def run_cli(*args: str | Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """Run the ``cosim`` command as a user would, in a fresh interpreter."""
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.fixture(scope="session")
def small_town(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The test OSM town imported once; returns the output folder."""
    from cosim.network import import_network

    out = tmp_path_factory.mktemp("small_town")
    import_network(DATA / "small_town.osm", out)
    return out


@pytest.fixture(scope="session")
def ann_arbor_city(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shared Ann Arbor OSM export imported once (skipped without ../shared)."""
    if not ANN_ARBOR_OSM.exists():
        pytest.skip(f"reference data absent: {ANN_ARBOR_OSM}")
    from cosim.network import import_network

    out = tmp_path_factory.mktemp("ann_arbor_city")
    import_network(ANN_ARBOR_OSM, out)
    return out


ANN_ARBOR_STYLE = Path(__file__).resolve().parents[1] / "networks" / "annarbor"


@pytest.fixture(scope="session")
def style_graph():
    """The committed Ann Arbor-style network's link graph."""
    from cosim.graph import load_link_graph

    return load_link_graph(ANN_ARBOR_STYLE / "network.net.xml.gz")


@pytest.fixture(scope="session")
def style_clusters(style_graph):
    from cosim.demand.locations import build_clusters, read_locations

    return build_clusters(
        style_graph, read_locations(ANN_ARBOR_STYLE / "locations.csv", style_graph)
    )


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Route caches go to a folder of the test session, never the user's."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("COSIM_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
        yield
