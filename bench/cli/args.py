"""The ``bench`` command groups, one module each; shared argument types below."""
from __future__ import annotations

import argparse

MAX_RUN_ID = 2 ** 63 - 1  # SQLite's largest INTEGER: run ids are its rowids


def _whole(text: str, lo: int, noun: str | None) -> int:
    """``text`` as a whole number in [lo, MAX_RUN_ID], else an ArgumentTypeError (``noun``:
    what the argument is, for the message)."""
    be = f"must be {noun}" if noun else "must be"
    try:
        n = int(text)
    except ValueError:
        kind = " (a whole number)" if noun else " a whole number"
        raise argparse.ArgumentTypeError(f"{be}{kind}, got {text!r}") from None
    if not lo <= n <= MAX_RUN_ID:
        raise argparse.ArgumentTypeError(f"{be} from {lo} to {MAX_RUN_ID}, got {text}")
    return n


def run_id(text: str) -> int:
    """An argparse type: a run id, 1 .. 2**63 - 1 (a larger one cannot be in a run log)."""
    return _whole(text, 1, "a run id")


def seed(text: str) -> int:
    """An argparse type: a plant seed, 0 .. 2**63 - 1."""
    return _whole(text, 0, None)


def parse_list(text: str, flag: str, *, bad_number: str, out_of_range, plural: str) -> list[float]:
    """A comma-separated list of distinct numbers; InputError naming ``flag`` otherwise:
    ``bad_number`` (formatted with the part) for what is not a number, ``out_of_range(v,
    part)`` the message for a value refused (None: accepted), ``plural`` what they are."""
    from bench.errors import InputError

    out = []
    for part in text.split(","):
        part = part.strip()
        try:
            v = float(part)
        except ValueError:
            raise InputError(bad_number.format(part=part), flag) from None
        why = out_of_range(v, part)
        if why is not None:
            raise InputError(why, flag)
        out.append(v)
    if not out or len(set(out)) != len(out):
        raise InputError(f"give one or more distinct {plural}", flag)
    return out
