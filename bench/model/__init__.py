"""The optics model of the two-axis scan mirror (conventions: docs/architecture.md §3).

``Mirror`` (forward / inverse), ``pointing_error``, ``los_from_scan_angles``,
``scan_angles``, ``fov_range`` and ``earth_point``; radians throughout, numpy arrays of any
broadcastable shape.

- ``Mirror.forward(beta, alpha)`` returns a lazy result (``los``, ``trace_x``, ``trace_z``,
  ``ew``, ``ns``, ``rotation``, ``grazing``/``valid``); a grazing trace is ±inf, one behind
  the target plane NaN, and both are flagged in ``grazing``.
- ``Mirror.inverse(ew, ns, near=None, return_mask=False)`` returns ``(beta, alpha)``: a scalar
  target out of reach (no real solution, |ew| or |ns| >= 90°, grazing) raises
  ``UnreachableError``; arrays hold NaN there, and ``return_mask=True`` adds the boolean
  ``reachable`` array as a third element.
- Errors are the model's own (:mod:`bench.model.errors`, the model imports nothing of the
  application): ``ModelInputError`` (a ``ValueError``) for bad input (complex, strings, vectors
  without three components ...), ``UnreachableError`` its subclass; ``bench.errors`` re-exports
  them as ``InputError`` and ``UnreachableError``.
- Functions taking lines of sight accept any length (1e-200·v, v, 1e200·v alike).
- :mod:`bench.model.scalar`: the same numerics for one pose / one vector in plain floats
  (forward LOS and rotation, LOS from scan angles, pointing error, earth point), for per-frame
  use; tested equal to the array path (tests/model/test_scalar.py).
- float64 accuracy is absolute, ~1e-16 rad (a unit vector's last bit); float32
  (``dtype=np.float32``) is ~5e-7 rad, see :mod:`bench.model.mirror`.
"""
from bench.model._blocks import CHUNK
from bench.model.forward import GRAZING_EPS, Forward
from bench.model.mirror import Mirror, tilt, tilt_basis
from bench.model.pointing import PointingError, los_from_scan_angles, pointing_error, scan_angles

__all__ = [
    "CHUNK", "GRAZING_EPS", "Forward", "Mirror", "tilt", "tilt_basis",
    "PointingError", "los_from_scan_angles", "pointing_error", "scan_angles",
]
from bench.model.earth import DEFAULT_MOUNTING, GEO_HEIGHT, GEO_RADIUS, earth_point  # noqa: E402
from bench.model.fov import FovRange, fov_range  # noqa: E402
from bench.model.errors import ModelError, ModelInputError, UnreachableError  # noqa: E402

__all__ += ["DEFAULT_MOUNTING", "GEO_HEIGHT", "GEO_RADIUS", "earth_point", "FovRange", "fov_range",
            "ModelError", "ModelInputError", "UnreachableError"]
