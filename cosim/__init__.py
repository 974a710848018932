"""cosim: a shared mobility-on-demand fleet co-simulated with SUMO."""

__version__ = "0.1.0"
