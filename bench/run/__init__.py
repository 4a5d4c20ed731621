"""Running a scan: the rig opened from its file, the engine, stop and pause requests."""
