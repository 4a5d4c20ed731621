"""Judging a run: pointing errors from the readings, verdicts, calibration fits."""
