"""nrp: sim."""
