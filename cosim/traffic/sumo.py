"""The SUMO kernel: the only module that imports libsumo.

One `SumoKernel` wraps one mesoscopic SUMO run: start, advance, read link
states in one batch, close. libsumo holds a single simulation per process,
so kernels are used one at a time (the class refuses a second while one runs).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import libsumo
import numpy as np
from numpy.typing import NDArray

from cosim.errors import CosimError
from cosim.network.netconvert import sumo_binary

MESO_OPTIONS = [
    "--mesosim", "true",
    # Lights and priority junctions hold vehicles only where links saturate:
    # with full junction control this network jams at a third of the traffic.
    "--meso-junction-control", "true",
    "--meso-junction-control.limited", "true",
    "--time-to-teleport", "300",
    "--ignore-route-errors", "true",
    "--no-step-log", "true",
    "--no-warnings", "true",
    "--duration-log.disable", "true",
]  # fmt: skip


@dataclass
class KernelStats:
    """Counts over the run so far."""

    loaded: int = 0
    inserted: int = 0
    arrived: int = 0
    teleports: int = 0


class SumoKernel:
    """A mesoscopic SUMO run on `net_path` with the given route files.

    Parameters
    ----------
    link_ids : the link graph's links; link states are read in this order.
    scale : SUMO's demand scale for the route files (0 = no vehicles).
    """

    _active: SumoKernel | None = None

    def __init__(
        self,
        net_path: str | Path,
        link_ids: Sequence[str],
        *,
        route_files: Sequence[str | Path] = (),
        begin_s: float = 0.0,
        end_s: float | None = None,
        scale: float = 1.0,
        seed: int = 0,
        extra_options: Sequence[str] = (),
    ) -> None:
        self.link_ids = list(link_ids)
        self.stats = KernelStats()
        options = _pairs(MESO_OPTIONS)
        options.update(
            {"--net-file": str(net_path), "--begin": repr(float(begin_s)), "--seed": str(seed),
             "--scale": repr(float(scale))}
        )  # fmt: skip
        if end_s is not None:
            options["--end"] = repr(float(end_s))
        if route_files:
            options["--route-files"] = ",".join(str(p) for p in route_files)
        options.update(_pairs(extra_options))  # the caller's value wins over ours
        self._cmd = [str(sumo_binary("sumo"))] + [x for kv in options.items() for x in kv]
        self._started = False

    def start(self) -> SumoKernel:
        if SumoKernel._active is not None:
            raise RuntimeError("a SUMO kernel is already running in this process")
        try:
            libsumo.start(self._cmd)
        except libsumo.TraCIException as exc:
            raise CosimError(f"SUMO refused to start: {exc}") from exc
        SumoKernel._active = self
        self._started = True
        return self

    def close(self) -> None:
        if self._started:
            libsumo.close()
            self._started = False
            SumoKernel._active = None

    def __enter__(self) -> SumoKernel:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def step_to(self, t_s: float) -> None:
        """Advance one second at a time up to `t_s`, counting insertions and teleports."""
        sim = libsumo.simulation
        while sim.getTime() < t_s - 1e-9:
            libsumo.simulationStep()
            self.stats.loaded += sim.getLoadedNumber()
            self.stats.inserted += sim.getDepartedNumber()
            self.stats.arrived += sim.getArrivedNumber()
            self.stats.teleports += sim.getStartingTeleportNumber()

    def link_states(self) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Mean speed (m/s) and vehicle count of every link, in `link_ids` order.

        On a link without vehicles SUMO's mean speed is its speed limit.
        """
        edge = libsumo.edge
        speeds = np.fromiter((edge.getLastStepMeanSpeed(e) for e in self.link_ids), np.float64)
        counts = np.fromiter((edge.getLastStepVehicleNumber(e) for e in self.link_ids), np.int64)
        return speeds, counts


def _pairs(options: Sequence[str]) -> dict[str, str]:
    """``["--opt", "value", ...]`` as a dict; every option must have a value."""
    if len(options) % 2:
        raise ValueError(f"SUMO options must come in --option value pairs: {list(options)}")
    return dict(zip(options[::2], options[1::2], strict=True))
