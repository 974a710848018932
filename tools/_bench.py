"""Helpers the benchmarks share: run a measurement in a fresh process, read its peak memory."""

from __future__ import annotations

import multiprocessing as mp
import resource
import subprocess
import sys
import time
from pathlib import Path
from queue import Empty
from typing import Any


def peak_rss_mb() -> float:
    """Largest resident set of this process or of any child it waited for, in MB."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, children) / 1024.0  # ru_maxrss is in KiB on Linux


def run_fresh(target: Any, *args: Any) -> dict[str, Any]:
    """target(*args, queue) in a spawned interpreter, so its peak memory is its own."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=target, args=(*args, queue))
    proc.start()
    while True:  # a child that dies never answers: do not wait for it forever
        try:
            result: dict[str, Any] = queue.get(timeout=5)
            break
        except Empty:
            if not proc.is_alive():
                raise RuntimeError(
                    f"{target.__name__} died with exit code {proc.exitcode}"
                ) from None
    proc.join()
    return result


def cosim_cli_run(
    out: str | Path, sets: list[str]
) -> tuple[subprocess.CompletedProcess[str], float]:
    """`cosim run --out OUT --set ...` in a new interpreter; the finished process and
    its wall time, interpreter start-up and the supervised child included."""
    args = [sys.executable, "-m", "cosim.cli", "run", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    started = time.perf_counter()
    done = subprocess.run(args, capture_output=True, text=True, check=False)
    return done, time.perf_counter() - started
