"""The scene file and the calibration file as declared models (pydantic v2, strict;
drivers.schema). Degrees and seconds in the files, the unit in the key's name.

The region, the settle rule and the mirror are unions told apart by a key (``kind``,
``kind``, ``mode``; a ``[mirror]`` table with ``calibration`` is a third kind of mirror).
Checks between keys are model validators naming the key they blame; what needs the optics
model or other files (a valid gimbal, the calibration file itself, the plan's size) is
checked by :func:`bench.scene.config.load_scene` after the model.
"""
from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeAlias

from annotated_types import Len
from pydantic import AfterValidator, ConfigDict, Field, model_validator

from drivers.schema import Bounds, Expect, Strict, fail, tagged

# The seed instrument's optical field: 21 deg (N/S) x 23 deg (E/W).
FIELD_EW_DEG = 23.0
FIELD_NS_DEG = 21.0
MAX_FRAMES = 100_000
# Unidirectional approach: default overshoot past the target (mechanical deg, ~87 µrad: well
# above a stepper gear's backlash of tens of µrad, a short extra move)
APPROACH_OVERSHOOT_DEG = 0.005
APPROACH_OVERSHOOT_MAX_DEG = 0.5
# Angles up to pi rad (3.1e6 µrad: beyond it an angle between two lines of sight cannot go,
# so a larger limit is no limit); a frame time up to an hour.
CRITERION_MAX_URAD = math.pi * 1e6
# continuous E/W sweeps (scan.pattern = "sweep"): the defaults of the optional keys
SAMPLE_HZ_DEFAULT = 50.0        # encoder sampling rate along a row (the slowest shipped link carries ~95)
SAMPLE_HZ_MAX = 2000.0
RATE_MAX_DEG_S = 100.0          # optical deg/s; the rig's axis speed is checked at plan time
RATE_DEFAULT_SHARE = 0.9        # no rate_deg_s: 0.9 x the fastest the E/W axis can sweep the row
# largest encoder-minus-commanded angle a calibration file may give (µrad): 10 degrees
MAX_EMC_URAD = math.radians(10.0) * 1e6
MIRROR_MODES = ("planar", "y45", "x45", "general")


def _fmt(x: float) -> str:
    return f"{x:g}"


def _nonzero(v: list) -> list:
    if math.hypot(*v) < 1e-12:
        raise fail(None, "must be a non-zero vector")
    return v


Vector3 = Annotated[list[Annotated[float, Bounds()]], Len(3, 3), Expect("an array of three numbers", index=False),
                    AfterValidator(_nonzero)]


# --------------------------------------------------------------------------- mirror

class NamedMirror(Strict):
    """One of the nominal mirrors (docs/architecture.md §3)."""

    mode: Literal["planar", "y45", "x45"] = "planar"


class GeneralMirror(Strict):
    """A general gimbal: any outer axis, inner axis and rest normal, index offsets."""

    mode: Literal["general"]
    outer_axis: Vector3
    inner_axis: Vector3
    rest_normal: Vector3
    beta0_deg: Annotated[float, Bounds(-10.0, 10.0)] = 0.0
    alpha0_deg: Annotated[float, Bounds(-10.0, 10.0)] = 0.0


class CalibratedMirror(Strict):
    """The gimbal `bench calibrate` fitted: a calibration file, relative to the scene file."""

    calibration: str
    mode: Literal["general"] | None = None

    @model_validator(mode="before")
    @classmethod
    def _alone(cls, data):
        if isinstance(data, dict):
            for key, v in data.items():
                if key != "calibration" and not (key == "mode" and v == "general"):
                    raise fail(key, "cannot be given with calibration (the calibration file "
                                    "sets the gimbal)")
        return data


if TYPE_CHECKING:  # the checker sees the union; pydantic gets it with its discriminator
    Mirror: TypeAlias = NamedMirror | GeneralMirror | CalibratedMirror
else:
    Mirror = tagged("mode", {"planar": NamedMirror, "y45": NamedMirror, "x45": NamedMirror,
                             "general": GeneralMirror, "<calibration>": CalibratedMirror},
                    default="planar",
                    tag_of=lambda v: "<calibration>" if "calibration" in v else v.get("mode", "planar"))


# --------------------------------------------------------------------------- region

Lon = Annotated[float, Bounds(-180.0, 180.0)]
OpticalDeg = Annotated[float, Bounds(-89.0, 89.0)]


class _Region(Strict):
    sub_lon_deg: Lon | None = Field(None, description="sub-satellite longitude (deg): Earth "
                                                      "points are defined")


class _BoxLike(_Region):
    ew_min_deg: OpticalDeg
    ew_max_deg: OpticalDeg
    ns_min_deg: OpticalDeg
    ns_max_deg: OpticalDeg

    def _order(self, strict: bool) -> None:
        rel = ">" if strict else ">="
        for a in ("ew", "ns"):
            lo, hi = getattr(self, f"{a}_min_deg"), getattr(self, f"{a}_max_deg")
            if hi < lo or (strict and hi == lo):
                raise fail(f"{a}_max_deg", f"must be {rel} {a}_min_deg ({_fmt(lo)}), got {_fmt(hi)}")


class BoxRegion(_BoxLike):
    """A box of optical angles, covered by frames."""

    kind: Literal["box"]

    @model_validator(mode="after")
    def _box(self):
        self._order(True)
        return self


class GridRegion(_BoxLike):
    """points_ew x points_ns points spanning the box, one frame centred on each."""

    kind: Literal["grid"]
    points_ew: Annotated[int, Bounds(1, MAX_FRAMES)]
    points_ns: Annotated[int, Bounds(1, MAX_FRAMES)]

    @model_validator(mode="after")
    def _grid(self):
        self._order(False)
        n = self.points_ew * self.points_ns
        if n > MAX_FRAMES:
            raise fail("points_ns", f"grid of {self.points_ew} x {self.points_ns} = {n} points "
                                    f"exceeds the limit of {MAX_FRAMES}")
        return self


class FullDiskRegion(_Region):
    """The Earth disk seen from geostationary orbit."""

    kind: Literal["full_disk"]
    sub_lon_deg: Lon


class SectorRegion(_Region):
    """A geodetic latitude x longitude sector (may cross the antimeridian: 170 .. -170)."""

    kind: Literal["sector"]
    sub_lon_deg: Lon
    lat_min_deg: Annotated[float, Bounds(-90.0, 90.0)]
    lat_max_deg: Annotated[float, Bounds(-90.0, 90.0)]
    lon_min_deg: Lon
    lon_max_deg: Lon

    @model_validator(mode="after")
    def _sector(self):
        if self.lat_max_deg <= self.lat_min_deg:
            raise fail("lat_max_deg", f"must be > lat_min_deg ({_fmt(self.lat_min_deg)}), got "
                                      f"{_fmt(self.lat_max_deg)}")
        if self.lon_max_deg == self.lon_min_deg:
            raise fail("lon_max_deg", f"must differ from lon_min_deg ({_fmt(self.lon_min_deg)})")
        return self


class PointRegion(_Region):
    """One direction (optical angles), within the field."""

    kind: Literal["point"]
    ew_deg: Annotated[float, Bounds(-FIELD_EW_DEG / 2, FIELD_EW_DEG / 2)]
    ns_deg: Annotated[float, Bounds(-FIELD_NS_DEG / 2, FIELD_NS_DEG / 2)]


if TYPE_CHECKING:
    Region: TypeAlias = BoxRegion | FullDiskRegion | SectorRegion | PointRegion | GridRegion
else:
    Region = tagged("kind", {"box": BoxRegion, "full_disk": FullDiskRegion, "sector": SectorRegion,
                             "point": PointRegion, "grid": GridRegion})


# --------------------------------------------------------------------------- the rest

class Frame(Strict):
    """One frame's size (optical deg) and the overlap of neighbours; in a sweep, the
    detector's integration time (the frame is a time window of the row; default: the time the
    sweep takes to cross one frame width, ``ew_deg / scan.rate_deg_s``)."""

    ew_deg: Annotated[float, Bounds(0.0, FIELD_EW_DEG, lo_open=True)]
    ns_deg: Annotated[float, Bounds(0.0, FIELD_NS_DEG, lo_open=True)]
    overlap: Annotated[float, Bounds(0.0, 0.5, hi_open=True)] = 0.0
    integration_s: Annotated[float, Bounds(0.0, 60.0, lo_open=True)] | None = None


Look = Annotated[list[Annotated[float, Bounds(-45.0, 45.0)]], Len(2, 2), Expect("an array of two numbers",
                                                              index=False)]


class Scan(Strict):
    pattern: Literal["serpentine", "sweep"] = "serpentine"
    repeats: Annotated[int, Bounds(1, MAX_FRAMES)] = 1
    space_looks_deg: Annotated[list[Look], Expect("an array of [ew, ns] pairs")] = Field(
        default_factory=list, description="[ew, ns] optical deg of each space look")
    approach: Literal["direct", "positive", "negative"] = "direct"
    approach_overshoot_deg: Annotated[float, Bounds(0.0, APPROACH_OVERSHOOT_MAX_DEG, lo_open=True)] = \
        APPROACH_OVERSHOOT_DEG
    # continuous sweeps only (pattern = "sweep"); absent: the documented defaults
    rate_deg_s: Annotated[float, Bounds(0.0, RATE_MAX_DEG_S, lo_open=True)] | None = None
    sample_hz: Annotated[float, Bounds(0.0, SAMPLE_HZ_MAX, lo_open=True)] | None = None

    @model_validator(mode="after")
    def _sweep_keys(self):
        for key in ("rate_deg_s", "sample_hz"):
            if self.pattern != "sweep" and key in self.model_fields_set:
                raise fail(key, f'has no effect with pattern = "{self.pattern}"; set pattern = "sweep"')
        if self.pattern == "sweep" and self.approach != "direct":
            raise fail("approach", 'a sweep crosses its frames at speed: approach must be "direct" '
                                   'with pattern = "sweep"')
        return self

    @model_validator(mode="after")
    def _overshoot(self):
        if self.approach == "direct" and "approach_overshoot_deg" in self.model_fields_set:
            raise fail("approach_overshoot_deg", 'has no effect with approach = "direct"; set '
                                                 'approach = "positive" or "negative"')
        return self


class DwellSettle(Strict):
    """A fixed dwell after each move."""

    kind: Literal["dwell"] = "dwell"
    dwell_s: Annotated[float, Bounds(0.0, 60.0)] = 0.0


class EncoderSettle(Strict):
    """Encoder-stable within ``counts`` for ``dwell_s``, at most ``timeout_s``."""

    kind: Literal["encoder"]
    counts: Annotated[int, Bounds(0, 1_000_000)]
    timeout_s: Annotated[float, Bounds(0.0, 60.0, lo_open=True)]
    dwell_s: Annotated[float, Bounds(0.0, 60.0)] = 0.0

    @model_validator(mode="after")
    def _dwell(self):
        if self.dwell_s > self.timeout_s:
            raise fail("dwell_s", f"must be <= timeout_s ({_fmt(self.timeout_s)}), got "
                                  f"{_fmt(self.dwell_s)}")
        return self


if TYPE_CHECKING:
    Settle: TypeAlias = DwellSettle | EncoderSettle
else:
    Settle = tagged("kind", {"dwell": DwellSettle, "encoder": EncoderSettle}, default="dwell")


class LostSteps(Strict):
    threshold_counts: Annotated[int, Bounds(1, 10 ** 9)] = 400
    action: Literal["abort", "rehome"] = "abort"


Urad = Annotated[float, Bounds(0.0, CRITERION_MAX_URAD, lo_open=True)]


class Criteria(Strict):
    """Acceptance criteria (absent: not checked)."""

    max_urad: Urad | None = None
    rms_urad: Urad | None = None
    p9973_urad: Urad | None = None
    max_rotation_urad: Urad | None = None
    max_frame_time_s: Annotated[float, Bounds(0.0, 3600.0, lo_open=True)] | None = None
    # sweeps (pattern = "sweep"): per frame window, µrad (scenes/README.md)
    max_cross_scan_urad: Urad | None = None
    max_along_scan_urad: Urad | None = None
    max_smear_urad: Urad | None = None


class Output(Strict):
    stem: str | None = Field(None, description="file stem of the outputs (default: the name)")


class SceneModel(Strict):
    """A scene file: what to look at, with which frames, how to settle, what passes."""

    name: str | None = Field(None, description="default: the file's stem")
    description: str = ""
    mirror: Mirror = Field(default_factory=NamedMirror)
    region: Region
    frame: Frame
    scan: Scan = Field(default_factory=Scan)
    settle: Settle = Field(default_factory=DwellSettle)
    lost_steps: LostSteps = Field(default_factory=LostSteps)
    criteria: Criteria = Field(default_factory=Criteria)
    output: Output = Field(default_factory=Output)

    @model_validator(mode="after")
    def _sweep_only(self):
        if self.scan.pattern == "sweep":
            return self
        if "integration_s" in self.frame.model_fields_set:
            raise fail("frame.integration_s", 'has no effect with scan.pattern = '
                                              f'"{self.scan.pattern}"; set pattern = "sweep"')
        for key in ("max_cross_scan_urad", "max_along_scan_urad", "max_smear_urad"):
            if getattr(self.criteria, key) is not None:
                raise fail(f"criteria.{key}", 'judges sweeps only; set scan.pattern = "sweep"')
        return self


# --------------------------------------------------------------------------- calibration files

class CalibrationMirror(GeneralMirror):
    """The fitted gimbal, in the commanded frame."""

    @model_validator(mode="before")
    @classmethod
    def _general(cls, data):
        if isinstance(data, dict) and data.get("mode") != "general":
            raise fail("mode", f'must be "general" in a calibration file, got '
                               f'{data.get("mode")!r}')
        return data


class EncoderMinusCommanded(Strict):
    """Mean encoder-minus-commanded angle of the calibration run, µrad."""

    ns: Annotated[float, Bounds(-MAX_EMC_URAD, MAX_EMC_URAD)]
    ew: Annotated[float, Bounds(-MAX_EMC_URAD, MAX_EMC_URAD)]


_SHA256 = re.compile(r"[0-9a-f]{64}")


class CalibrationTable(Strict):
    """The fit's record: the keys below are checked, any other is provenance (free-form)."""

    model_config = ConfigDict(extra="allow")
    nominal_mode: Literal["planar", "y45", "x45", "general"]
    encoder_minus_commanded_urad: EncoderMinusCommanded | None = None
    rig_sha256: str | None = None
    rig_identity: dict[str, Any] | None = None

    @model_validator(mode="after")
    def _rig(self):
        if self.rig_sha256 is None and self.rig_identity is None:
            return self
        if self.rig_sha256 is None:
            raise fail("rig_sha256", "required key is missing")
        if not _SHA256.fullmatch(self.rig_sha256):
            raise fail("rig_sha256", f"must be 64 lower-case hex digits, got {self.rig_sha256!r}")
        if self.rig_identity is None:
            raise fail("rig_identity", "required key is missing")
        for k, v in self.rig_identity.items():
            if not isinstance(v, (str, int, float, bool, list)):
                raise fail(f"rig_identity.{k}", f"must be a plain value, got a {type(v).__name__}")
        return self


class CalibrationModel(Strict):
    """A calibration file (written by `bench calibrate`)."""

    mirror: CalibrationMirror
    calibration: CalibrationTable
