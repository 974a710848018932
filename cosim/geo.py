"""Geographic coordinates <-> network coordinates, as SUMO maps them.

SUMO stores a network's projection (``projParameter``, a PROJ string) and
the offset it added after projecting (``netOffset``); network x/y is the
projected point plus that offset. pyproj does the projection (sumolib uses it
for the same conversion).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosim.errors import NetworkError
from cosim.graph import LinkGraph


class Projection:
    """lon/lat (degrees) to network metres and back for one network."""

    def __init__(self, graph: LinkGraph) -> None:
        if graph.proj_parameter in ("!", ""):
            raise NetworkError(f"{graph.source}: network is not geo-referenced (no projection)")
        import pyproj

        self._proj = pyproj.Proj(graph.proj_parameter)
        self._offset = np.asarray(graph.net_offset, dtype=np.float64)

    def to_xy(self, lon: ArrayLike, lat: ArrayLike) -> NDArray[np.float64]:
        """(n, 2) network coordinates of the given lon/lat."""
        x, y = self._proj(np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64))
        return np.column_stack([np.atleast_1d(x), np.atleast_1d(y)]) + self._offset

    def to_lonlat(self, xy: ArrayLike) -> NDArray[np.float64]:
        """(n, 2) lon/lat of network points."""
        pts = np.atleast_2d(np.asarray(xy, dtype=np.float64)) - self._offset
        lon, lat = self._proj(pts[:, 0], pts[:, 1], inverse=True)
        return np.column_stack([lon, lat])
