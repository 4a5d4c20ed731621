"""Typed errors of the bench, each with the CLI exit code it maps to.

Exit codes: 0 criteria met, 1 criteria failed, 2 bad input, 3 device fault, 4 storage fault
(the run log cannot be written or read: disk full, I/O error, read-only), 130 interrupted.
"""
from __future__ import annotations

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_DEVICE = 3
EXIT_STORAGE = 4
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


class StorageFault(BenchError):
    """The run log's storage failed: disk full, I/O error, read-only, cannot be opened.

    One line naming the log file and SQLite's (or the OS's) reason. Not bad input: the same
    command succeeds once there is space again (``bench scan --resume RUN`` finishes the run).
    """

    exit_code = EXIT_STORAGE

    def __init__(self, path, reason: str, doing: str | None = None, hint: str = ""):
        self.path, self.reason, self.doing = str(path), " ".join(str(reason).split()), doing
        what = f" ({doing})" if doing else ""
        super().__init__(f"storage fault: {self.path}: {self.reason}{what}{hint}")
