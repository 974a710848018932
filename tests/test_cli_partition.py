"""`cosim partition` end to end on a small network (the full-size run is a benchmark)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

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
    table = [line for line in result.stdout.splitlines() if line.startswith("| ")]
    # The defaults' medoid centres add the baselines given the same construction: 10 rows.
    assert table[0] == "|  | paper | ours |" and len(table) == 10
    k_row = next(line for line in table if line.startswith("| K (regions)"))
    assert f"| {summary['dpgmm']['n_clusters']} (" in k_row
    assert -1 <= summary["dpgmm"]["ari_regions_vs_locations"] <= 1


def test_coarsened_learned_partition_with_the_travel_time_rule(small_town: Path) -> None:
    """partition.coarsening = ess, learn_hyper and link_rule = travel_time together."""
    import numpy as np

    from cosim.config import load_config
    from cosim.partition.pipeline import _trip_ends, run_partition
    from cosim.paths import TravelTimeOracle

    settings = ["partition.dims=3", "partition.points=400", "partition.sweeps=6",
                "partition.sweep_links=40", "demand.trips_per_hour=2000",
                "partition.coarsening=ess", "partition.learn_hyper=true",
                "partition.link_rule=travel_time", "partition.init=single",
                "partition.centre=medoid"]  # fmt: skip
    config = load_config(None, settings)
    result = run_partition(config, network=small_town / "network.net.xml.gz", comparison_k=[5])
    dp = result.summary["dpgmm"]
    # The power from the trip ends' link counts, independently of the points' duplicates.
    links, _ = _trip_ends(config, result.graph)
    counts = np.bincount(links)
    assert dp["likelihood_power"] == pytest.approx(links.size / np.square(counts).sum())
    assert 0 < dp["likelihood_power"] < 1
    assert sum(dp["posterior_k"].values()) == pytest.approx(1.0)
    assert {int(k) for k in dp["posterior_k"]} <= {int(row["K"]) for row in dp["trace"]}
    assert {"alpha", "cov_shrink"} <= dp["trace"][-1].keys()
    assert dp["trace"][0]["K"] <= 3  # from one component: a sweep makes only a few
    # No link reaches another region's centre sooner than its own.
    to_centre = TravelTimeOracle(result.graph).to_links(result.centres)
    own = to_centre[result.link_region, np.arange(result.graph.n_links)]
    reachable = np.isfinite(to_centre).any(axis=0)
    assert np.all(own[reachable] <= to_centre.min(axis=0)[reachable])
    assert np.all(to_centre[np.arange(result.centres.size), result.centres] == 0)
    # Medoid centres sit on trip-end links, and the baselines were given the same steps.
    assert np.isin(result.centres, links).all() and dp["centre"] == "medoid"
    built = result.summary["comparison_same_construction"]
    assert {(r["method"], r["space"], r["k"]) for r in built} == {
        ("kmeans", "cartesian", dp["n_clusters"]), ("gmm", "mds", dp["n_clusters"])}
    assert all(r["mean_tt_to_center_s"] > 0 for r in built)
    from cosim.cli import _paper_table

    table = _paper_table(result.summary)
    assert len(table) == 10 and "given the same construction (centre medoid" in table[7]
    # The values from before these keys existed are left out of the run id (so runs made
    # then keep their ids); today's defaults are not.
    earlier = load_config(None, ["partition.coarsening=none", "partition.learn_hyper=false",
                                 "partition.link_rule=predictive", "partition.init=kmeans",
                                 "partition.centre=mean"])  # fmt: skip
    new_keys = {"coarsening", "learn_hyper", "link_rule", "init", "centre"}
    assert not new_keys & earlier.hashed_dict()["partition"].keys()
    assert new_keys <= load_config(None, []).hashed_dict()["partition"].keys()
    assert load_config(None, []).run_id() != earlier.run_id()
