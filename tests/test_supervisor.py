"""`cosim run` as a user runs it, when the run does not end well: the SUMO child killed,
Ctrl-C, SIGTERM. The parent still writes the outputs, from the streamed events."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.test_cosim import town_config


def start_run(small_town: Path, out: Path) -> subprocess.Popen[str]:
    # sim.seed 1: at seed 0 this run segfaulted inside SUMO at 17:22:00, 0.6 s after the
    # third epoch, until the kernel joined stops on one meso segment (docs/sumo-notes.md);
    # a test that acts on the live run then needs a run that stays up.
    config = town_config(small_town, **{"sim.duration_s": 1800, "sim.seed": 1})
    path = out.with_suffix(".toml")
    from cosim.config import dumps

    path.write_text(dumps(config))
    return subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", "-c", str(path),
                             "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip


def wait_for_epochs(out: Path, proc: subprocess.Popen[str], n: int = 3) -> None:
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        events = out / "events.jsonl"
        if events.exists() and events.read_text().count('"event":"epoch"') >= n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    pytest.fail("the run never reached its epochs")


def sumo_child(parent: int) -> int:
    """The spawned child of `parent` that runs the loop (not the resource tracker)."""
    for task in Path(f"/proc/{parent}/task").iterdir():
        for pid in (task / "children").read_text().split():
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
            if b"spawn_main" in cmdline:
                return int(pid)
    raise AssertionError("no SUMO child")


def partial_outputs(out: Path, status: str) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == status
    with open(out / "requests.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    known = sum('"event":"known"' in line for line in (out / "events.jsonl").open())
    assert len(rows) == known == summary["requests_total"] > 0
    assert (summary["requests_served"] + summary["requests_rejected"]
            + summary["requests_unfinished"]) == summary["requests_total"]  # fmt: skip
    with open(out / "epochs.csv", newline="") as stream:
        assert len(list(csv.DictReader(stream))) == summary["epochs"] >= 3
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no half-written file
    return summary


def test_sumo_child_killed_leaves_a_crashed_summary(small_town: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = start_run(small_town, out)
    wait_for_epochs(out, proc)
    os.kill(sumo_child(proc.pid), signal.SIGKILL)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 3
    lines = stderr.strip().splitlines()
    assert "Traceback" not in stderr
    line = lines[-1]  # the progress bar shares stderr
    assert "crashed" in line and "SIGKILL" in line and "simulated" in line and "phase" in line
    summary = partial_outputs(out, "crashed")
    reasons = summary["unfinished_reasons"]
    assert reasons and all("when SUMO crashed" in r for r in reasons)
    assert not (out / "crash.log").exists()  # a SIGKILL leaves nothing to tell


def test_a_crash_inside_sumo_leaves_the_python_stack_of_that_moment(
    small_town: Path, tmp_path: Path
) -> None:
    """A segfault in libsumo raises no Python exception; the child's faulthandler writes
    where the loop was to crash.log, and the parent's line points there."""
    out = tmp_path / "run"
    proc = start_run(small_town, out)
    wait_for_epochs(out, proc)
    os.kill(sumo_child(proc.pid), signal.SIGSEGV)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 3 and "Traceback" not in stderr
    line = stderr.strip().splitlines()[-1]
    assert "SIGSEGV" in line and f"Python stack in {out / 'crash.log'}" in line
    stack = (out / "crash.log").read_text()
    assert "Fatal Python error: Segmentation fault" in stack and "cosim/simulation.py" in stack
    partial_outputs(out, "crashed")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_run_stops_sumo_and_says_so(
    small_town: Path, tmp_path: Path, signum: signal.Signals
) -> None:
    out = tmp_path / "run"
    proc = start_run(small_town, out)
    wait_for_epochs(out, proc)
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum
    assert "Traceback" not in stderr
    assert f"interrupted by {signum.name}" in stderr.strip().splitlines()[-1]
    partial_outputs(out, "interrupted")
    events = (out / "events.jsonl").read_text().splitlines()
    assert json.loads(events[-1])["phase"] == "close"  # the child closed SUMO itself
    assert (out / "sumo" / "tripinfo.xml").read_text().rstrip().endswith("</tripinfos>")


def test_the_sumo_child_stops_when_its_parent_is_killed(small_town: Path, tmp_path: Path) -> None:
    """A `cosim run` killed outright (SIGKILL, nothing forwarded) leaves no SUMO running."""
    out = tmp_path / "run"
    proc = start_run(small_town, out)
    wait_for_epochs(out, proc)
    child = sumo_child(proc.pid)
    proc.kill()
    proc.communicate(timeout=60)

    def stopped() -> bool:  # gone, or a zombie awaiting its reaper
        try:
            return Path(f"/proc/{child}/stat").read_text().split(") ")[-1].startswith("Z")
        except FileNotFoundError:
            return True

    deadline = time.monotonic() + 60
    while not stopped() and time.monotonic() < deadline:
        time.sleep(0.2)
    gone = stopped()
    assert gone, "the SUMO child ran on after its parent was killed"
    events = (out / "events.jsonl").read_text().splitlines()
    assert json.loads(events[-1])["phase"] == "close"  # it stopped SUMO cleanly


def test_the_parent_starts_its_child_before_importing_numba_or_scipy() -> None:
    """What `cosim run` imports before the child starts (the config, the supervisor, the
    profile check) holds neither: they took 0.7-0.8 s of the run's wall time there, and
    the parent imports them for the results on a thread while the child runs."""
    code = ("import sys, cosim.cli, cosim.config, cosim.forecast, cosim.supervisor, "
            "cosim.dispatch.registry; from cosim.config import check_route_files; "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'numba', 'scipy', "
            "'matplotlib', 'libsumo'}))")  # fmt: skip
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)  # fmt: skip
    assert done.stdout.strip() == "[]"


def test_the_results_imports_leave_a_broken_module_to_the_results_to_report(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The parent's import thread swallows what fails (the results' own import then
    says so, in the main thread) and imports the rest."""
    import importlib

    from cosim import results

    seen: list[str] = []

    def fake(name: str) -> object:
        seen.append(name)
        if name == "cosim.plots":
            raise ImportError("broken")
        return object()

    monkeypatch.setattr(importlib, "import_module", fake)
    results.import_for_results()
    assert "cosim.plots" in seen and seen[-1] == "matplotlib.pyplot"
