"""SUMO's own output files, read without libsumo (the supervising parent reads them)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path


def personinfo_rides(path: Path) -> dict[str, tuple[float, float, str]]:
    """person -> (boarding, alighting, vehicle) of each finished taxi ride in SUMO's
    personinfo output: SUMO's own record of the pickups and dropoffs. A file cut
    short (SUMO died while writing it) gives the rides before the cut."""
    rides: dict[str, tuple[float, float, str]] = {}
    if not path.exists():
        return rides
    try:
        for _, elem in ET.iterparse(path):
            if elem.tag == "personinfo":
                for ride in elem.iter("ride"):
                    if ride.get("vehicle") and ride.get("arrival") not in (None, "-1", "-1.00"):
                        rides[elem.get("id", "")] = (float(ride.get("depart", "nan")),
                                                     float(ride.get("arrival", "nan")),
                                                     ride.get("vehicle", ""))  # fmt: skip
                elem.clear()
    except ET.ParseError:
        pass  # the rides read so far stand
    return rides
