"""Traffic: background vehicles, the SUMO kernel and link-speed sampling."""
