"""The optics model's own errors. The model imports nothing of the application;
:mod:`bench.errors` re-exports these (``BenchError``, ``InputError``, ``UnreachableError``), so
``except bench.errors.InputError`` catches every bad input the model refuses and the CLI maps
them to exit code 2.

Also the input checks every public function of the model runs: real numbers only (complex,
string, bytes, object and bool arrays are refused, never coerced or warned about), vectors with
exactly three components.
"""
from __future__ import annotations

import numpy as np

EXIT_BAD_INPUT = 2


class ModelError(Exception):
    """Base of the model's errors (re-exported by the application as ``bench.errors.BenchError``)."""

    exit_code = EXIT_BAD_INPUT


class ModelInputError(ModelError, ValueError):
    """Bad input to the model: ``where`` names the function and argument."""

    exit_code = EXIT_BAD_INPUT

    def __init__(self, message: str, where: str | None = None):
        self.where = where
        self.message = message
        super().__init__(f"{where}: {message}" if where else message)


class UnreachableError(ModelInputError):
    """A target the mirror cannot point at (no real solution of the inverse, or no target-plane
    direction at all)."""


def real_array(x, where: str) -> np.ndarray:
    """``x`` as a numpy array of real numbers (integer or floating dtype, not copied); anything
    else (complex, str, bytes, bool, object, datetime ...) raises ``ModelInputError``."""
    if isinstance(x, (str, bytes)):
        raise ModelInputError(f"must be a real number or array, got the string {x!r}", where=where)
    try:
        arr = np.asarray(x)
    except (ValueError, TypeError) as exc:  # ragged nesting and the like
        raise ModelInputError(f"is not a numeric array ({exc})", where=where) from None
    if arr.dtype.kind not in "iuf":
        raise ModelInputError(f"must hold real numbers, got dtype {arr.dtype} "
                              f"({'complex' if arr.dtype.kind == 'c' else 'not a real number'})", where=where)
    return arr


def real_scalar(x, where: str) -> float:
    """A real Python float from a real scalar (0-d, int or float dtype); else ``ModelInputError``."""
    arr = real_array(x, where)
    if arr.ndim != 0:
        raise ModelInputError(f"must be a scalar, got shape {arr.shape}", where=where)
    return float(arr)


def vectors(x, where: str) -> np.ndarray:
    """Real ``(..., 3)`` array (float64, not copied when it already is one); a last axis of
    any other length raises ``ModelInputError``."""
    arr = real_array(x, where)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ModelInputError(f"must have shape (..., 3) (three components per vector), got {arr.shape}",
                              where=where)
    return arr.astype(np.float64, copy=False)
