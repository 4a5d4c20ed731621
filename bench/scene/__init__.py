"""Reading scenes, rigs and calibration files; planning the frames; their coverage of the field."""
