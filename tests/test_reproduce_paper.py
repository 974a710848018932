"""tools/reproduce_paper.py's Fig. 7(c) counts: from the run folders, and from the counts
kept beside the sweep once the folders are gone."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

import numpy as np

from cosim.config import dumps, load_config

TOOL = Path(__file__).resolve().parents[1] / "tools" / "reproduce_paper.py"


def _tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("reproduce_paper", TOOL)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(folder: Path, rows: list[tuple[str, float | str, float | str]]) -> None:
    folder.mkdir(parents=True)
    (folder / "config.toml").write_text(dumps(load_config(None, ["dispatch.max_wait_s=100"])))
    lines = ["request_id,status,wait_s,delay_s"]
    lines += [f"r{i},{status},{wait},{delay}" for i, (status, wait, delay) in enumerate(rows)]
    (folder / "requests.csv").write_text("\n".join(lines) + "\n")


def test_on_time_waits_are_counted_and_kept_for_when_the_folders_are_gone(
    tmp_path: Path,
) -> None:
    tool = _tool()
    rng = np.random.default_rng(3)
    waits = rng.uniform(0, 160, 400)
    delays = rng.uniform(-50, 400, 400)
    rows: list[tuple[str, float | str, float | str]] = [
        ("served", float(w), float(d)) for w, d in zip(waits, delays, strict=True)
    ]
    # On the limits and on a bin's edge: max_wait_s = 100 and max_delay_s = 240 count.
    edges = [(100.0, 240.0), (5.0, 0.0), (100.01, 0.0), (50.0, 240.01)]
    waits = np.append(waits, [w for w, _ in edges])
    delays = np.append(delays, [d for _, d in edges])
    rows += [("served", w, d) for w, d in edges]
    rows += [("rejected", "", ""), ("unfinished", "", "")]
    _run(tmp_path / "runs" / "a", rows)
    _run(tmp_path / "runs" / "b", rows[:50])
    sweep_rows = [{"run_id": "a"}, {"run_id": "b"}, {"run_id": "never_ran"}]

    counts, held = tool._ontime_wait_counts(tmp_path, sweep_rows)
    on_time = (waits <= 100) & (delays <= 240)  # the defaults' max_delay_s, this max_wait_s
    expected = (np.histogram(waits[on_time], bins=np.arange(0, 101, 5))[0]
                + np.histogram(waits[:50][on_time[:50]], bins=np.arange(0, 101, 5))[0])
    assert held == 2
    assert counts == expected.tolist()

    for run in ("a", "b"):
        for f in (tmp_path / "runs" / run).iterdir():
            f.unlink()
    again, held_again = tool._ontime_wait_counts(tmp_path, sweep_rows)
    assert (again, held_again) == (counts, 2)
    kept = json.loads((tmp_path / "ontime_waits.json").read_text())
    assert kept["bin_s"] == tool.WAIT_BIN_S and set(kept["runs"]) == {"a", "b"}
    # Counts kept with other bins are not read as these.
    kept["bin_s"] = 2 * tool.WAIT_BIN_S
    (tmp_path / "ontime_waits.json").write_text(json.dumps(kept))
    assert tool._ontime_wait_counts(tmp_path, sweep_rows) == ([], 0)
