"""nrp: kb."""
