"""The ``bench`` command groups, one module each; shared argument types below."""
from __future__ import annotations

import argparse

MAX_RUN_ID = 2 ** 63 - 1  # SQLite's largest INTEGER: run ids are its rowids


def run_id(text: str) -> int:
    """An argparse type: a run id, 1 .. 2**63 - 1 (a larger one cannot be in a run log)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a run id (a whole number), got {text!r}") from None
    if not 1 <= n <= MAX_RUN_ID:
        raise argparse.ArgumentTypeError(f"must be a run id from 1 to {MAX_RUN_ID}, got {text}")
    return n


def seed(text: str) -> int:
    """An argparse type: a plant seed, 0 .. 2**63 - 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if not 0 <= n <= MAX_RUN_ID:
        raise argparse.ArgumentTypeError(f"must be from 0 to {MAX_RUN_ID}, got {text}")
    return n
