"""`cosim demand` as a user runs it: the default scenario, and a CSV of their own."""

from __future__ import annotations

import csv
import json
import tomllib
from pathlib import Path

import pytest

from cosim.config import load_config
from tests.conftest import run_cli

DEMAND_KEYS = {"trips", "requests", "requests_per_epoch_mean", "background_vehicles"}


@pytest.fixture(scope="module")
def default_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demand")
    result = run_cli("demand", "--out", out)
    assert result.returncode == 0, result.stderr
    return out


def test_default_scenario_files(default_run: Path) -> None:
    summary = json.loads((default_run / "demand.json").read_text())
    assert summary.keys() >= DEMAND_KEYS
    assert 35 <= summary["requests_per_epoch_mean"] <= 40
    assert summary["trips"] == 112_500
    assert summary["background_vehicles"] > 10_000
    with open(default_run / "requests.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == summary["requests"]
    assert (default_run / "background.rou.xml.gz").stat().st_size > 100_000
    assert (default_run / "demand.png").read_bytes()[:4] == b"\x89PNG"
    # config.toml re-runs the same scenario.
    again = load_config(default_run / "config.toml")
    assert again.run_id() == load_config().run_id()
    assert tomllib.loads((default_run / "config.toml").read_text())["demand"]["seed"] == 1


def test_users_own_requests(default_run: Path, tmp_path: Path) -> None:
    with open(default_run / "requests.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))[:40]
    mine = tmp_path / "mine.csv"
    with open(mine, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["t_request_s", "origin", "destination"])
        for row in rows:
            writer.writerow([row["t_request_s"], row["origin"], row["destination"]])
        writer.writerow(["61300", "no_such_link", rows[0]["destination"]])
    out = tmp_path / "out"
    result = run_cli(
        "demand",
        "--set",
        f"demand.source={mine}",
        "--set",
        "demand.trips_per_hour=5000",
        "--out",
        out,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "demand.json").read_text())
    assert summary["requests"] == 40
    assert summary["requests_skipped"] == 1
    assert summary["skipped_rows"] == [{"line": 42, "reason": "unknown link 'no_such_link'"}]
    assert "skipped 1 of 41 request rows" in result.stdout
