"""Helpers the benchmarks share: run a measurement in a fresh process, read its peak memory."""

from __future__ import annotations

import multiprocessing as mp
import resource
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
