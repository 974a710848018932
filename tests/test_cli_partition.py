"""`cosim partition` end to end on a small network (the full-size run is a benchmark)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from tests.conftest import run_cli

PARTITION_KEYS = {"n_links", "mds", "dpgmm", "comparison"}


def test_partition_of_the_small_town(small_town: Path, tmp_path: Path) -> None:
    out = tmp_path / "part"
    result = run_cli(
        "partition", "--network", small_town, "--out", out,
        "--set", "partition.dims=3", "--set", "partition.points=400", "--set", "partition.sweeps=5",
        "--set", "partition.sweep_links=40", "--set", "demand.trips_per_hour=2000",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "partition.json").read_text())
    assert summary.keys() >= PARTITION_KEYS
    assert summary["mds"].keys() >= {"p", "dims", "mape", "per_dims"}
    assert summary["dpgmm"].keys() >= {"n_clusters", "sweeps", "seconds"}
    assert summary["mds"]["dims"] == 3 and 0 <= summary["mds"]["mape"] < 1
    assert [row["dims"] for row in summary["mds"]["per_dims"]] == sorted(
        row["dims"] for row in summary["mds"]["per_dims"]
    )
    methods = {(row["method"], row["space"]) for row in summary["comparison"]}
    assert methods == {
        ("dpgmm", "mds"),
        ("gmm", "mds"),
        ("kmeans", "cartesian"),
        ("gmm", "cartesian"),
    }
    with open(out / "regions.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == summary["n_links"]
    assert {int(r["region"]) for r in rows} == set(range(summary["dpgmm"]["n_clusters"]))
    for name in ("mape_vs_dims", "partition_map", "tt_to_centre_vs_k", "cluster_tt_hist"):
        assert (out / "figures" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    assert "DPGMM: K =" in result.stdout
