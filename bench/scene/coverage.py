"""Geometry the planner checks coverage with, in optical-angle space (ew, ns), radians.

Everything Earth-related takes ``mounting`` (3x3, rows map a mirror-frame vector to the
satellite's (east, north, nadir); a rotation, e.g. ``RigConfig.mounting``); ``None`` or the
default gives docs/architecture.md §3's default mounting (nadir -y, east +x, north +z) exactly.

- the Earth disk seen from geostationary orbit (WGS84 ellipsoid), as a polygon;
- a latitude/longitude sector mapped to (ew, ns) (geodetic -> ECEF -> vector from the
  satellite -> mirror frame);
- a frame's true footprint: the detector rectangle's edge points forward-modelled through
  the mirror at the frame's pose (rotated by the image rotation and distorted).
"""
from __future__ import annotations

import numpy as np
import shapely

from bench import model
from bench.errors import InputError
from bench.scene.config import DEFAULT_MOUNTING, EARTH_A_KM, EARTH_F, GEO_RADIUS_KM

EARTH_B_KM = EARTH_A_KM * (1.0 - EARTH_F)
_E2 = EARTH_F * (2.0 - EARTH_F)


# the model's own conversions between lines of sight (..., 3) and optical angles (ew, ns)
optical_angles = model.scan_angles
los_from_angles = model.los_from_scan_angles


def _to_default(mounting):
    """3x3 T with d_default = T @ s_mirror (T = DEFAULT^T M; the default is orthogonal), or
    None for the default mounting (callers then skip the product: bit-for-bit as before)."""
    if mounting is None:
        return None
    m = np.asarray(mounting, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise InputError("mounting must be a finite 3x3 matrix", "coverage mounting")
    d = np.asarray(DEFAULT_MOUNTING, dtype=float)
    if np.array_equal(m, d):
        return None
    return d.T @ m


def _from_default(los, t):
    """Default-mounting lines of sight (..., 3) -> the mounted mirror frame (s = T^T d)."""
    return los if t is None else los @ t


def hits_earth(los, mounting=None) -> np.ndarray:
    """True where a line of sight (..., 3, mirror frame) from GEO meets the ellipsoid."""
    d = np.asarray(los, dtype=float)
    t = _to_default(mounting)
    if t is not None:
        d = d @ t.T
    # scale z so the ellipsoid becomes a sphere of radius a centred at (0, -r, 0)
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2] * (EARTH_A_KM / EARTH_B_KM)
    dd = dx * dx + dy * dy + dz * dz
    # distance^2 from the centre to the ray's line: r^2 - (c.d)^2/|d|^2, with c = (0, -r, 0)
    cd = -GEO_RADIUS_KM * dy
    dist2 = GEO_RADIUS_KM ** 2 - cd * cd / dd
    return (cd > 0) & (dist2 <= EARTH_A_KM ** 2)


def earth_disk(n: int = 720, mounting=None) -> shapely.Polygon:
    """The Earth disk's outline in (ew, ns) rad as an n-gon (limb found by bisection in the
    default mounting's frame, then turned into the mounted mirror frame)."""
    phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    lo = np.zeros(n)
    hi = np.full(n, 0.2)  # 11.5 deg: beyond the limb (8.7 deg) in every direction
    c, s = np.cos(phi), np.sin(phi)
    for _ in range(60):  # vectorised bisection on the off-nadir angle
        mid = 0.5 * (lo + hi)
        los = np.stack([np.sin(mid) * c, -np.cos(mid), np.sin(mid) * s], axis=-1)
        inside = hits_earth(los)
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    los = np.stack([np.sin(lo) * c, -np.cos(lo), np.sin(lo) * s], axis=-1)
    ew, ns = optical_angles(_from_default(los, _to_default(mounting)))
    return shapely.Polygon(np.column_stack([ew, ns]))


def geodetic_los(lat, lon, sub_lon, mounting=None):
    """Geodetic (lat, lon) rad -> (lines of sight (..., 3) in the mirror frame, visible mask).

    Visible means on the side of the Earth facing the satellite (above its local horizon).
    """
    lat, lon = np.broadcast_arrays(np.asarray(lat, float), np.asarray(lon, float))
    sl, cl = np.sin(lat), np.cos(lat)
    nrad = EARTH_A_KM / np.sqrt(1.0 - _E2 * sl * sl)
    p = np.stack([nrad * cl * np.cos(lon), nrad * cl * np.sin(lon), nrad * (1 - _E2) * sl], -1)
    sat = GEO_RADIUS_KM * np.array([np.cos(sub_lon), np.sin(sub_lon), 0.0])
    v = p - sat
    east = np.array([-np.sin(sub_lon), np.cos(sub_lon), 0.0])
    up = np.array([np.cos(sub_lon), np.sin(sub_lon), 0.0])
    los = np.stack([v @ east, v @ up, v[..., 2]], axis=-1)
    los /= np.linalg.norm(los, axis=-1, keepdims=True)
    los = _from_default(los, _to_default(mounting))
    normal = np.stack([cl * np.cos(lon), cl * np.sin(lon), sl], -1)
    visible = np.einsum("...i,...i->...", sat - p, normal) > 0
    return los, visible


def sector_outline(lat_min, lat_max, lon_min, lon_max, sub_lon, n_edge: int = 200,
                   mounting=None):
    """A lat/lon sector's boundary in (ew, ns) rad -> (polygon, all boundary points visible)."""
    t = np.linspace(0.0, 1.0, n_edge, endpoint=False)
    lats = np.concatenate([np.full(n_edge, lat_min), lat_min + t * (lat_max - lat_min),
                           np.full(n_edge, lat_max), lat_max - t * (lat_max - lat_min)])
    lons = np.concatenate([lon_min + t * (lon_max - lon_min), np.full(n_edge, lon_max),
                           lon_max - t * (lon_max - lon_min), np.full(n_edge, lon_min)])
    los, visible = geodetic_los(lats, lons, sub_lon, mounting)
    ew, ns = optical_angles(los)
    return shapely.Polygon(np.column_stack([ew, ns])), bool(np.all(visible))


def detector_directions(frame_ew, frame_ns, n_side: int = 16):
    """Object-side unit directions (K, 3) of the detector rectangle's edge, counter-clockwise.

    At rest the pixel at optical offset (e, n) looks along (tan e, -1, tan n), so its
    object-side direction is (1, -tan e, tan n) (the rest mirror maps object +y to -x).
    """
    u = np.linspace(-0.5, 0.5, n_side, endpoint=False)
    e = np.concatenate([u, np.full(n_side, 0.5), -u, np.full(n_side, -0.5)]) * frame_ew
    n = np.concatenate([np.full(n_side, -0.5), u, np.full(n_side, 0.5), -u]) * frame_ns
    d = np.stack([np.ones_like(e), -np.tan(e), np.tan(n)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def footprints(los_centre, directions):
    """Footprint corners (N, K, 2) in (ew, ns) rad of frames whose centre line of sight is
    ``los_centre`` (N, 3), for object-side detector directions (K, 3).

    The mirror is a reflection P = I - 2 n n^T; since s = P x = x - 2 n_x n, its normal is
    n = (x - s)/|x - s|, so P follows from the centre line of sight alone.
    """
    s = np.asarray(los_centre, dtype=float)
    nrm = np.array([1.0, 0.0, 0.0]) - s
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    dots = np.einsum("nj,kj->nk", nrm, directions)
    img = directions[None, :, :] - 2.0 * dots[..., None] * nrm[:, None, :]
    ew, ns = optical_angles(img)
    return np.stack([ew, ns], axis=-1)


def grazing(los_centre, directions, min_depth: float = 1e-3):
    """(N,) True where some detector edge ray of a frame runs (nearly) parallel to or away
    from the target plane (-s_y < ``min_depth``): its footprint is not a proper polygon."""
    s = np.asarray(los_centre, dtype=float)
    nrm = np.array([1.0, 0.0, 0.0]) - s
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    dots = np.einsum("nj,kj->nk", nrm, directions)
    img_y = directions[None, :, 1] - 2.0 * dots * nrm[:, None, 1]
    return (-img_y < min_depth).any(axis=1)


def polygons(corners) -> np.ndarray:
    """Shapely polygons from corner arrays (N, K, 2)."""
    polys = shapely.polygons(np.asarray(corners, dtype=float))
    assert isinstance(polys, np.ndarray)  # (N, K, 2) corners: an array of N polygons, never one
    return polys
