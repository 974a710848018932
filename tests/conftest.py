"""Shared fixtures: small networks built with the real netconvert."""

from __future__ import annotations

import subprocess
import sys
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
