"""The paper's partition comparison on the default scenario (Ann Arbor-style network)."""

from __future__ import annotations

import numpy as np

from cosim.config import load_config
from cosim.partition.pipeline import run_partition


def test_dpgmm_regions_beat_kmeans_and_cartesian_gmm_at_the_same_k() -> None:
    result = run_partition(load_config(), comparison_k=())
    rows = {(row["method"], row["space"]): row for row in result.comparison}
    k = result.summary["dpgmm"]["n_clusters"]
    assert {row["k"] for row in result.comparison} == {k}
    dpgmm = rows["dpgmm", "mds"]
    kmeans = rows["kmeans", "cartesian"]
    # Issue 13's targets against the baselines as the paper ran them: at least 10% below
    # k-means at the same K, no worse than EM-GMM in the MDS space, a smaller per-cluster
    # std than k-means'. (Given the same construction, k-means' groups do better:
    # docs/partition.md; that comparison is reported, not asserted.)
    assert dpgmm["mean_tt_to_center_s"] <= 0.9 * kmeans["mean_tt_to_center_s"]
    assert dpgmm["mean_tt_to_center_s"] <= rows["gmm", "mds"]["mean_tt_to_center_s"]
    assert dpgmm["std_cluster_tt_s"] < kmeans["std_cluster_tt_s"]
    gmm_cartesian = rows["gmm", "cartesian"]
    if gmm_cartesian["status"] == "ok":
        assert dpgmm["mean_tt_to_center_s"] < gmm_cartesian["mean_tt_to_center_s"]
    assert result.summary["comparison_same_construction"]
    # Every link has a region, every region a centre inside it, and MAPE meets the paper's 5%.
    assert np.array_equal(np.unique(result.link_region), np.arange(k))
    assert np.array_equal(result.link_region[result.centres], np.arange(k))
    assert result.summary["mds"]["mape"] <= 0.05
