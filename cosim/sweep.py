"""Sweeps: many `cosim run`s of one study on dask.distributed, resumable.

A sweep file (TOML) names a base configuration, what to vary and the seeds:

    base = "scenario.toml"          # optional; relative to the sweep file
    set = { "fleet.size" = 600 }    # fixed settings on top of it (optional)
    seeds = [0, 1, 2, 3, 4]         # sim.seed and demand.seed together, or apart:
    # seeds = { "sim.seed" = [0, 1, 2], "demand.seed" = [0] }   (their product)
    product = { "traffic.background_scale" = [0, 1], "dispatch.policy" = ["reactive", "dpgmm"] }
    zip = { "fleet.size" = [300, 600], "fleet.capacity" = [2, 4] }   # element by element

    [[group]]                       # optional: with groups, the sweep is their runs;
    name = "ours"                   # each adds its set to the top-level one, and its
    [[group]]                       # seeds, product and zip replace the top level's
    name = "greedyShared"
    set = { "dispatch.policy" = "sumo:greedyShared" }
    product = { "traffic.background_scale" = [0, 1] }

Each run is one task: a `cosim run` in a subprocess (SUMO's crashes stay
there), on a `LocalCluster` of single-threaded worker processes on localhost
by default, or on the cluster at `--scheduler`. A predictive or oracle run
whose reference run (`cosim.forecast`) is a complete dynamic run of the
sweep takes its profile from that run instead of running it again. Runs are kept under their run
id (the hash of the effective configuration): a re-run skips the complete
ones and an interrupted sweep resumes. `sweep.csv` is rewritten as each run
ends: one row per run with its group, varied keys, seeds, status, error and
every summary key. A failing run is a row with its error; the others go on.
`--group NAME` runs only the runs of the groups named (and the reference runs
they wait for); the other rows stand as the last sweep left them.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import subprocess
import sys
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cosim._io import ensure_output_dir, write_csv_atomic, write_json_atomic, write_text_atomic
from cosim.config import Config, dumps, load_config
from cosim.errors import ConfigError

SWEEP_CSV = "sweep.csv"
SWEEP_JSON = "sweep.json"
SEED_KEYS = ("sim.seed", "demand.seed")
_TOP_KEYS = {"base", "set", "seeds", "product", "zip", "group"}
_GROUP_KEYS = {"name", "set", "seeds", "product", "zip"}
FIRST_COLUMNS = ["run_id", "group", "status", "exit_status", "error"]


@dataclass(frozen=True)
class SweepRun:
    run_id: str
    group: str
    varied: dict[str, Any]  # the varied keys and seeds of this run, "section.key" -> value
    config: Config
    replicate: int = 0  # which of its group's seed sets it runs
    also_in: tuple[str, ...] = ()  # the other groups that asked for this run

    @property
    def groups(self) -> tuple[str, ...]:
        return (self.group, *self.also_in)

    def in_groups(self, names: Sequence[str]) -> bool:
        """Whether one of the groups `names` asked for this run (all do when empty)."""
        return not names or any(g in names for g in self.groups)


@dataclass(frozen=True)
class Sweep:
    path: Path
    runs: list[SweepRun]
    varied: list[str]  # the varied keys, seeds last, in the order the file names them


def load_sweep(path: str | Path) -> Sweep:
    """Read and expand a sweep file; every run's configuration is checked here, so bad
    input fails before anything runs."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: no such file") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML ({' '.join(str(exc).split())})") from exc
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ConfigError(
            f"{path}: unknown key '{unknown[0]}' (known: {', '.join(sorted(_TOP_KEYS))})"
        )
    base = data.get("base")
    if base is not None and not isinstance(base, str):
        raise ConfigError(f"{path}: 'base' must be the path of a configuration file")
    base_path = (path.parent / base) if base else None
    if base_path is not None and not base_path.exists():
        raise ConfigError(f"{path}: base = {base!r}: no such file")
    implicit = "group" not in data  # the top level is the one group
    groups = data.get("group", [{}])
    if not isinstance(groups, list) or not all(isinstance(g, dict) for g in groups):
        raise ConfigError(f"{path}: 'group' must be an array of tables ([[group]])")
    runs: list[SweepRun] = []
    varied: list[str] = []
    seen: dict[str, int] = {}  # run id -> its index in runs
    for k, group in enumerate(groups):
        unknown = sorted(set(group) - _GROUP_KEYS)
        where = str(path) if implicit else f"{path} [[group]] {k + 1}"
        if unknown:
            raise ConfigError(f"{where}: unknown key '{unknown[0]}' "
                              f"(known: {', '.join(sorted(_GROUP_KEYS))})")  # fmt: skip
        name = str(group.get("name", "main" if len(groups) == 1 else f"group{k + 1}"))
        fixed = {**_flat(data.get("set", {}), f"{path}: set"),
                 **_flat(group.get("set", {}), f"{where}: set")}  # fmt: skip
        seeds = _seed_sets(group.get("seeds", data.get("seeds")), where)
        product = _lists(group.get("product", data.get("product", {})), f"{where}: product")
        zipped = _lists(group.get("zip", data.get("zip", {})), f"{where}: zip")
        lengths = {len(v) for v in zipped.values()}
        if len(lengths) > 1:
            raise ConfigError(f"{where}: the zip lists differ in length ({sorted(lengths)})")
        for key in [*product, *zipped]:
            if key in fixed or key in SEED_KEYS:
                raise ConfigError(f"{where}: {key} is both varied and set (or a seed)")
            if key not in varied:
                varied.append(key)
        zip_rows = [
            dict(zip(zipped, vals, strict=True)) for vals in zip(*zipped.values(), strict=True)
        ]
        for combo in itertools.product(*product.values()):
            for zrow in zip_rows or [{}]:
                for replicate, seed in enumerate(seeds):
                    values = {**dict(zip(product, combo, strict=True)), **zrow, **seed}
                    config = load_config(base_path, settings={**fixed, **values},
                                         settings_from=path)  # fmt: skip
                    run_id = config.run_id()
                    if run_id in seen:  # two groups asked for one run: it runs once
                        first = runs[seen[run_id]]
                        if name not in first.groups:
                            runs[seen[run_id]] = dataclasses.replace(
                                first, also_in=(*first.also_in, name))
                        continue
                    seen[run_id] = len(runs)
                    runs.append(SweepRun(run_id, name, values, config, replicate))
    for key in SEED_KEYS:
        if any(key in r.varied for r in runs):
            varied.append(key)
    return Sweep(path, runs, varied)


def _flat(table: Any, where: str, prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} and {"a.b": 1} alike as {"a.b": 1}."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table of SECTION.KEY = value")
    out: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flat(value, where, f"{name}."))
        else:
            out[name] = value
    return out


def _lists(table: Any, where: str) -> dict[str, list[Any]]:
    out = _flat(table, where)
    for key, value in out.items():
        if not isinstance(value, list) or not value:
            raise ConfigError(f"{where}: {key} must be a non-empty list of values")
    return out


def _seed_sets(seeds: Any, where: str) -> list[dict[str, int]]:
    """The seed settings of each run: a list sets sim.seed and demand.seed together; a
    table sets the keys it names, in their product; none leaves the base's."""
    if seeds is None:
        return [{}]
    if isinstance(seeds, list):
        values = {key: seeds for key in SEED_KEYS}
        together = True
    else:
        values = _lists(seeds, f"{where}: seeds")
        together = False
        bad = sorted(set(values) - set(SEED_KEYS))
        if bad:
            raise ConfigError(
                f"{where}: seeds: unknown seed key {bad[0]} (known: {', '.join(SEED_KEYS)})"
            )
    for key, vals in values.items():
        if not vals or not all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in vals
        ):
            raise ConfigError(f"{where}: seeds: {key} must be a non-empty list of integers >= 0")
    if together:
        return [{key: s for key in SEED_KEYS} for s in seeds]
    return [dict(zip(values, combo, strict=True)) for combo in itertools.product(*values.values())]


def run_task(
    config_toml: str, run_dir: str, log_path: str, reference_dir: str | None = None,
    after: Any = None,
) -> dict[str, Any]:  # fmt: skip
    """One run of a sweep, in a subprocess: its row of `sweep.csv` (without group and
    varied keys). Runs on a Dask worker; needs only cosim installed there. A profile
    mode's run takes its profile from `reference_dir` (the sweep's own run of its
    reference, which Dask ran first: `after` is that task's row) where it completed."""
    del after  # only there to order the tasks
    run = Path(run_dir)
    config_path = Path(log_path).with_suffix(".toml")
    ensure_output_dir(config_path.parent)
    write_text_atomic(config_path, config_toml)
    if reference_dir is not None and _summary(Path(reference_dir)).get("status") == "complete":
        from cosim.forecast import adopt_reference

        adopt_reference(load_config(config_path), Path(reference_dir))
    pid_path = Path(log_path).with_suffix(".pid")
    with open(log_path, "w", encoding="utf-8") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "cosim.cli", "run", "-c", str(config_path), "--out", str(run)],
            stdout=log, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        # An interrupted sweep stops its runs through this (`_stop_runs`).
        write_text_atomic(pid_path, str(proc.pid))
        _, stderr = proc.communicate()
        pid_path.unlink(missing_ok=True)
        log.write(stderr)
    summary = _summary(run)
    lines = [line for line in stderr.replace("\r", "\n").splitlines() if line.strip()]
    error = "" if proc.returncode == 0 else (lines[-1].strip() if lines else "")
    status = summary.get("status", "failed") if summary else "failed"
    return {"status": status, "exit_status": proc.returncode, "error": error, **_scalars(summary)}


def _reused(run_id: str, others: Sequence[tuple[Path, Mapping[str, dict[str, Any]]]]
            ) -> dict[str, Any] | None:  # fmt: skip
    """The row of `run_id` where another sweep completed it, else None."""
    for folder, recorded in others:
        summary = _summary(folder / "runs" / run_id)
        if summary.get("status") == "complete":
            row = {"status": "complete", "exit_status": 0, "error": "", **_scalars(summary)}
        elif run_id in recorded:
            row = dict(recorded[run_id])
        else:
            continue
        return {**row, "reused_from": str(folder)}
    return None


def run_dir_of(sweep_dir: str | Path, row: Mapping[str, Any]) -> Path:
    """Where the run of a `sweep.csv` row keeps its outputs (its own sweep's, or the one
    it was reused from); the folder may be gone where only the table was kept."""
    return Path(row.get("reused_from") or sweep_dir) / "runs" / str(row["run_id"])


def _recorded_rows(path: Path, sweep: Sweep, *, complete_only: bool = True
                   ) -> dict[str, dict[str, Any]]:  # fmt: skip
    """The (complete) rows of an earlier `sweep.csv` in the same place, by run id,
    without the columns the sweep writes from the configuration."""
    if not path.is_file():
        return {}
    drop = {"run_id", "group", *sweep.varied}
    return {row["run_id"]: {k: v for k, v in row.items() if k not in drop and v != ""}
            for row in read_sweep_csv(path)
            if row.get("run_id") and (row.get("status") == "complete" or not complete_only)}


def _summary(run_dir: Path) -> dict[str, Any]:
    try:
        data = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _scalars(summary: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """The summary's numbers and words, nested keys joined with dots (lists left out)."""
    out: dict[str, Any] = {}
    for key, value in summary.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_scalars(value, f"{name}."))
        elif isinstance(value, (int, float, str, bool)) or value is None:
            out[name] = value
    return out


@contextmanager
def _client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    from dask.distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler) as client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    # Localhost only, no dashboard: a sweep opens no port to the network.
    with (
        LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                     dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):  # fmt: skip
        yield client


def run_sweep(
    sweep: Sweep, out_dir: str | Path, *, scheduler: str | None = None,
    workers: int | None = None, progress: bool = True, reuse: Sequence[str | Path] = (),
    groups: Sequence[str] = (),
) -> list[dict[str, Any]]:  # fmt: skip
    """Run what is not complete yet; the rows of `sweep.csv`, in the sweep's order. A run
    complete in one of the sweep folders `reuse` is taken from there (its row names the
    folder in `reused_from`) rather than run again. With `groups`, only those groups'
    runs are run (the others' rows stand as they are)."""
    from tqdm import tqdm

    if isinstance(groups, str):
        raise TypeError("groups: a sequence of group names, not one string")
    known = list(dict.fromkeys(g for run in sweep.runs for g in run.groups))
    for name in groups:
        if name not in known:
            raise ConfigError(f"--group {name}: {sweep.path} has no such group "
                              f"(its groups: {', '.join(known)})")  # fmt: skip

    others = []
    for folder in map(Path, reuse):
        if not (folder / SWEEP_CSV).is_file():
            raise ConfigError(f"--reuse {folder}: not a sweep's folder (no {SWEEP_CSV})")
        others.append((folder, _recorded_rows(folder / SWEEP_CSV, sweep)))
    out = ensure_output_dir(out_dir)
    # What the report needs to draw it; the sweep file's copy is for the record.
    write_text_atomic(out / "sweep.toml", sweep.path.read_text(encoding="utf-8"))
    write_json_atomic(
        out / SWEEP_JSON,
        {"sweep": str(sweep.path.resolve()), "varied": sweep.varied, "runs": len(sweep.runs)},
    )
    rows: dict[str, dict[str, Any]] = {}
    todo: list[SweepRun] = []
    recorded = _recorded_rows(out / SWEEP_CSV, sweep)
    earlier = _recorded_rows(out / SWEEP_CSV, sweep, complete_only=False) if groups else {}

    for run in sweep.runs:
        summary = _summary(out / "runs" / run.run_id)
        if summary.get("status") == "complete":
            rows[run.run_id] = {"status": "complete", "exit_status": 0, "error": "",
                                **_scalars(summary)}  # fmt: skip
        elif run.run_id in recorded:
            # A complete row whose run directory is gone (a study carried from one
            # machine to another keeps only its table): its figures stand.
            rows[run.run_id] = recorded[run.run_id]
        elif (found := _reused(run.run_id, others)) is not None:
            rows[run.run_id] = found
        elif not run.in_groups(groups) and run.run_id in earlier:
            rows[run.run_id] = earlier[run.run_id]  # failed, say: it stands as it was
        else:
            rows[run.run_id] = {"status": "pending", "exit_status": "", "error": ""}
            if run.in_groups(groups):
                todo.append(run)
    # A run of the chosen groups waits for its reference run where the sweep has it,
    # whichever group that run is in, rather than make one of its own beside it.
    by_run_id = {run.run_id: run for run in sweep.runs}
    queued = {run.run_id for run in todo}
    for ref in _references(todo):
        if ref in by_run_id and ref not in queued and rows[ref]["status"] != "complete":
            rows[ref] = {"status": "pending", "exit_status": "", "error": ""}
            todo.append(by_run_id[ref])
            queued.add(ref)
    _write_rows(out, sweep, rows)
    # A profile mode's reference run is a dynamic run of the same setting; where the
    # sweep has that run, its profile is taken from it rather than run again.
    waiting_for = _references(todo)
    needs = {run.run_id: ref for ref, configs in waiting_for.items() for run in todo
             if run.config in configs}  # fmt: skip
    for run in sweep.runs:
        if rows[run.run_id]["status"] == "complete":
            _adopt(waiting_for, run.run_id, _folder(out, rows, run.run_id))
    if not todo:
        return _ordered(sweep, rows)
    # The bar counts the chosen groups' runs and the references they wait for.
    counted = {run.run_id for run in sweep.runs if run.in_groups(groups)} | queued
    total = len(counted)
    bar = tqdm(total=total, initial=total - len(todo), unit="run", desc="sweep",
               disable=not progress)  # fmt: skip
    with _client(scheduler, workers) as client, bar:
        from dask.distributed import as_completed

        futures: dict[Any, SweepRun] = {}
        by_id: dict[str, Any] = {}
        # Every setting's first seed before any setting's second, so that a sweep
        # stopped early covers its whole grid, and a reference run before the runs it
        # serves. Dask runs what it holds in its own order, so the local cluster is
        # handed only one run more than it has workers, a new one as each ends. A
        # cluster of the user's gets them all (with priorities to match): it may
        # scale with what it is given, and its workers may join late.
        pending = {run.run_id for run in todo}
        queue = iter(sorted(todo, key=lambda r: (r.replicate, r.run_id in needs)))
        done = as_completed()
        ended = 0

        def feed() -> None:
            slots = len(todo) if scheduler else max(2, sum(client.nthreads().values()) + 1)
            for run in itertools.islice(queue, max(0, slots - (len(futures) - ended))):
                ref = needs.get(run.run_id, "")
                after = by_id.get(ref) if ref in pending else None
                future = client.submit(
                    run_task, dumps(run.config), str(out / "runs" / run.run_id),
                    str(out / "logs" / f"{run.run_id}.log"),
                    str(out / "runs" / ref) if after is not None else None, after,
                    key=f"cosim-run-{run.run_id}", pure=False, retries=0,
                    priority=-run.replicate,
                )  # fmt: skip
                futures[future] = run
                by_id[run.run_id] = future
                done.add(future)

        try:
            feed()
            for future in done:
                run = futures[future]
                try:
                    rows[run.run_id] = future.result()
                except Exception as exc:  # the task itself failed (a worker died, say)
                    rows[run.run_id] = {"status": "failed", "exit_status": "",
                                        "error": f"{type(exc).__name__}: {exc}"}  # fmt: skip
                if rows[run.run_id]["status"] == "complete":
                    _adopt(waiting_for, run.run_id, _folder(out, rows, run.run_id))
                _write_rows(out, sweep, rows)
                bar.update(1)
                failed = sum(rows[r]["status"] not in ("complete", "pending") for r in counted)
                bar.set_postfix(failed=failed)
                ended += 1
                feed()
        except KeyboardInterrupt:
            # The runs under way stop as `cosim run` does on Ctrl-C (their outputs say
            # interrupted); the sweep's table says so, and a re-run goes on from there.
            under_way = _stop_runs(out)
            for run in todo:
                if rows[run.run_id]["status"] == "pending" and run.run_id in under_way:
                    summary = _summary(out / "runs" / run.run_id)
                    rows[run.run_id] = {**_scalars(summary), "status": "interrupted",
                                        "exit_status": "",
                                        "error": "the sweep was interrupted"}  # fmt: skip
            _write_rows(out, sweep, rows)
            for future in futures:
                future.cancel()
            raise
    return _ordered(sweep, rows)


def _stop_runs(out: Path, *, grace_s: float = 90.0) -> set[str]:
    """SIGINT the sweep's runs under way on this host, wait for them to end, and return
    their ids. From a terminal they have had the SIGINT already (the process group
    gets it); a second would make them stop at once, without their outputs."""
    import signal
    import time

    pids, runs = [], set()
    for path in (out / "logs").glob("*.pid"):
        try:
            pid = int(path.read_text())
            if not _runs_it(pid, path.stem):  # left by a sweep that was killed
                path.unlink(missing_ok=True)
                continue
            if not _foreground():
                os.kill(pid, signal.SIGINT)
            pids.append(pid)
            runs.add(path.stem)
        except (OSError, ValueError):  # gone already, or on another host
            continue
    deadline = time.monotonic() + grace_s
    while pids and time.monotonic() < deadline:
        time.sleep(0.5)
        pids = [p for p in pids if _alive(p)]
    return runs


def _foreground() -> bool:
    """Whether this process is in the foreground of its terminal (Ctrl-C reaches all)."""
    try:
        return os.tcgetpgrp(sys.stdin.fileno()) == os.getpgrp()
    except OSError:  # no terminal
        return False


def _runs_it(pid: int, run_id: str) -> bool:
    """Whether process `pid` is the `cosim run` of `run_id`: a pid file outlives a sweep
    that was killed, and its number may since have gone to another process."""
    cmdline = Path(f"/proc/{pid}/cmdline")
    if not Path("/proc/self/cmdline").exists():  # no /proc here: trust the file
        return _alive(pid)
    try:
        argv = cmdline.read_bytes().decode("utf-8", "replace").split("\0")
    except OSError:
        return False
    return "cosim.cli" in argv and any(a.endswith(f"runs/{run_id}") for a in argv)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    return True


def _references(runs: Sequence[SweepRun]) -> dict[str, list[Config]]:
    """The run id of each reference run the profile-mode runs among `runs` need."""
    from cosim.dispatch.registry import policy_spec
    from cosim.forecast import PROFILE_MODES, reference_config

    out: dict[str, list[Config]] = {}
    for run in runs:
        c = run.config
        if c.dispatch.travel_times in PROFILE_MODES and not policy_spec(c.dispatch.policy).builtin:
            out.setdefault(reference_config(c).run_id(), []).append(c)
    return out


def _folder(out: Path, rows: Mapping[str, Mapping[str, Any]], run_id: str) -> Path:
    """Where run `run_id` of this sweep keeps its outputs (see `run_dir_of`)."""
    return run_dir_of(out, {**rows[run_id], "run_id": run_id})


def _adopt(waiting_for: Mapping[str, list[Config]], run_id: str, folder: Path) -> None:
    """Cache the profiles that wait for run `run_id`, complete in `folder` (its own
    sweep's or the one it was reused from)."""
    from cosim.forecast import adopt_reference
    from cosim.traffic.traversals import TRAVERSALS_FILE

    if not (folder / TRAVERSALS_FILE).is_file():
        return  # carried as a row only: the runs it would serve make their own reference
    for config in waiting_for.get(run_id, []):
        adopt_reference(config, folder)


def _ordered(sweep: Sweep, rows: Mapping[str, dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for run in sweep.runs:
        # Every varied column holds the run's own value, varied in its group or not.
        values = {k: getattr(getattr(run.config, k.split(".")[0]), k.split(".")[1])
                  for k in sweep.varied}  # fmt: skip
        row = {"run_id": run.run_id, "group": run.group, **values, **rows[run.run_id]}
        out.append(row)
    return out


def _write_rows(out: Path, sweep: Sweep, rows: Mapping[str, dict[str, Any]]) -> None:
    ordered = _ordered(sweep, rows)
    columns = [*FIRST_COLUMNS[:2], *sweep.varied, *FIRST_COLUMNS[2:]]
    extra = sorted({k for row in ordered for k in row} - set(columns))
    columns += extra
    write_csv_atomic(out / SWEEP_CSV, columns,
                     [[_cell(row.get(c, "")) for c in columns] for row in ordered])  # fmt: skip


def _cell(value: Any) -> Any:
    if isinstance(value, float) and math.isnan(value):
        return ""
    return value


def read_sweep_csv(path: str | Path) -> list[dict[str, str]]:
    """The rows of a `sweep.csv`."""
    import csv

    with open(path, newline="", encoding="utf-8") as stream:
        return list(csv.DictReader(stream))


def varied_keys(sweep_dir: str | Path) -> list[str]:
    """The varied keys of the sweep in `sweep_dir`, seeds last."""
    path = Path(sweep_dir) / SWEEP_JSON
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return [str(k) for k in data["varied"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{path}: not a sweep's record ({' '.join(str(exc).split())})") from exc
