"""Demand: locations of interest, the synthetic evening rush, request files, and q."""
