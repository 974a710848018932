"""tools/bench_scaling.py: epoch lines per fleet size, the growth fit and its figure, on the
imported Ann Arbor city network (real netconvert, HiGHS); the runs are left to the bench."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def test_demand_in_proportion_keeps_the_background() -> None:
    sys.path.insert(0, str(TOOLS))
    from bench_scaling import demand_sets

    from cosim.config import DemandConfig, load_config

    default = DemandConfig()
    for fleet in (250, 900, 8000):
        d = load_config(None, demand_sets(fleet)).demand
        background = d.trips_per_hour * (1 - d.mod_share)
        assert background == pytest.approx(default.trips_per_hour * (1 - default.mod_share))
        per_epoch = d.trips_per_hour * d.mod_share * 30 / 3600
        assert per_epoch == pytest.approx(40 * fleet / 900)


def test_epoch_lines_and_the_growth_fit(ann_arbor_city: Path, tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, str(TOOLS / "bench_scaling.py"), "--input",
         str(ann_arbor_city / "network.net.xml.gz"), "--sizes", "60,240", "--snapshots", "2",
         "--skip-runs", "--figures", str(tmp_path)],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    small, large, fit = (json.loads(x) for x in done.stdout.splitlines())
    assert (small["vehicles"], large["vehicles"]) == (60, 240)
    assert (small["new_requests"], large["new_requests"]) == (3, 11)
    for line in (small, large):
        assert line["links"] > 7000 and line["snapshots"] == 2
        assert 0 < line["median_s"] <= line["p95_s"] and line["peak_rss_mb"] > 0
        assert line["assigned_mean"] <= line["pool_mean"]
    # Two sizes: the fit passes through both medians.
    expected = np.log(large["median_s"] / small["median_s"]) / np.log(4.0)
    assert fit["exponent"] == pytest.approx(expected, abs=1e-3)
    assert (tmp_path / "epoch_vs_fleet.png").stat().st_size > 10_000
