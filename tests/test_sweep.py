"""Sweeps: the sweep file's expansion and its errors, the intervals and groups of the
report, and a real sweep on the test town (SUMO, on a local Dask cluster)."""

from __future__ import annotations

import csv
import json
import math
import shutil
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats

from cosim.config import dumps, load_config
from cosim.errors import ConfigError
from cosim.report import estimate, group_runs, sweep_series, sweep_table
from cosim.sweep import load_sweep
from tests.conftest import run_cli


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_expansion_product_zip_seeds_and_groups(tmp_path: Path) -> None:
    base = _write(tmp_path / "base.toml", "[fleet]\nsize = 50\n")
    sweep = load_sweep(_write(tmp_path / "s.toml", """
base = "base.toml"
set = { "dispatch.w_r" = 0.5 }
seeds = [0, 1, 2]
product = { "traffic.background_scale" = [0, 1.0], dispatch = { policy = ["reactive", "dpgmm"] } }
zip = { "fleet.capacity" = [2, 4], "dispatch.max_wait_s" = [180, 300] }

[[group]]
name = "ours"

[[group]]
name = "greedy"
set = { "dispatch.policy" = "sumo:greedyShared" }
product = { "traffic.background_scale" = [1.0] }
zip = {}
seeds = { "sim.seed" = [0, 1] }
"""))
    ours = [r for r in sweep.runs if r.group == "ours"]
    greedy = [r for r in sweep.runs if r.group == "greedy"]
    assert len(ours) == 2 * 2 * 2 * 3 and len(greedy) == 2
    assert sweep.varied == ["traffic.background_scale", "dispatch.policy", "fleet.capacity",
                            "dispatch.max_wait_s", "sim.seed", "demand.seed"]  # fmt: skip
    for r in ours:
        c = r.config
        assert c.fleet.size == 50 and c.dispatch.w_r == 0.5  # the base, then the fixed set
        assert c.sim.seed == c.demand.seed == r.varied["sim.seed"]  # a list: together
        assert (c.fleet.capacity, c.dispatch.max_wait_s) in {(2, 180.0), (4, 300.0)}
    default_demand_seed = load_config(base).demand.seed
    for r in greedy:  # a table of seeds: only the keys it names
        assert r.config.dispatch.policy == "sumo:greedyShared"
        assert r.config.demand.seed == default_demand_seed and "demand.seed" not in r.varied
    assert len({r.run_id for r in sweep.runs}) == len(sweep.runs)
    # What a task is sent reads back to the same run.
    for r in sweep.runs[:3]:
        config = load_config(_write(tmp_path / "back.toml", dumps(r.config)))
        assert config.run_id() == r.run_id


def test_the_readmes_sweep_file_reads(tmp_path: Path) -> None:
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    text = readme.split("## Sweeps", 1)[1].split("```toml", 1)[1].split("```", 1)[0]
    _write(tmp_path / "my_scenario.toml", "[fleet]\nsize = 50\n")
    sweep = load_sweep(_write(tmp_path / "study.toml", text))
    assert len(sweep.runs) == 3 * 2 * 2 * 5 + 1
    greedy = [r for r in sweep.runs if r.group == "greedyShared"]
    assert len(greedy) == 1 and greedy[0].config.dispatch.w_r == 0.5
    assert greedy[0].config.fleet.size == 50  # zip = {} replaced the zip above


def test_the_congestion_study_covers_what_it_compares() -> None:
    """studies/congestion.toml: every mode of both policies at five levels over five
    seeds, and greedyShared at three levels beside ours on its own request window."""
    from cosim.config import _CHOICES

    root = Path(__file__).resolve().parents[1]
    sweep = load_sweep(root / "studies" / "congestion.toml")
    ours = [r for r in sweep.runs if r.group == "ours"]
    cells = {(r.config.traffic.background_scale, r.config.dispatch.policy,
              r.config.dispatch.travel_times) for r in ours}  # fmt: skip
    modes = _CHOICES["dispatch", "travel_times"]
    assert len(cells) == 5 * 2 * len(modes) and len(ours) == 5 * len(cells)
    peer = [r for r in sweep.runs if r.group == "greedyShared"]
    levels = {r.config.traffic.background_scale for r in peer}
    assert len(levels) >= 3 and all(r.config.dispatch.policy == "sumo:greedyShared"
                                    for r in peer)  # fmt: skip
    short = [r for r in sweep.runs if r.group == "ours_short"]
    assert {r.config.traffic.background_scale for r in short} == levels
    assert {r.config.sim.duration_s for r in short} == {r.config.sim.duration_s for r in peer}
    assert len({r.config.sim.seed for r in short}) >= 5


def test_a_run_asked_for_twice_runs_once(tmp_path: Path) -> None:
    sweep = load_sweep(_write(tmp_path / "s.toml", """
[[group]]
product = { "fleet.size" = [10, 20] }
[[group]]
product = { "fleet.size" = [20, 30] }
"""))
    assert [r.config.fleet.size for r in sweep.runs] == [10, 20, 30]
    assert [r.groups for r in sweep.runs] == [("group1",), ("group1", "group2"), ("group2",)]


def test_a_group_of_shared_runs_only_is_still_a_group(tmp_path: Path) -> None:
    """--group names groups as the file does, though every run of one was asked for
    first by another; an unknown name fails before anything runs."""
    from cosim.sweep import run_sweep

    sweep = load_sweep(_write(tmp_path / "s.toml", """
[[group]]
name = "a"
product = { "fleet.size" = [10, 20] }
[[group]]
name = "b"
product = { "fleet.size" = [20] }
"""))
    assert [r.group for r in sweep.runs] == ["a", "a"]
    with pytest.raises(ConfigError, match=r"no such group \(its groups: a, b\)"):
        run_sweep(sweep, tmp_path / "out", groups=["c"], progress=False)
    with pytest.raises(TypeError):
        run_sweep(sweep, tmp_path / "out", groups="b", progress=False)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("text", "fragments"), [
    ("product = { \"fleet.colour\" = [1] }", ("fleet.colour",)),
    ("product = { \"fleet.size\" = [-3] }", ("fleet.size",)),
    ("product = { \"fleet.size\" = 3 }", ("fleet.size", "non-empty list")),
    ("zip = { \"fleet.size\" = [1, 2], \"fleet.capacity\" = [2] }", ("zip", "length")),
    ("seeds = [0, -1]", ("seeds",)),
    ("seeds = { \"partition.seed\" = [1] }", ("partition.seed",)),
    ("colour = 3", ("colour",)),
    ("base = \"nowhere.toml\"", ("nowhere.toml",)),
    ("set = { \"fleet.size\" = 4 }\nproduct = { \"fleet.size\" = [1] }", ("fleet.size",)),
    ("product = [", ("not valid TOML",)),
])  # fmt: skip
def test_bad_sweep_files_fail_in_one_line(
    tmp_path: Path, text: str, fragments: tuple[str, ...]
) -> None:
    path = _write(tmp_path / "bad.toml", text + "\n")
    with pytest.raises(ConfigError) as caught:
        load_sweep(path)
    assert str(path) in str(caught.value) and all(f in str(caught.value) for f in fragments)
    result = run_cli("sweep", "-c", path, "--out", tmp_path / "out")
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "Traceback" not in result.stderr and not (tmp_path / "out").exists()


def test_estimate_matches_scipys_t_interval() -> None:
    rng = np.random.default_rng(3)
    for n in (2, 5, 12):
        x = rng.normal(0.9, 0.05, n)
        lo, hi = stats.t.interval(0.95, n - 1, loc=x.mean(), scale=stats.sem(x))
        e = estimate(list(x))
        assert e.n == n and e.mean == pytest.approx(x.mean())
        assert e.mean - e.half_width == pytest.approx(lo)
        assert e.mean + e.half_width == pytest.approx(hi)
    one = estimate([0.5, math.nan])
    assert one.n == 1 and one.mean == 0.5 and math.isnan(one.half_width)
    assert estimate([]).n == 0


def test_runs_group_by_setting_and_are_named_by_what_differs() -> None:
    def config(policy: str, mode: str, seed: int, w_r: float = 1.0) -> dict[str, object]:
        return {"dispatch.policy": policy, "dispatch.travel_times": mode, "sim.seed": seed,
                "demand.seed": 0, "dispatch.w_r": w_r, "fleet.size": 900}  # fmt: skip

    configs = [config("dpgmm", "dynamic", s) for s in range(5)]
    configs += [config("dpgmm", "static", s) for s in range(5)]
    configs += [config("dpgmm", "dynamic", 0, w_r=5.0)]
    groups, labels = group_runs(configs)
    assert groups == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9], [10]]
    assert labels[0] == "dpgmm/dynamic w_r=1.0 n=5" and labels[1] == "dpgmm/static w_r=1.0 n=5"
    assert labels[2] == "dpgmm/dynamic w_r=5.0 seed=0"
    # Only seeds differ: one group, named by its policy and mode.
    groups, labels = group_runs([config("reactive", "dynamic", s) for s in range(3)])
    assert groups == [[0, 1, 2]] and labels == ["reactive/dynamic n=3"]
    _, labels = group_runs([config("sumo:greedyShared", "predictive", 0),
                            config("reactive", "predictive", 0)])  # fmt: skip
    assert labels == ["sumo:greedyShared", "reactive/predictive"]


def test_sweep_series_pool_seeds_per_line() -> None:
    rows = [{"status": "complete", "traffic.background_scale": str(level), "policy": policy,
             "dispatch.travel_times": mode, "sim.seed": str(seed), "ontime_rate": str(v)}
            for level, policy, mode, seed, v in [
                (0, "dpgmm", "dynamic", 0, 0.9), (0, "dpgmm", "dynamic", 1, 0.8),
                (1, "dpgmm", "dynamic", 0, 0.7), (1, "dpgmm", "dynamic", 1, 0.6),
                (0, "dpgmm", "static", 0, 0.5),
            ]]  # fmt: skip
    rows.append({**rows[0], "status": "crashed", "ontime_rate": "0.0"})  # left out
    # SUMO's own dispatcher plans on none of our modes: its line is named by it alone.
    rows.append({**rows[0], "policy": "sumo:greedyShared", "dispatch.travel_times": "predictive"})
    varied = ["traffic.background_scale", "dispatch.travel_times", "sim.seed"]
    x_key, lines = sweep_series(rows, varied, "ontime_rate")
    assert x_key == "traffic.background_scale"
    by = {line.label: line for line in lines}
    assert set(by) == {"dpgmm dynamic", "dpgmm static", "sumo:greedyShared"}
    assert by["dpgmm dynamic"].x == [0.0, 1.0]
    assert [e.mean for e in by["dpgmm dynamic"].y] == pytest.approx([0.85, 0.65])
    assert [e.n for e in by["dpgmm static"].y] == [1]


def test_sweep_table_cells_are_the_seeds_mean_and_t_interval() -> None:
    values = {(0, "dynamic"): [0.91, 0.85, 0.88], (1, "dynamic"): [0.7, 0.6],
              (1, "static"): [0.5]}  # fmt: skip
    rows = [{"status": "complete", "traffic.background_scale": str(level), "policy": "dpgmm",
             "dispatch.travel_times": mode, "sim.seed": str(seed), "ontime_rate": str(v)}
            for (level, mode), vs in values.items() for seed, v in enumerate(vs)]  # fmt: skip
    varied = ["traffic.background_scale", "dispatch.travel_times", "sim.seed"]
    table = sweep_table(rows, varied, "ontime_rate", percent=True).splitlines()
    assert table[0] == "| background_scale | 0.0 | 1.0 |"
    cells = {line.split(" | ")[0].strip("| "): line.strip("|").split(" | ")[1:]
             for line in table[2:]}  # fmt: skip
    assert list(cells) == ["dpgmm dynamic", "dpgmm static"]
    x = np.array(values[(0, "dynamic")])
    half = stats.t.ppf(0.975, 2) * x.std(ddof=1) / np.sqrt(3)
    assert cells["dpgmm dynamic"][0].strip() == f"{100 * x.mean():.1f}% ± {100 * half:.1f} (n=3)"
    assert cells["dpgmm static"] == ["", "50.0% (n=1) "]


def _town_sweep(tmp_path: Path, town: Path) -> Path:
    empty = _write(tmp_path / "empty.csv", "t_request_s,origin,destination\n")
    return _write(tmp_path / "town.toml", f"""
[set]
"network.path" = "{town}"
"demand.trips_per_hour" = 6000
"demand.mod_share" = 0.02
"traffic.warmup_s" = 120
"fleet.size" = 4
"dispatch.policy" = "reactive"
"dispatch.travel_times" = "dynamic"
"sim.begin_s" = 61320
"sim.duration_s" = 300
"sim.drain_s" = 300

[[group]]
name = "good"
product = {{ "traffic.background_scale" = [0, 0.3] }}
seeds = {{ "sim.seed" = [1] }}

[[group]]
name = "bad"
set = {{ "demand.source" = "{empty}" }}
product = {{ "traffic.background_scale" = [0.3] }}
""")


def test_a_sweep_on_the_town_runs_resumes_and_reports(small_town: Path, tmp_path: Path) -> None:
    """Real runs on a local Dask cluster: the good ones complete, the bad one is a row with
    its error, a re-run only retries it, and the report draws every metric."""
    path = _town_sweep(tmp_path, small_town)
    out = tmp_path / "sweep"
    result = run_cli("sweep", "-c", path, "--out", out, "--workers", "2", timeout=900)
    assert result.returncode == 1, result.stderr  # one run failed
    with open(out / "sweep.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert [r["group"] for r in rows] == ["good", "good", "bad"]
    assert [r["status"] for r in rows] == ["complete", "complete", "failed"]
    assert rows[2]["sim.seed"] == "0"  # not varied in its group: the run's own seed
    bad = rows[2]
    assert bad["exit_status"] == "2" and "no request rows" in bad["error"]
    for r in rows[:2]:
        summary = json.loads((out / "runs" / r["run_id"] / "summary.json").read_text())
        assert float(r["ontime_rate"]) == pytest.approx(summary["ontime_rate"])
        assert int(r["requests_total"]) == summary["requests_total"] > 0
        assert r["sim.seed"] == "1"
    assert {r["traffic.background_scale"] for r in rows[:2]} == {"0.0", "0.3"}
    assert (out / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "figures" / "ontime_rate.png").exists()
    stamp = (out / "runs" / rows[0]["run_id"] / "summary.json").stat().st_mtime_ns
    again = run_cli("sweep", "-c", path, "--out", out, "--workers", "1", timeout=900)
    assert again.returncode == 1
    assert (out / "runs" / rows[0]["run_id"] / "summary.json").stat().st_mtime_ns == stamp
    assert "2 of 3 runs complete" in again.stdout
    # One group alone: the other's failed run is not retried, and does not fail this one.
    bad_log = out / "logs" / f"{rows[2]['run_id']}.log"
    log_stamp = bad_log.stat().st_mtime_ns
    good_only = run_cli("sweep", "-c", path, "--out", out, "--group", "good", timeout=900)
    assert good_only.returncode == 0, good_only.stderr
    assert "2 of 3 runs complete (good: 2 of 2)" in good_only.stdout
    assert bad_log.stat().st_mtime_ns == log_stamp
    with open(out / "sweep.csv", newline="") as stream:
        kept_bad = list(csv.DictReader(stream))[2]
    assert (kept_bad["status"], kept_bad["error"]) == ("failed", bad["error"])
    retried = run_cli("sweep", "-c", path, "--out", out, "--group", "bad", timeout=900)
    assert retried.returncode == 1 and bad_log.stat().st_mtime_ns != log_stamp
    assert "failed=1" in retried.stderr
    # A good run to do again: the progress bar counts no failure of the other group.
    shutil.rmtree(out / "runs" / rows[0]["run_id"])
    table = (out / "sweep.csv").read_text(encoding="utf-8").splitlines()
    table[1] = table[1].replace(",complete,", ",pending,", 1)
    (out / "sweep.csv").write_text("\n".join(table) + "\n", encoding="utf-8")
    redone = run_cli("sweep", "-c", path, "--out", out, "--group", "good", timeout=900)
    assert redone.returncode == 0, redone.stderr
    assert "failed=0" in redone.stderr and "failed=1" not in redone.stderr
    with open(out / "sweep.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert [r["status"] for r in rows] == ["complete", "complete", "failed"]
    nosuch = run_cli("sweep", "-c", path, "--out", out, "--group", "nosuch")
    assert nosuch.returncode == 2 and "no such group (its groups: good, bad)" in nosuch.stderr
    (out / "sweep.png").unlink()
    report = run_cli("report", out)
    assert report.returncode == 0, report.stderr
    assert "2 complete, 1 not" in report.stdout and (out / "sweep.png").exists()
    table = (out / "table.md").read_text(encoding="utf-8")
    ontime = table.split("# service rate")[0]
    cells = [f"{100 * float(r['ontime_rate']):.1f}% (n=1)" for r in rows[:2]]
    assert f"| reactive | {cells[0]} | {cells[1]} |" in ontime
    # The runs as run folders: one column per background level, named by it.
    runs = run_cli("report", *(out / "runs" / r["run_id"] for r in rows[:2]), "--out", tmp_path)
    assert runs.returncode == 0, runs.stderr
    assert "reactive/dynamic background_scale=0.0" in runs.stdout
    assert "background_scale=0.3" in runs.stdout
    # A study carried elsewhere keeps only its table: a complete row stands without its
    # run folder and is not run again.
    shutil.rmtree(out / "runs" / rows[0]["run_id"])
    kept = run_cli("sweep", "-c", path, "--out", out, "--workers", "1", timeout=900)
    assert kept.returncode == 1 and "2 of 3 runs complete" in kept.stdout
    assert not (out / "runs" / rows[0]["run_id"]).exists()
    with open(out / "sweep.csv", newline="") as stream:
        after = list(csv.DictReader(stream))
    assert [r["status"] for r in after] == ["complete", "complete", "failed"]
    assert after[0]["ontime_rate"] == rows[0]["ontime_rate"]
    assert after[0]["traffic.background_scale"] == rows[0]["traffic.background_scale"]
    # Another sweep asking for the same runs takes them from this one (one from its
    # table, one from its run folder) and runs nothing.
    good = _write(tmp_path / "good.toml", path.read_text().split('name = "bad"')[0]
                  .rsplit("[[group]]", 1)[0])  # fmt: skip
    other = tmp_path / "other"
    reused = run_cli("sweep", "-c", good, "--out", other, "--reuse", out, "--workers", "1",
                     timeout=900)  # fmt: skip
    assert reused.returncode == 0, reused.stderr
    assert "2 of 2 runs complete" in reused.stdout and not (other / "runs").exists()
    with open(other / "sweep.csv", newline="") as stream:
        taken = list(csv.DictReader(stream))
    assert [r["ontime_rate"] for r in taken] == [r["ontime_rate"] for r in after[:2]]
    assert {r["reused_from"] for r in taken} == {str(out)}
    missing = run_cli("sweep", "-c", good, "--out", other, "--reuse", tmp_path / "nowhere")
    assert missing.returncode == 2 and "not a sweep's folder" in missing.stderr


def test_an_oracle_run_takes_its_profile_from_the_sweeps_dynamic_run(
    small_town: Path, tmp_path: Path
) -> None:
    """The oracle's reference is the sweep's own dynamic run of that setting: its
    profile comes from that run, and no reference run is made again."""
    from cosim.forecast import load_profile, profile_of_run, profile_path
    from cosim.graph import load_link_graph

    text = _town_sweep(tmp_path, small_town).read_text().split("[[group]]")[0]
    text = text.replace('"dispatch.travel_times" = "dynamic"\n', "")
    path = _write(tmp_path / "modes.toml", text + """
[product]
"dispatch.travel_times" = ["dynamic", "oracle"]
[seeds]
"sim.seed" = [7]
""")
    out = tmp_path / "sweep"
    result = run_cli("sweep", "-c", path, "--out", out, "--workers", "2", timeout=900)
    assert result.returncode == 0, result.stderr
    sweep = load_sweep(path)
    dynamic, oracle = sweep.runs
    assert oracle.config.dispatch.travel_times == "oracle"
    cached = profile_path(oracle.config)
    assert cached.exists() and not (cached.parent / "run").exists()  # never run again
    graph = load_link_graph(small_town / "network.net.xml.gz")
    own = profile_of_run(out / "runs" / dynamic.run_id, graph)
    np.testing.assert_array_equal(load_profile(cached, graph).times_s, own.times_s)
    oracle_summary = json.loads((out / "runs" / oracle.run_id / "summary.json").read_text())
    assert oracle_summary["status"] == "complete" and oracle_summary["travel_times"] == "oracle"


def test_an_interrupted_sweep_stops_its_runs_and_resumes(small_town: Path, tmp_path: Path) -> None:
    """SIGINT to the sweep (not from a terminal): the runs under way stop cleanly and are
    rows marked interrupted, nothing is left running, and a re-run finishes them."""
    import os
    import signal
    import subprocess
    import sys
    import time

    text = _town_sweep(tmp_path, small_town).read_text().split("[[group]]")[0]
    path = _write(tmp_path / "long.toml", text.replace('"sim.duration_s" = 300',
                                                        '"sim.duration_s" = 1800') + """
[seeds]
"sim.seed" = [11, 12, 13]
""")  # fmt: skip
    out = tmp_path / "sweep"
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "sweep", "-c", str(path),
                             "--out", str(out), "--workers", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 300
    pids: dict[str, int] = {}
    while time.monotonic() < deadline and not pids:
        pids = {p.stem: int(p.read_text()) for p in (out / "logs").glob("*.pid") if p.read_text()}
        time.sleep(0.2)
    assert pids, "no run started"
    (stopped,) = pids
    events = out / "runs" / stopped / "events.jsonl"
    while time.monotonic() < deadline and not (events.exists() and events.stat().st_size > 2000):
        time.sleep(0.2)  # into the simulation
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 130, stderr
    for pid in pids.values():
        with pytest.raises(OSError):
            os.kill(pid, 0)  # the run stopped too
    with open(out / "sweep.csv", newline="") as stream:
        status = {r["run_id"]: r["status"] for r in csv.DictReader(stream)}
    assert status[stopped] == "interrupted"
    assert set(status.values()) <= {"complete", "interrupted", "pending"}
    summary = json.loads((out / "runs" / stopped / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    again = run_cli("sweep", "-c", path, "--out", out, "--workers", "2", timeout=900)
    assert again.returncode == 0, again.stderr
    with open(out / "sweep.csv", newline="") as stream:
        assert {r["status"] for r in csv.DictReader(stream)} == {"complete"}


def test_paired_contrasts_pair_by_seed_at_each_setting() -> None:
    """dynamic - static at each level, over the seeds where both completed; a seed
    missing either side is left out, and the interval is scipy's over the differences."""
    from cosim.report import paired_contrasts

    rows = []
    on_time = {("0.1", "static"): [0.80, 0.84, 0.70], ("0.1", "dynamic"): [0.90, 0.91, 0.99],
               ("0.2", "static"): [0.5, 0.6, 0.7], ("0.2", "dynamic"): [0.6, 0.6, 0.7]}  # fmt: skip
    for (level, mode), values in on_time.items():
        for seed, value in enumerate(values):
            status = "failed" if (level, mode, seed) == ("0.2", "dynamic", 2) else "complete"
            rows.append({"status": status, "traffic.background_scale": level,
                         "dispatch.policy": "reactive", "dispatch.travel_times": mode,
                         "sim.seed": str(seed), "ontime_rate": str(value)})  # fmt: skip
    varied = ["traffic.background_scale", "dispatch.travel_times", "sim.seed"]
    found = paired_contrasts(rows, varied, "ontime_rate")
    assert [(c.alternative, c.baseline, c.setting) for c in found] == [
        ("dynamic", "static", "background_scale=0.1"),
        ("dynamic", "static", "background_scale=0.2"),
    ]
    first, second = (c.difference for c in found)
    diffs = np.array([0.10, 0.07, 0.29])
    assert first.mean == pytest.approx(diffs.mean()) and first.n == 3
    low, _ = stats.t.interval(0.95, 2, loc=diffs.mean(), scale=stats.sem(diffs))
    assert first.half_width == pytest.approx(diffs.mean() - low)
    assert second.n == 2 and second.mean == pytest.approx(0.05)  # seed 2 failed on one side


# What the fake runs of the test below saw: Dask pickles a task's function by
# reference, so it and its state live here.
_FEED_LOCK = threading.Lock()
_FEED: dict[str, Any] = {"submitted": 0, "ended": 0, "started": []}


def _fake_run(config_toml: str, run_dir: str, *args: object) -> dict[str, object]:
    with _FEED_LOCK:
        _FEED["started"].append((Path(run_dir).name, _FEED["submitted"] - _FEED["ended"]))
        _FEED["ended"] += 1
    return {"status": "complete", "exit_status": 0, "error": ""}


class _CountingClient:
    """A Dask client that counts what it is handed."""

    def __init__(self, client: Any) -> None:
        self.client = client

    def submit(self, *args: Any, **kwargs: Any) -> Any:
        with _FEED_LOCK:
            _FEED["submitted"] += 1
        return self.client.submit(*args, **kwargs)

    def nthreads(self) -> dict[str, int]:
        return dict(self.client.nthreads())


def test_dask_is_fed_in_order_a_few_runs_at_a_time(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With one worker, Dask never holds more than two runs, and they start in the
    sweep's order: every setting's first seed before any second seed."""
    from dask.distributed import Client, LocalCluster

    import cosim.sweep as sweep_module

    sweep = load_sweep(_write(tmp_path / "s.toml", """
seeds = [0, 1, 2]
product = { "dispatch.w_r" = [0.0, 1.0, 5.0] }
"""))
    _FEED.update(submitted=0, ended=0, started=[])

    @contextmanager
    def one_worker(scheduler: object, workers: object) -> Iterator[_CountingClient]:
        with (
            LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                         dashboard_address=None) as cluster,
            Client(cluster) as client,
        ):  # fmt: skip
            yield _CountingClient(client)

    monkeypatch.setattr(sweep_module, "run_task", _fake_run)
    monkeypatch.setattr(sweep_module, "_client", one_worker)
    rows = sweep_module.run_sweep(sweep, tmp_path / "out", progress=False)
    assert [r["status"] for r in rows] == ["complete"] * 9
    started = _FEED["started"]
    assert max(n for _, n in started) <= 2
    order = [r.run_id for r in sorted(sweep.runs, key=lambda r: r.replicate)]
    replicate = {r.run_id: r.replicate for r in sweep.runs}
    ran = [run_id for run_id, _ in started]
    assert sorted(ran) == sorted(order)
    # At most one run ahead of its turn: the one Dask holds besides the running one.
    for k, run_id in enumerate(ran):
        assert order.index(run_id) <= k + 1, (k, [replicate[r] for r in ran])


def test_stopping_a_sweep_signals_only_its_own_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A pid file left by a killed sweep names a process that is not its run: that one
    is left alone and the file goes; a live run named by its file gets the SIGINT."""
    import subprocess
    import sys
    import time

    import cosim.sweep as sweep_module
    from cosim.sweep import _stop_runs

    logs = tmp_path / "logs"
    logs.mkdir()
    sleeper = "import time; time.sleep(60)"
    other = subprocess.Popen([sys.executable, "-c", sleeper])
    ours = subprocess.Popen([sys.executable, "-c", sleeper, "cosim.cli", "run", "--out",
                             str(tmp_path / "runs" / "0123abcd")])  # fmt: skip
    # Only a sweep in the background signals its runs itself (pytest -s in a terminal).
    monkeypatch.setattr(sweep_module, "_foreground", lambda: False)
    try:
        # Until the child has exec'd, /proc shows pytest's command line: on a loaded
        # machine _stop_runs could read that and rightly take the file as stale.
        cmdline = Path(f"/proc/{ours.pid}/cmdline")
        for _ in range(200):
            if not cmdline.exists() or b"cosim.cli" in cmdline.read_bytes():
                break
            time.sleep(0.05)
        (logs / "feedbeef.pid").write_text(str(other.pid))
        (logs / "0123abcd.pid").write_text(str(ours.pid))
        assert _stop_runs(tmp_path, grace_s=20) == {"0123abcd"}
        assert ours.wait(timeout=20) != 0  # interrupted
        assert other.poll() is None and not (logs / "feedbeef.pid").exists()
    finally:
        other.kill()
        ours.kill()


def test_a_reference_carried_as_a_row_only_serves_no_profile(tmp_path: Path) -> None:
    """A complete dynamic run whose folder is elsewhere or gone (reused, or a committed
    table) is not read from this sweep's runs/: its oracle runs make their own."""
    from cosim.forecast import profile_path
    from cosim.sweep import _adopt, run_dir_of

    oracle = load_config(None, ["dispatch.travel_times=oracle", "sim.seed=97531"])
    row = {"run_id": "0123abcd", "reused_from": str(tmp_path / "elsewhere")}
    folder = run_dir_of(tmp_path / "sweep", row)
    assert folder == tmp_path / "elsewhere" / "runs" / "0123abcd"
    _adopt({"0123abcd": [oracle]}, "0123abcd", folder)  # no folder there: nothing to read
    assert not profile_path(oracle).exists()


def test_the_interval_of_a_rate_is_drawn_within_zero_and_one() -> None:
    from matplotlib.collections import PolyCollection

    from cosim.plots import plot_sweep
    from cosim.report import Estimate, Series

    line = Series("a", [0.0, 1.0], [Estimate(0.95, 0.2, 3), Estimate(0.1, 0.3, 3)])

    def band(shares: set[str]) -> tuple[float, float]:
        import matplotlib.pyplot as plt

        fig, axes = plot_sweep("x", [("on-time rate", [line])], columns=1, shares=shares)
        poly = next(c for c in axes.flat[0].collections if isinstance(c, PolyCollection))
        ys = np.concatenate([p.vertices[:, 1] for p in poly.get_paths()])
        plt.close(fig)
        return float(ys.min()), float(ys.max())

    assert band({"on-time rate"}) == pytest.approx((0.0, 1.0))
    low, high = band(set())  # other metrics keep the interval as computed
    assert low == pytest.approx(-0.2) and high == pytest.approx(1.15)
