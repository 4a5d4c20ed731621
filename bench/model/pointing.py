"""Optical scan angles <-> lines of sight, and the pointing error between two lines of sight.

Angles are computed from cross and dot products with atan2, never an inverse cosine: the errors of
interest (1e-10 … 1e-3 rad) survive to ~1e-6 relative. Lines of sight may have any length: each
is divided by its largest component before anything is squared, so 1e-200·v, v and 1e200·v give
the same answers. Work runs in blocks (bench.model._blocks): the peak memory of a call is its
outputs plus a few MB.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.model import _blocks
from bench.model._blocks import blocks, broadcast_vectors, scaled
from bench.model.errors import real_array, vectors

_HALF_PI = np.pi / 2  # rounds below π/2


def los_from_scan_angles(ew, ns) -> np.ndarray:
    """Unit line of sight, shape ``(..., 3)``, for optical angles ``ew``, ``ns`` (radians):
    ``s ∝ (tan ew, -1, tan ns)``, computed as ``(sin ew cos ns, -cos ew cos ns, cos ew sin ns)``.
    NaN where |ew| or |ns| is 90° or more (or NaN): no line of sight has those angles (the
    formula would give that of another pair: 150°, 150° would come back as -30°, -30°)."""
    ew = real_array(ew, "los_from_scan_angles ew")
    ns = real_array(ns, "los_from_scan_angles ns")
    try:
        ew, ns = np.broadcast_arrays(ew.astype(np.float64, copy=False), ns.astype(np.float64, copy=False))
    except ValueError:
        from bench.model.errors import ModelInputError
        raise ModelInputError(f"shapes ew {ew.shape}, ns {ns.shape} do not broadcast",
                              where="los_from_scan_angles") from None
    se, ce, sn, cn = np.sin(ew), np.cos(ew), np.sin(ns), np.cos(ns)
    s = np.stack([se * cn, -ce * cn, ce * sn], axis=-1)
    s /= np.sqrt(cn * cn + (ce * sn) ** 2)[..., None]
    behind = ~((np.abs(ew) < _HALF_PI) & (np.abs(ns) < _HALF_PI))  # NaN inputs too
    if np.any(behind):
        s[behind] = np.nan
    return s


def scan_angles(los) -> tuple:
    """Optical angles ``(ew, ns)`` (radians) of lines of sight ``los`` (..., 3), any length:
    ``ew = atan2(s_x, -s_y)``, ``ns = atan2(s_z, -s_y)``. Where -s_y <= 0 (no target-plane
    direction) at least one of them is ±90° or beyond: a pair that ``los_from_scan_angles`` and
    ``Mirror.inverse`` refuse. NaN for zero or non-finite vectors, and for an angle without a
    definition (s_x = s_y = 0 for ew, s_z = s_y = 0 for ns: atan2(0, 0) would say 0)."""
    s = vectors(los, "scan_angles los")
    ew = np.arctan2(s[..., 0], -s[..., 1])
    ns = np.arctan2(s[..., 2], -s[..., 1])
    fin = np.all(np.isfinite(s), axis=-1)
    flat = s[..., 1] == 0
    bad_ew = ~fin | (flat & (s[..., 0] == 0))
    bad_ns = ~fin | (flat & (s[..., 2] == 0))
    if np.any(bad_ew) or np.any(bad_ns):
        ew = np.where(bad_ew, np.nan, ew)
        ns = np.where(bad_ns, np.nan, ns)
    if np.ndim(ew) == 0:
        return ew[()], ns[()]
    return ew, ns


@dataclass(frozen=True)
class PointingError:
    """``total``: angle between the two lines of sight; ``ew``, ``ns``: optical angle of the
    first minus that of the second (radians, wrapped to (-π, π])."""

    total: np.ndarray
    ew: np.ndarray
    ns: np.ndarray


def _plane_diff(ya, xa, yb, xb):
    # angle(a) - angle(b) for 2-D vectors (x, y): atan2(cross(b, a), dot(b, a))
    return np.arctan2(xb * ya - yb * xa, xa * xb + ya * yb)


def _errors(a, b):
    """(total, ew, ns) of broadcastable (..., 3) blocks a, b, as new arrays."""
    a = scaled(a)
    b = scaled(b)
    cr = np.cross(a, b)
    tot = np.arctan2(np.sqrt(np.einsum("...i,...i->...", cr, cr)), np.einsum("...i,...i->...", a, b))
    ax, nay, az = a[..., 0], -a[..., 1], a[..., 2]
    bx, nby, bz = b[..., 0], -b[..., 1], b[..., 2]
    ew = _plane_diff(ax, nay, bx, nby)
    ns = _plane_diff(az, nay, bz, nby)
    # an angle without a definition (its plane projection is zero): NaN, not atan2(0, 0) = 0
    flat = (nay == 0) | (nby == 0)
    if flat.any():
        no_ew = flat & (((ax == 0) & (nay == 0)) | ((bx == 0) & (nby == 0)))
        no_ns = flat & (((az == 0) & (nay == 0)) | ((bz == 0) & (nby == 0)))
        ew, ns = np.where(no_ew, np.nan, ew), np.where(no_ns, np.nan, ns)
    return tot, ew, ns  # zero or non-finite vectors: NaN from scaled() throughout


def pointing_error(los_a, los_b) -> PointingError:
    """Pointing error of lines of sight ``los_a`` against ``los_b`` (..., 3, any length,
    broadcastable): ``total = atan2(|a×b|, a·b)``; ``ew``/``ns`` = differences of the optical
    angles of a and b, each from the cross/dot product in its own plane. NaN where a vector
    has no direction (zero or non-finite; atan2(0, 0) would say 0, a perfect hit), and
    ``ew``/``ns`` NaN where either line of sight's angle has no definition (zero projection
    on that plane).
    Raises ``ModelInputError`` for vectors without exactly three real components."""
    a = vectors(los_a, "pointing_error los_a")
    b = vectors(los_b, "pointing_error los_b")
    try:
        S = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    except ValueError:
        S = None
    if S is not None and math.prod(S) <= _blocks.CHUNK:  # one block: no output buffers to copy into
        tot, ew, ns = _errors(a, b)
    else:
        (ba, bb), S = broadcast_vectors([a, b], ("los_a", "los_b"), "pointing_error")  # raises if S is None
        tot, ew, ns = (np.empty(S) for _ in range(3))
        for idx in blocks(S):
            for out, r in zip((tot, ew, ns), _errors(ba[idx], bb[idx])):
                out[idx] = r
    f = (lambda v: v[()]) if tot.ndim == 0 else (lambda v: v)
    return PointingError(f(tot), f(ew), f(ns))
