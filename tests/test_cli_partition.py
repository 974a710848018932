"""`cosim partition` end to end on a small network (the full-size run is a benchmark)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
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
    # The defaults' medoid centres add the baselines given the same construction, and
    # the default two chains their agreement on K: 11 rows.
    assert table[0] == "|  | paper | ours |" and len(table) == 11
    chains = summary["dpgmm"]["chains"]
    assert len(chains) == 2 and chains[0]["components"] == summary["dpgmm"]["components"]
    assert any(line.startswith("| components at the last sweep over 2 chains") for line in table)
    k_row = next(line for line in table if line.startswith("| K (regions)"))
    assert f"| {summary['dpgmm']['n_clusters']} (" in k_row
    # The small town has no named locations, so there is nothing to score the regions on.
    assert summary["dpgmm"]["ari_regions_vs_locations"] is None
    assert table[-1] == ("| ARI of the regions against the demand's locations | - | "
                         "- (fewer than two named locations) |")


def test_the_ari_needs_two_locations_to_tell_apart() -> None:
    from cosim.partition.pipeline import _ari

    assert _ari(np.array(["a", "a", "a"]), np.array([0, 1, 2])) is None
    assert _ari(np.array(["a", "a", "b", "b"]), np.array([5, 5, 3, 3])) == 1.0
    # Every point alone: no pair that belongs together is kept, and the index is 0.
    assert _ari(np.array(["a", "a", "b", "b"]), np.array([0, 1, 2, 3])) == 0.0


def test_coarsened_learned_partition_with_the_travel_time_rule(small_town: Path) -> None:
    """partition.coarsening = ess, learn_hyper and link_rule = travel_time together."""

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
    # A broad component left out is said in the K row, and only then.
    left_out = {**result.summary, "dpgmm": {**dp, "background_components": 2}}
    k_rows = [next(r for r in _paper_table(s) if r.startswith("| K (regions)"))
              for s in (result.summary, left_out)]  # fmt: skip
    assert "left out" not in k_rows[0] and "2 broader than all trip ends, left out" in k_rows[1]
    # The values from before these keys existed are left out of the run id (so runs made
    # then keep their ids); today's defaults are not.
    earlier = load_config(None, ["partition.coarsening=none", "partition.learn_hyper=false",
                                 "partition.link_rule=predictive", "partition.init=kmeans",
                                 "partition.centre=mean"])  # fmt: skip
    new_keys = {"coarsening", "learn_hyper", "link_rule", "init", "centre"}
    assert not new_keys & earlier.hashed_dict()["partition"].keys()
    assert new_keys <= load_config(None, []).hashed_dict()["partition"].keys()
    assert load_config(None, []).run_id() != earlier.run_id()


def test_more_chains_are_the_chains_their_seeds_make(small_town: Path) -> None:
    """`chains` = 3: the first chain is the one `partition.seed` runs and makes the
    regions; the others, run in worker processes, report what the same fit in this
    process reports from their seeds."""
    from cosim.config import load_config
    from cosim.errors import ConfigError
    from cosim.partition.pipeline import (
        _chain_report,
        _fit_dpgmm,
        _trip_ends,
        chain_seeds,
        run_partition,
    )

    config = load_config(None, ["partition.dims=3", "partition.points=400", "partition.sweeps=4",
                                "partition.sweep_links=40", "demand.trips_per_hour=2000",
                                "partition.seed=5"])  # fmt: skip
    net = small_town / "network.net.xml.gz"
    one = run_partition(config, network=net, comparison_k=[])
    three = run_partition(config, network=net, comparison_k=[], chains=3)
    chains = three.summary["dpgmm"]["chains"]
    seeds = [c["seed"] for c in chains]
    assert seeds == chain_seeds(5, 3) and seeds[0] == 5 and len(set(seeds)) == 3
    assert chain_seeds(6, 3)[1:] != seeds[1:]  # another partition seed, other chains
    # The regions and the first chain do not depend on how many chains ran.
    assert (three.link_region == one.link_region).all()
    assert chains[0] == one.summary["dpgmm"]["chains"][0]
    # Each other chain as this process fits it from its seed.
    part = config.partition
    links, _ = _trip_ends(config, three.graph)
    points = _points(config, net, links)
    for report in chains[1:]:
        model = _fit_dpgmm(part, points, seed=report["seed"])
        assert report == _chain_report(model, report["seed"], part.min_region_points)
    assert all(sum(c["posterior_k"].values()) == pytest.approx(1.0) for c in chains)
    assert all(c["large_components"] <= c["components"] for c in chains)
    with pytest.raises(ConfigError, match="at least one chain"):
        run_partition(config, network=net, comparison_k=[], chains=0)


def _points(config: Any, net: Path, links: Any) -> Any:
    """The trip ends' MDS coordinates, as `run_partition` fits them (from its cache)."""
    from cosim._io import cache_dir, file_digest
    from cosim.demand.build import load_network
    from cosim.partition.pipeline import _distances, _embedding

    graph = load_network(net)
    key = file_digest(net)
    cache = cache_dir() / "partition"
    return _embedding(_distances(graph, net, key, cache), key, cache, config.partition)[links]
