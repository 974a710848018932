"""Road networks: import from OSM or SUMO files, and the Ann Arbor-style generator."""

from cosim.network.importer import build_from_plain, import_network

__all__ = ["build_from_plain", "import_network"]
