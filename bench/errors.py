"""Typed errors of the bench, each with the CLI exit code it maps to.

Exit codes: 0 criteria met, 1 criteria failed, 2 bad input, 3 device fault, 130 interrupted.
"""
from __future__ import annotations

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_DEVICE = 3
EXIT_INTERRUPTED = 130


# The optics model (bench.model) imports nothing of the application, so its errors are defined
# there and re-exported here: BenchError is the model's base error, InputError the model's
# input error (a ValueError), UnreachableError its subclass. Raising them here and catching them
# anywhere works alike for the model's errors and the application's own.
from bench.model.errors import ModelError as BenchError  # noqa: E402
from bench.model.errors import ModelInputError as InputError  # noqa: E402
from bench.model.errors import UnreachableError  # noqa: E402


class RunAborted(BenchError):
    """A run stopped before its end (device fault, stop request); the log says why."""

    exit_code = EXIT_DEVICE
