"""`cosim run` under supervision: the epoch loop, and libsumo with it, runs in a
child process; this parent never imports libsumo.

libsumo runs SUMO inside the process that calls it, so a SUMO crash (a
segmentation fault, or `std::bad_alloc` from a corrupted reservation list)
ends that process and nothing in it can be caught. The child streams its
events to events.jsonl as they happen; when it ends, however it ends, the
parent builds summary.json, requests.csv and epochs.csv from them
(`cosim.results`). Exit statuses (`RunOutcome.exit_status`): 0 complete;
3 crashed (the child died by a signal or an uncaught error); 130 or 143
interrupted by SIGINT or SIGTERM, which the child answers by stopping SUMO
cleanly at the next simulation step. Bad input found in the child (a
request file, say) is re-raised here as the same one-line `CosimError`.
"""

from __future__ import annotations

import faulthandler
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from cosim._io import ensure_output_dir, write_text_atomic
from cosim.config import Config, dumps
from cosim.errors import CosimError

EXIT_CRASHED = 3
EXIT_SIGNAL_BASE = 128  # interrupted by signal N: 128 + N, as shells report it
CRASH_LOG = "crash.log"
_STOP_GRACE_S = 60.0  # how long an interrupted child may take to close SUMO


@dataclass(frozen=True)
class RunOutcome:
    summary: dict[str, Any]
    exit_status: int
    message: str  # one line: how the run ended


def _stop_with(parent: int, signum: int) -> None:
    """Have `signum` sent to this process when its parent dies (Linux): a `cosim run`
    killed outright must not leave SUMO running on, its outputs unwritten, beside the
    run a resumed sweep starts in the same folder."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    pr_set_pdeathsig = 1
    try:
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signum)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # it died before the request was made
        os.kill(os.getpid(), signum)


def _child(config: Config, out: str, progress: bool, sumo_options: list[str], conn: Any,
           parent: int) -> None:  # fmt: skip
    """The supervised process: the epoch loop with libsumo."""
    stopping = {"signal": 0}

    def stop(signum: int, _frame: FrameType | None) -> None:
        stopping["signal"] = signum

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    _stop_with(parent, signal.SIGTERM)
    # tqdm's default lock is a multiprocessing semaphore; a child killed while holding one
    # makes Python's resource tracker warn at exit. A thread lock serves one process.
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())
    # A crash inside SUMO kills this process with no Python exception to tell: faulthandler
    # writes the Python stack of that moment (which libsumo call, from where) to crash.log.
    crash_log = Path(out, CRASH_LOG)
    fault_stream = open(crash_log, "w", encoding="utf-8")  # noqa: SIM115  # held to the end
    faulthandler.enable(file=fault_stream)

    def no_fault_log() -> None:
        faulthandler.disable()
        fault_stream.close()
        if crash_log.exists() and crash_log.stat().st_size == 0:
            crash_log.unlink()

    try:
        from cosim.simulation import EpochLoop
        from cosim.traffic.sumo import SumoKernel

        # An error leaves SUMO as it is: its clean-up could crash before the error is told.
        SumoKernel.close_after_error = False
        loop = EpochLoop(config, out, progress=progress, sumo_options=sumo_options,
                         stop=lambda: bool(stopping["signal"]))  # fmt: skip
        status = loop.run()
        no_fault_log()
        conn.send(("done", status, stopping["signal"]))
    except CosimError as exc:
        no_fault_log()
        conn.send(("error", str(exc), 0))
        sys.exit(2)
    except BaseException as exc:  # the run is lost either way: say why, then die
        no_fault_log()
        crash_log.write_text(traceback.format_exc(), encoding="utf-8")
        conn.send(("crash", f"{type(exc).__name__}: {' '.join(str(exc).split())}", 0))
        sys.exit(1)
    # Everything is written and closed by now (the events, SUMO's outputs, the
    # traversals): the interpreter's own clean-up of the run's objects would only add
    # 0.47 s to the default run's wall time, for nothing anyone reads.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def run_supervised(
    config: Config, out_dir: str | Path, *, progress: bool = True,
    sumo_options: Sequence[str] = (),
) -> RunOutcome:  # fmt: skip
    """One co-simulation in a supervised child; the outputs are written whatever
    becomes of it (see the module docstring)."""
    from cosim.dispatch.registry import policy_spec
    from cosim.forecast import PROFILE_MODES, ensure_profile
    from cosim.results import clear_results, import_for_results, replay, write_results

    # Its reference run comes first (SUMO's own dispatchers plan on nothing of ours).
    if config.dispatch.travel_times in PROFILE_MODES and not policy_spec(
        config.dispatch.policy
    ).builtin:
        def reference(cfg: Config, where: Path) -> int:
            if progress and sys.stderr.isatty():
                print(f"cosim: the {config.dispatch.travel_times} mode's reference run "
                      f"(sim.seed = {cfg.sim.seed}, cached) goes first, into {where}",
                      file=sys.stderr)  # fmt: skip
            return run_supervised(cfg, where, progress=progress,
                                  sumo_options=sumo_options).exit_status  # fmt: skip

        ensure_profile(config, reference)
    started = time.perf_counter()
    out = ensure_output_dir(out_dir)
    clear_results(out)
    (out / CRASH_LOG).unlink(missing_ok=True)
    write_text_atomic(out / "config.toml", dumps(config))
    ctx = mp.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child, name="cosim-sumo",
                        args=(config, str(out), progress, list(sumo_options), send,
                              os.getpid()))  # fmt: skip
    received: dict[str, int] = {"signal": 0}

    def forward(signum: int, _frame: FrameType | None) -> None:
        if received["signal"] and child.pid is not None:
            child.kill()  # asked twice: stop now
        received["signal"] = signum
        if child.pid is not None and child.is_alive():
            # From a terminal the child has the SIGINT already (the process group gets
            # it); one sent to this process alone must reach it too. Twice is harmless.
            os.kill(child.pid, signum)

    previous = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    # The results' imports, meanwhile, on the core the child's SUMO leaves free.
    imports = threading.Thread(target=import_for_results, name="cosim-imports", daemon=True)
    try:
        child.start()
        send.close()
        imports.start()
        message: tuple[str, str, int] | None = None
        deadline = None
        while child.is_alive() or message is None:
            if receive.poll(0.2):
                try:
                    message = receive.recv()
                except EOFError:  # the child is gone and sent nothing (more)
                    break
            if received["signal"] and deadline is None:
                deadline = time.monotonic() + _STOP_GRACE_S
            if deadline is not None and time.monotonic() > deadline and child.is_alive():
                child.kill()
        child.join()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if imports.is_alive():
            imports.join()  # never leave an import half done at the interpreter's exit
    code = child.exitcode
    if message is not None and message[0] == "error":
        raise CosimError(message[1])
    run = replay(out)
    ended = run.ended
    extra_faults = {}
    if message is not None and message[0] == "done":
        status = message[1]
        signum = message[2] or received["signal"]
    elif ended is not None:  # SUMO died while closing, after the run's last event
        status, signum = ended.status, received["signal"]
        extra_faults["sumo_crashed_at_close"] = 1
    else:
        status, signum = "crashed", 0
    run, summary = write_results(
        out, status=status, max_wait_s=config.dispatch.max_wait_s,
        max_delay_s=config.dispatch.max_delay_s, wall_time_s=time.perf_counter() - started,
        figures=status != "crashed", extra_faults=extra_faults, run=run,
    )  # fmt: skip
    where = f"at {_clock(run.last_t_s)} simulated, phase {run.last_phase or 'setup'}"
    if status == "complete":
        return RunOutcome(summary, 0, "complete")
    if status == "interrupted":
        name = signal.Signals(signum).name if signum else "a stop request"
        return RunOutcome(summary, EXIT_SIGNAL_BASE + (signum or signal.SIGINT),
                          f"interrupted by {name} {where}; partial results in {out}")  # fmt: skip
    if code is not None and code < 0:
        why = f"killed by {signal.Signals(-code).name}"
        log = out / CRASH_LOG
        if log.exists() and log.stat().st_size:  # faulthandler's Python stack of the crash
            why += f"; its Python stack in {log}"
        else:  # SIGKILL, say: nothing could be written
            log.unlink(missing_ok=True)
    elif message is not None and message[0] == "crash":
        why = f"{message[1]} (traceback in {out / CRASH_LOG})"
    else:
        why = f"exit status {code}"
    line = f"the simulation crashed ({why}) {where}; partial results in {out}"
    return RunOutcome(summary, EXIT_CRASHED, line)


def _clock(t_s: float) -> str:
    if t_s != t_s:  # nan: nothing was simulated
        return "the start"
    t = int(t_s)
    return f"{t // 3600:02d}:{t // 60 % 60:02d}:{t % 60:02d}"
