"""Where a line of sight from a geostationary satellite meets the Earth (WGS84).

The satellite sits on the equator at ``sub_lon``, ``GEO_HEIGHT`` above the ellipsoid (the
GOES-R fixed grid's 35 786 023 m, so r = 42 164 160 m from the centre). The ray-ellipsoid
quadratic is solved in its stable form, so landing points stay accurate up to the limb.
"""
from __future__ import annotations

import math

import numpy as np

from bench.model import _blocks
from bench.model._blocks import blocks, scaled
from bench.model.errors import ModelInputError, real_array, real_scalar, vectors

WGS84_A = 6378137.0                 # m, equatorial radius
WGS84_F = 1.0 / 298.257223563       # flattening
WGS84_B = WGS84_A * (1.0 - WGS84_F)  # m, polar radius
GEO_HEIGHT = 35786023.0             # m above the equator (pyproj geos h of the GOES-R grid)
GEO_RADIUS = WGS84_A + GEO_HEIGHT   # m from the Earth's centre

# Rows give the satellite-frame (east, north, nadir) components of a mirror-frame LOS:
# docs/architecture.md §3 default mounting, east = +x, north = +z, nadir = -y.
DEFAULT_MOUNTING = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _check_mounting(mounting):
    if mounting is None:
        return DEFAULT_MOUNTING
    M = real_array(mounting, "earth_point mounting").astype(np.float64)
    if M.shape != (3, 3) or not np.all(np.isfinite(M)):
        raise ModelInputError(f"mounting must be a finite 3x3 matrix, got shape {M.shape}", where="earth_point mounting")
    # a matrix that is not a rotation would send the line of sight to another direction
    r = M.tolist()
    dev = max(abs(sum(r[i][k] * r[j][k] for k in range(3)) - (i == j)) for i in range(3) for j in range(3))
    det = (r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
           + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]))
    if not (dev <= 1e-9 and det > 0):
        raise ModelInputError(f"mounting must be a rotation matrix (orthonormal rows, det +1); "
                              f"|M Mᵀ - I| = {dev:.3g}, det = {det:.6g}", where="earth_point mounting")
    return M


def _block(s, M, sub_lon):
    s = scaled(s)  # largest component ±1: same direction, no overflow or underflow below
    loc = s @ M.T
    east, north, nadir = loc[..., 0], loc[..., 1], loc[..., 2]
    # Earth-centred frame turned by sub_lon: X to the sub-satellite point, Z north.
    # Satellite at (r, 0, 0); direction d = (-nadir, east, north). Scaling Z by a/b turns
    # the ellipsoid into the sphere of radius a.
    dx, dy, dz = -nadir, east, north
    k = WGS84_A / WGS84_B
    r = GEO_RADIUS
    qa = dx * dx + dy * dy + (dz * k) ** 2
    qb = r * dx                      # half the linear coefficient
    qc = r * r - WGS84_A * WGS84_A   # > 0: the satellite is outside
    with np.errstate(invalid="ignore", divide="ignore"):
        # disc = qb² - qa qc expanded: a² qa - r² (dy² + k² dz²). At the limb the two terms
        # cancel either way, but these are ~a² instead of ~r², so the cancellation costs
        # (r/a)² ≈ 44 times less precision.
        disc = WGS84_A * WGS84_A * qa - r * r * (dy * dy + (dz * k) ** 2)
        hit = (disc >= 0) & (qb < 0)
        q = -(qb - np.sqrt(np.where(hit, disc, np.nan)))  # qb < 0 on a hit: no cancellation
        t = qc / q                                        # the near root
        px = r + t * dx
        py = t * dy
        pz = t * dz
        lon = np.arctan2(py, px) + sub_lon
        lon = (lon + np.pi) % (2 * np.pi) - np.pi
        # geodetic latitude of a surface point: tan φ = z / ((1 - e²) p), 1 - e² = (b/a)²
        lat = np.arctan2(pz, (WGS84_B / WGS84_A) ** 2 * np.hypot(px, py))
    return np.where(hit, lat, np.nan), np.where(hit, lon, np.nan)


def earth_point(los, sub_lon: float = 0.0, mounting=None) -> tuple:
    """Geodetic ``(lat, lon)`` (radians) where lines of sight ``los`` (..., 3, mirror frame,
    any length) from a geostationary satellite at longitude ``sub_lon`` (radians) land; NaN
    where they miss the Earth (and for zero or non-finite vectors). ``mounting``: rotation
    matrix whose rows map a mirror-frame vector to its (east, north, nadir) components (default
    ``DEFAULT_MOUNTING``); a matrix that is not a rotation raises ``ModelInputError``, as do
    vectors without exactly three real components. Runs in blocks: peak memory is the outputs
    plus a few MB."""
    s = vectors(los, "earth_point los")
    M = _check_mounting(mounting)
    sub_lon = real_scalar(sub_lon, "earth_point sub_lon")
    if not np.isfinite(sub_lon):
        raise ModelInputError("sub_lon must be finite", where="earth_point")
    S = s.shape[:-1]
    if math.prod(S) <= _blocks.CHUNK:  # one block: no output buffers to copy into
        lat, lon = _block(s, M, sub_lon)
    else:
        lat, lon = np.empty(S), np.empty(S)
        for idx in blocks(S):
            lat[idx], lon[idx] = _block(s[idx], M, sub_lon)
    if lat.ndim == 0:
        return lat[()], lon[()]
    return lat, lon
