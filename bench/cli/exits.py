"""A run's result as the command's exit code: the one place that maps them (the engine
returns a :class:`~bench.run.result.RunResult`; the `bench` command and the pytest plugin,
the two front ends, ask here).

0 the run completed and its criteria hold, 1 they fail, 3 device fault or lost steps (or the
rig could not be closed), 4 storage fault, 130 stopped by the operator."""
from __future__ import annotations

from bench.errors import EXIT_DEVICE, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_STORAGE
from bench.run.result import Cause, RunResult

CODES = {
    Cause.STOPPED: EXIT_INTERRUPTED,
    Cause.DEVICE: EXIT_DEVICE,
    Cause.LOST_STEPS: EXIT_DEVICE,
    Cause.STORAGE: EXIT_STORAGE,
    Cause.CLOSE_FAILED: EXIT_DEVICE,
}


def exit_code(result: RunResult) -> int:
    """The exit code of a run: its cause's; closing the rig failing is a device fault
    whatever the run did (its motors may still be powered); a storage fault after the run
    counts only for a run that had nothing worse."""
    if Cause.CLOSE_FAILED in result.after:
        return EXIT_DEVICE
    if result.cause is not None:
        return CODES[result.cause]
    if result.after:
        return CODES[result.after[0]]
    return EXIT_OK if result.passed else EXIT_FAILED
