"""Link speeds over time: the smoothed per-link speeds the dispatcher plans on.

Pure numpy: the kernel supplies raw mean speeds and vehicle counts; this
module smooths them and summarizes the network's state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

MIN_SPEED_MPS = 0.5  # a standing queue still clears: keeps travel times finite


@dataclass
class SpeedSample:
    t_s: float
    vehicles: int
    speed_ratio: float  # vehicle-weighted mean of speed / free-flow speed over links
    loaded_links: int


@dataclass
class SpeedSampler:
    """Exponentially smoothed link speeds, one array aligned with the link graph.

    ``smoothing`` is the weight of each new reading; links without vehicles
    read as free flow.
    """

    free_flow_mps: NDArray[np.float64]
    smoothing: float = 0.5
    speeds_mps: NDArray[np.float64] = field(init=False)
    last_reading_mps: NDArray[np.float64] = field(init=False)  # the newest reading, unsmoothed
    history: list[SpeedSample] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not 0 < self.smoothing <= 1:
            raise ValueError("smoothing must be in (0, 1]")
        self.speeds_mps = self.free_flow_mps.copy()
        self.last_reading_mps = self.free_flow_mps.copy()

    def update(
        self, t_s: float, raw_mps: NDArray[np.float64], counts: NDArray[np.int64]
    ) -> NDArray[np.float64]:
        """Fold one reading in; returns the smoothed speeds.

        SUMO reports an empty link's current speed limit as its mean speed, which
        is free flow unless something (a variable speed sign) lowered it.
        """
        reading = np.clip(raw_mps, MIN_SPEED_MPS, self.free_flow_mps)
        self.last_reading_mps = reading
        self.speeds_mps = self.smoothing * reading + (1.0 - self.smoothing) * self.speeds_mps
        self.history.append(summarize(t_s, reading, counts, self.free_flow_mps))
        return self.speeds_mps


def summarize(
    t_s: float,
    reading_mps: NDArray[np.float64],
    counts: NDArray[np.int64],
    free_flow_mps: NDArray[np.float64],
) -> SpeedSample:
    """Network state of one reading: vehicles, vehicle-weighted speed ratio."""
    total = int(counts.sum())
    ratio = float(np.sum(counts * reading_mps / free_flow_mps) / total) if total else 1.0
    return SpeedSample(t_s, total, ratio, int(np.count_nonzero(counts)))
