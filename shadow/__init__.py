"""nrp: shadow."""
