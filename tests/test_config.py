"""Configuration: defaults, TOML and --set, validation with clear messages, run ids."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.config import dumps, load_config
from cosim.errors import ConfigError
from tests.conftest import run_cli


def test_defaults_are_the_default_scenario() -> None:
    c = load_config()
    assert c.fleet.size == 900 and c.fleet.capacity == 4
    assert (
        c.dispatch.epoch_s == 30 and c.dispatch.max_wait_s == 120 and c.dispatch.max_delay_s == 240
    )
    assert c.demand.mod_share == 0.04 and c.sim.duration_s == 1800
    # 4% of the hour's trips, per 30 s epoch: the paper's 35-40 new requests.
    per_epoch = c.demand.trips_per_hour * c.demand.mod_share / 120
    assert 35 <= per_epoch <= 40


def test_file_then_overrides(tmp_path: Path) -> None:
    path = tmp_path / "study.toml"
    path.write_text('[demand]\nseed = 5\n[dispatch]\npolicy = "reactive"\n')
    c = load_config(path, ["demand.seed=7", "dispatch.policy=sumo:greedyShared", "fleet.size=10"])
    assert c.demand.seed == 7 and c.fleet.size == 10
    assert c.dispatch.policy == "sumo:greedyShared"


def test_dump_round_trip(tmp_path: Path) -> None:
    c = load_config(
        None, ["demand.seed=3", "traffic.background_scale=0.5", "network.path=x y/é.net.xml"]
    )
    path = tmp_path / "config.toml"
    path.write_text(dumps(c))
    again = load_config(path)
    assert again == c
    assert again.run_id() == c.run_id()
    assert load_config(None, ["demand.seed=4"]).run_id() != c.run_id()


def test_keys_added_later_keep_the_run_ids_of_earlier_results() -> None:
    """A key added later hashes as before while it holds the value runs had before it
    existed: these ids are those of congestion-study rows committed before
    traffic.routing_algorithm was added (results/reference/congestion/sweep.csv)."""
    committed = {
        "27bc9c450719": ["traffic.background_scale=0.0", "dispatch.policy=reactive",
                         "dispatch.travel_times=dynamic", "sim.seed=0", "demand.seed=0"],
        "afb25f379f0c": ["traffic.background_scale=0.0", "dispatch.policy=reactive",
                         "dispatch.travel_times=static", "sim.seed=0", "demand.seed=0"],
    }  # fmt: skip
    # The study pins the partition and SUMO's link weights it ran with
    # (studies/congestion.toml).
    earlier = ["partition.coarsening=none", "partition.learn_hyper=false",
                         "partition.link_rule=predictive", "partition.init=kmeans",
                         "partition.centre=mean", "partition.split_merge=150",
                         "partition.background=keep", "traffic.sumo_weights=adapted"]  # fmt: skip
    for run_id, sets in committed.items():
        sets = [*sets, *earlier]
        assert load_config(None, sets).run_id() == run_id
        astar = load_config(None, [*sets, "traffic.routing_algorithm=astar"])
        assert astar.run_id() != run_id
        dijkstra = load_config(None, [*sets, "traffic.routing_algorithm=dijkstra"])
        assert dijkstra.run_id() == run_id  # what "auto" is on adapted weights
        free_flow = load_config(None, [*sets, "traffic.sumo_weights=free_flow"])
        assert free_flow.run_id() != run_id
        fewer = load_config(None, [*sets, "partition.split_merge=50"])
        assert fewer.run_id() != run_id
        dropped = load_config(None, [*sets, "partition.background=drop"])
        assert dropped.run_id() != run_id


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("demand.nonsense=1", "unknown key demand.nonsense"),
        ("nosuch.key=1", "unknown section 'nosuch'"),
        ("fleet.size=many", "fleet.size must be a number"),
        ("fleet.size=2.5", "fleet.size must be a whole number"),
        ("fleet.size=0", "fleet.size must be positive"),
        ("demand.mod_share=1.5", "demand.mod_share must be between 0 and 1"),
        ("traffic.background_scale=-1", "must not be negative"),
        ("dispatch.travel_times=sometimes", "must be one of dynamic, static"),
        ("traffic.routing_algorithm=bfs", "must be one of auto, dijkstra, astar, CH, CCH"),
        ("traffic.sumo_weights=live", "must be one of auto, adapted, free_flow"),
        ("demand.strict=yes", "must be true or false"),
        ("demand.seed=-1", "must not be negative"),
        ("fleet.size=1" + "0" * 400, "too large|sensible size"),
        ("traffic.speed_smoothing=0", "above 0 and at most 1"),
        ("dispatch.policy=magic", "must be one of"),
        ("demandseed=3", "expected SECTION.KEY=VALUE"),
    ],
)
def test_bad_values(override: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_config(None, [override])


def test_sumo_routes_our_taxis_at_free_flow_and_its_own_dispatchers_as_before() -> None:
    assert load_config(None, []).sumo_routing() == ("free_flow", "CCH")
    sumo = load_config(None, ["dispatch.policy=sumo:greedyShared"])
    assert sumo.sumo_routing() == ("adapted", "dijkstra")
    pinned = ["dispatch.policy=sumo:greedyShared", "traffic.sumo_weights=adapted",
              "traffic.routing_algorithm=dijkstra"]  # fmt: skip
    assert load_config(None, pinned).run_id() == sumo.run_id()
    assert load_config(None, ["traffic.routing_algorithm=CH"]).sumo_routing() == (
        "free_flow", "CH")  # fmt: skip
    with pytest.raises(ConfigError, match=r"CH needs traffic\.sumo_weights = free_flow"):
        load_config(None, ["traffic.sumo_weights=adapted", "traffic.routing_algorithm=CH"])


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[demand\nseed = 1\n")
    with pytest.raises(ConfigError, match=f"{broken}: not valid TOML"):
        load_config(broken)
    typo = tmp_path / "typo.toml"
    typo.write_text("[fleet]\nsize = 10\nsizes = 3\n")
    with pytest.raises(ConfigError, match=f"{typo}: unknown key fleet.sizes"):
        load_config(typo, ["fleet.size=5"])


def test_cli_unknown_key_is_one_line(tmp_path: Path) -> None:
    result = run_cli("demand", "--set", "demand.colour=red", "--out", tmp_path)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "cosim demand: error: --set: unknown key demand.colour"
    ]


def test_paths_are_relative_to_where_they_were_set(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    study = tmp_path / "study"
    study.mkdir()
    (study / "mine.csv").write_text("t_request_s,origin,destination\n")
    (study / "c.toml").write_text('[demand]\nsource = "mine.csv"\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "other.csv").write_text("")
    monkeypatch.chdir(elsewhere)
    assert load_config(study / "c.toml").demand.source == str(study / "mine.csv")
    c = load_config(study / "c.toml", ["demand.source=other.csv"])
    assert c.demand.source == str(elsewhere / "other.csv")
    # The dump holds absolute paths, so it re-runs from any folder.
    dumped = tmp_path / "dumped.toml"
    dumped.write_text(dumps(c))
    monkeypatch.chdir(tmp_path)
    assert load_config(dumped).demand.source == str(elsewhere / "other.csv")
    # The bundled network resolves from anywhere.
    assert (load_config().resolve("networks/annarbor") / "network.net.xml.gz").exists()


def test_the_training_seed_follows_the_demand_seed() -> None:
    """By default q's training sample is the draw after the simulated one; set, it stays."""
    assert load_config(None, []).demand.training_seed == 2  # the default scenario's
    assert load_config(None, ["demand.seed=2"]).demand.training_seed == 3
    assert load_config(None, ["demand.seed=2", "demand.training_seed=7"]).demand.training_seed == 7
    with pytest.raises(ConfigError, match="training_seed must differ"):
        load_config(None, ["demand.seed=4", "demand.training_seed=4", "dispatch.policy=dpgmm"])
    config = load_config(None, ["demand.seed=4", "demand.training_seed=4",
                                "dispatch.policy=reactive"])  # fmt: skip
    assert config.demand.training_seed == 4  # reactive never draws the sample
