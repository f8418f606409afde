"""nrp: the workcell scenes (MJCF + semantic map) and their generator, build_scenes."""
