"""Chunks and blocks of a broadcast computation, for bounded memory and cache-sized work.

``Chunks`` flattens the broadcast inputs of the mirror's forward and inverse and gives
per-chunk buffers of at most ``CHUNK`` elements (``finish`` reshapes a flat output).
``blocks(shape)`` yields index tuples that cut ``shape`` (the broadcast leading shape, without
the vectors' last axis) into pieces of at most ``CHUNK`` elements (or one row of the
trailing axes, when that is bigger); indexing a broadcast view with them gives views, so
no input is copied or broadcast out in full and the only arrays the size of the input are
the outputs.
"""
from __future__ import annotations

import math

import numpy as np

from bench.model.errors import ModelInputError, real_array

CHUNK = 16384  # elements per chunk (or block): the inverse's ~30 float64 buffers (4 MB) stay near L2; 8-64 K measured within 10%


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


class Chunks:
    """Flattened broadcast inputs and per-chunk buffers for one call."""

    def __init__(self, arrays, dtype, where="Mirror", names=None):
        names = names or [f"argument {k}" for k in range(len(arrays))]
        arrays = [real_array(x, f"{where} {nm}") for x, nm in zip(arrays, names)]
        try:
            self.shape = np.broadcast_shapes(*(x.shape for x in arrays))
        except ValueError:
            raise ModelInputError("shapes " + ", ".join(f"{nm} {x.shape}" for nm, x in zip(names, arrays))
                                  + " do not broadcast", where=where) from None
        self.size = int(np.prod(self.shape, dtype=np.int64))
        self.dtype = dtype
        flat = []
        for x in arrays:
            if x.shape == self.shape:
                flat.append(np.ascontiguousarray(x, dtype=dtype).reshape(-1))
            else:
                flat.append(np.ascontiguousarray(np.broadcast_to(x.astype(dtype, copy=False), self.shape)).reshape(-1))
        self.flat = flat
        self.m = max(1, min(self.size, CHUNK))

    def buffers(self, k):
        return [np.empty(self.m, self.dtype) for _ in range(k)]

    def ranges(self):
        for i in range(0, self.size, CHUNK):
            j = min(i + CHUNK, self.size)
            yield i, j


def finish(arr, shape):
    """Reshape a flat output to ``shape`` (a 0-d result becomes a numpy scalar)."""
    arr = arr.reshape(shape)
    return arr[()] if shape == () else arr
