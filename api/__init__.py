"""nrp: api."""
