"""nrp: synth."""
