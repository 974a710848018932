"""Link times ahead: the forecast by hand, the reference runs behind the profile modes,
and an oracle run on the test town with the real SUMO."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cosim.forecast import (
    ANOMALY_TAU_S,
    TRAINING_SEED_OFFSET,
    forecast_profile,
    forecast_s,
    load_profile,
    profile_path,
    reference_config,
)
from cosim.graph import load_link_graph
from cosim.ruler import LinkTimeProfile
from cosim.supervisor import run_supervised
from tests.test_cosim import town_config


def test_forecast_fades_the_live_anomaly_into_the_profile() -> None:
    profile = LinkTimeProfile(0.0, 60.0, np.array([[10.0, 10.0, 40.0], [20.0, 20.0, 20.0]]))
    live = np.array([30.0, 20.0])  # link 0 three times its profile now, link 1 on it
    now = forecast_s(live, profile, 30.0, 0.0)
    assert now.tolist() == [30.0, 20.0]  # no horizon: the live reading
    ahead = forecast_s(live, profile, 30.0, 100.0)  # t + h = 130 s: bin 2
    w = np.exp(-100.0 / ANOMALY_TAU_S)
    assert ahead[0] == pytest.approx(40.0 * 3.0**w) and ahead[1] == pytest.approx(20.0)
    far = forecast_s(live, profile, 30.0, 1e5)
    assert far.tolist() == pytest.approx([40.0, 20.0])  # far ahead: the profile


def test_forecast_profile_holds_the_forecast_for_each_bin() -> None:
    """Every bin of the forecast profile is the forecast at its middle's horizon, up to
    the cap; bins already begun take the live reading, bins beyond the cap hold on."""
    times = np.array([[10.0, 10.0, 40.0, 30.0, 20.0, 60.0, 50.0],
                      [20.0, 25.0, 20.0, 20.0, 20.0, 20.0, 90.0]])  # fmt: skip
    profile = LinkTimeProfile(0.0, 60.0, times)
    live = np.array([30.0, 20.0])
    ahead = forecast_profile(live, profile, 30.0, max_horizon_s=200.0)
    assert ahead.t0_s == 0.0 and ahead.bin_s == 60.0
    assert ahead.times_s[:, 0].tolist() == [30.0, 20.0]
    for k, mid in ((1, 90.0), (2, 150.0), (3, 210.0)):
        np.testing.assert_allclose(ahead.times_s[:, k], forecast_s(live, profile, 30.0, mid - 30.0))
    for k in (4, 5, 6):  # t + 200 s = 230 s, in bin 3
        np.testing.assert_allclose(ahead.times_s[:, k], forecast_s(live, profile, 30.0, 200.0))


def test_reference_runs(small_town: Path) -> None:
    config = town_config(small_town, **{"dispatch.travel_times": "predictive", "sim.seed": 3})
    ref = reference_config(config)
    assert ref.dispatch.travel_times == "dynamic" and ref.sim.seed == 3 + TRAINING_SEED_OFFSET
    oracle = town_config(small_town, **{"dispatch.travel_times": "oracle", "sim.seed": 3})
    assert reference_config(oracle).sim.seed == 3
    assert profile_path(config) != profile_path(oracle)


def test_an_oracle_run_plans_on_its_reference_runs_link_times(
    small_town: Path, tmp_path: Path
) -> None:
    """The reference run (dynamic, same seed) runs first and is cached; the oracle run
    then plans on the link times it realized, and a second oracle run reuses it."""
    config = town_config(small_town, **{"dispatch.travel_times": "oracle", "sim.duration_s": 300,
                                        "sim.drain_s": 300})  # fmt: skip
    assert not profile_path(config).exists()
    outcome = run_supervised(config, tmp_path / "a", progress=False)
    assert outcome.exit_status == 0, outcome.message
    path = profile_path(config)
    assert path.exists() and (path.parent / "run" / "summary.json").exists()
    reference = json.loads((path.parent / "run" / "summary.json").read_text())
    assert reference["travel_times"] == "dynamic" and reference["seed"] == config.sim.seed
    summary = outcome.summary
    assert summary["travel_times"] == "oracle" and summary["status"] == "complete"
    graph = load_link_graph(small_town / "network.net.xml.gz")
    profile = load_profile(path, graph)
    assert profile.times_s.shape[0] == graph.n_links
    assert np.all(profile.times_s >= graph.link_time_s(meso=True)[:, None] - 1e-9)
    stamp = path.stat().st_mtime_ns
    again = run_supervised(config, tmp_path / "b", progress=False)
    assert again.exit_status == 0 and path.stat().st_mtime_ns == stamp  # cached


def test_a_predictive_run_learns_from_another_seed(small_town: Path, tmp_path: Path) -> None:
    config = town_config(small_town, **{"dispatch.travel_times": "predictive",
                                        "sim.duration_s": 300, "sim.drain_s": 300})  # fmt: skip
    outcome = run_supervised(config, tmp_path, progress=False)
    assert outcome.exit_status == 0, outcome.message
    training = json.loads((profile_path(config).parent / "run" / "summary.json").read_text())
    assert training["seed"] == config.sim.seed + TRAINING_SEED_OFFSET
    assert training["travel_times"] == "dynamic"
    assert outcome.summary["travel_times"] == "predictive"
    assert outcome.summary["requests_unfinished"] == 0 or outcome.summary["drain_simulated_s"] > 0
