"""Dispatch policies by name: the one list that configuration, the loop and the
policies read.

A policy is either ours (a `Dispatcher` over the controller's snapshot, with or
without the KL term) or one of SUMO's built-in taxi dispatchers, which then
runs instead of ours on the same scenario.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PolicySpec:
    name: str
    sumo_algorithm: str  # SUMO's --device.taxi.dispatch-algorithm ("traci": ours decides)
    kl_term: bool = False  # ours with the travel-demand term (needs regions and q)
    doc: str = ""

    @property
    def builtin(self) -> bool:
        """SUMO's own dispatcher, not ours."""
        return self.sumo_algorithm != "traci"


POLICIES: dict[str, PolicySpec] = {
    spec.name: spec
    for spec in (
        PolicySpec("dpgmm", "traci", kl_term=True, doc="ours, with the KL term over regions"),
        PolicySpec("reactive", "traci", doc="ours, without the KL term (Alonso-Mora et al.)"),
        PolicySpec("sumo:greedy", "greedy", doc="SUMO's greedy dispatcher"),
        PolicySpec("sumo:greedyShared", "greedyShared", doc="SUMO's greedy shared dispatcher"),
        PolicySpec("sumo:routeExtension", "routeExtension", doc="SUMO's route extension"),
    )
}


def policy_spec(name: str) -> PolicySpec:
    """The registered policy `name` (ValueError naming the known ones otherwise)."""
    try:
        return POLICIES[name]
    except KeyError:
        raise ValueError(
            f"unknown dispatch policy {name!r}; known: {', '.join(POLICIES)}"
        ) from None
