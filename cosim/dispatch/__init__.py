"""Dispatch: from a snapshot of the fleet and the request pool to vehicle plans."""
