"""Blocks of a broadcast computation on lines of sight, for bounded memory.

``blocks(shape)`` yields index tuples that cut ``shape`` (the broadcast leading shape, without
the vectors' last axis) into pieces of at most ``CHUNK`` elements (or one row of the
trailing axes, when that is bigger); indexing a broadcast view with them gives views, so
no input is copied or broadcast out in full and the only arrays the size of the input are
the outputs.
"""
from __future__ import annotations

import math

import numpy as np

from bench.model.errors import ModelInputError

CHUNK = 16384


def broadcast_vectors(arrays, names, where):
    """Broadcast views ``(*S, 3)`` of ``arrays`` (each ``(..., 3)``) and ``S``."""
    try:
        S = np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
    except ValueError:
        raise ModelInputError("shapes " + ", ".join(f"{n} {a.shape}" for n, a in zip(names, arrays))
                              + " do not broadcast", where=where) from None
    return [np.broadcast_to(a, S + (3,)) for a in arrays], S


def blocks(shape, chunk: int | None = None):
    """Index tuples covering ``shape`` in C order, each block at most ``chunk`` elements (at
    least one index of the axis being cut)."""
    chunk = CHUNK if chunk is None else chunk
    d = len(shape)
    k = 0
    while k < d and math.prod(shape[k:]) > chunk:
        k += 1
    if k == 0:
        yield (Ellipsis,)
        return
    rows = max(1, chunk // max(1, math.prod(shape[k:])))
    for outer in np.ndindex(*shape[:k - 1]):
        for r in range(0, shape[k - 1], rows):
            yield outer + (slice(r, min(r + rows, shape[k - 1])),)


def scaled(v):
    """``v`` (..., 3) divided by its largest |component| (a positive factor: same direction),
    so that squares neither overflow nor underflow; NaN for the zero vector and for
    non-finite components (no direction)."""
    m = np.max(np.abs(v), axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / m
