"""Input files read with bounds: rig, scene, profile and calibration files are small TOML
texts, so a file larger than ``MAX_INPUT_BYTES`` (``/dev/zero``, a log given by mistake), one
that is not UTF-8 (a binary file), or TOML nested deeper than the parser's recursion limit is
refused with a :class:`FileProblem` saying which, never read without end or parsed into a
``RecursionError``. Callers (the bench's configuration loader, the Modbus profile loader)
turn a problem into their own one-line error naming the file.
"""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

MAX_INPUT_BYTES = 1 << 20  # 1 MiB: the largest shipped file is a few KiB


class FileProblem(ValueError):
    """Why a file cannot be taken; ``line`` is the 1-based line where the text is at fault."""

    def __init__(self, message: str, line: int | None = None):
        super().__init__(message)
        self.line = line


def read_text(path, limit: int = MAX_INPUT_BYTES) -> str:
    """The UTF-8 text of ``path``, at most ``limit`` bytes (reads at most limit + 1)."""
    try:
        with open(Path(path), "rb") as fh:
            data = fh.read(limit + 1)
    except FileNotFoundError:
        raise FileProblem("no such file") from None
    except IsADirectoryError:
        raise FileProblem("is a directory, not a file") from None
    except OSError as exc:
        raise FileProblem(f"cannot read: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise FileProblem(f"larger than the {limit // 1024} KiB an input file may have "
                          f"(MAX_INPUT_BYTES = {limit})")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise FileProblem("not UTF-8 text (a TOML file must be UTF-8)", line) from None


def parse_toml(text: str) -> dict:
    """``text`` as TOML; a syntax error or too deep a nesting is a FileProblem with its line."""
    try:
        return tomllib.loads(text)
    except RecursionError:
        raise FileProblem("TOML nested too deeply (arrays or inline tables inside one "
                          "another beyond the parser's recursion limit)") from None
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\s*\(at line (\d+), column (\d+)\)$", msg)
        if m:
            raise FileProblem(f"TOML syntax error: {msg[:m.start()]} (column {m.group(2)})",
                              int(m.group(1))) from None
        m = re.search(r"\s*\(at end of document\)$", msg)
        if m:
            raise FileProblem(f"TOML syntax error: {msg[:m.start()]} (at end of file)",
                              text.count("\n") + 1) from None
        raise FileProblem(f"TOML syntax error: {msg}") from None


def load_toml(path, limit: int = MAX_INPUT_BYTES) -> dict:
    """:func:`read_text` then :func:`parse_toml`."""
    return parse_toml(read_text(path, limit))
