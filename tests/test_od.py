"""The OD distribution q over region pairs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cosim.demand.od import estimate_q


def test_hand_made_example() -> None:
    # Regions 0, 1, 2; trips 0->1 (x3), 1->0 (x1), 2->2 (x1), no smoothing.
    o = [0, 0, 0, 1, 2]
    d = [1, 1, 1, 0, 2]
    q = estimate_q(o, d, np.zeros(5), n_regions=3, begin_s=0, end_s=10, smoothing=0.0)
    expected = np.zeros((3, 3))
    expected[0, 1], expected[1, 0], expected[2, 2] = 3 / 5, 1 / 5, 1 / 5
    np.testing.assert_allclose(q.at(0.0), expected)


def test_smoothing_removes_zeros_and_keeps_the_sum() -> None:
    o, d = [0, 0, 0, 1, 2], [1, 1, 1, 0, 2]
    q = estimate_q(o, d, np.zeros(5), n_regions=3, begin_s=0, end_s=10, smoothing=0.5)
    assert q.q.sum() == pytest.approx(1.0)
    assert np.all(q.q > 0)
    # (3 + 0.5) / (5 + 9 * 0.5)
    assert q.at(0.0)[0, 1] == pytest.approx(3.5 / 9.5)


def test_time_slices() -> None:
    o, d = [0, 1, 1], [1, 0, 0]
    t = [10.0, 950.0, 1700.0]
    q = estimate_q(o, d, t, n_regions=2, begin_s=0, end_s=1800, slice_s=900, smoothing=0.0)
    assert q.q.shape == (2, 2, 2)
    np.testing.assert_allclose(q.q.sum(axis=(1, 2)), 1.0)
    assert q.at(100.0)[0, 1] == 1.0
    assert q.at(1000.0)[1, 0] == 1.0
    assert q.at(5000.0)[1, 0] == 1.0  # past the window: the last slice


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="region index"):
        estimate_q([0, 3], [1, 1], [0, 0], n_regions=3, begin_s=0, end_s=1)
    with pytest.raises(ValueError, match="same length"):
        estimate_q([0], [1, 1], [0], n_regions=3, begin_s=0, end_s=1)


def test_training_q_is_close_to_the_simulated_demand(style_graph, style_clusters) -> None:
    from cosim.config import load_config
    from cosim.demand.od import training_q
    from cosim.demand.synthetic import generate_trips
    from cosim.errors import ConfigError

    regions = (style_graph.midpoints_m[:, 0] // 2500).astype(int) * 4 + (
        style_graph.midpoints_m[:, 1] // 2500
    ).astype(int)
    regions = np.clip(regions, 0, 15)
    config = load_config(None, ["demand.trips_per_hour=20000"]).demand
    q = training_q(style_graph, style_clusters, config, regions, n_regions=16)
    simulated = generate_trips(style_graph, style_clusters, config)
    counts = np.zeros((16, 16))
    np.add.at(counts, (regions[simulated.origin], regions[simulated.destination]), 1)
    assert np.abs(q.at(config.begin_s) - counts / counts.sum()).sum() < 0.15
    with pytest.raises(ConfigError, match="training_seed"):
        same_seed = dataclasses.replace(config, training_seed=config.seed)
        training_q(style_graph, style_clusters, same_seed, regions, n_regions=16)
