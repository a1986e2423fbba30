"""Camera calibration: intrinsics, distortion, latency and the homography into the common plane.

A calibration file (TOML or JSON, ``config/calibration/*.toml``) holds one table per camera::

    [plane]                      # the common image plane (defaults: 391 x 301)
    width_px = 391
    height_px = 301

    [cameras.thermal]
    modality = "thermal"         # rgb | thermal | event
    width_px = 640               # native image size the calibration belongs to
    height_px = 512
    camera_matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]   # optional (pixels)
    dist_coeffs = [k1, k2, p1, p2, k3]                      # optional, OpenCV order; needs camera_matrix
    homography = [[...], [...], [...]]   # undistorted native pixel (u, v, 1) -> common-plane pixel
    latency_ms = 0.0             # data time stamp minus exposure mid-time

Pixel convention: OpenCV, (u right, v down), integer coordinates at pixel centres, in both the
native image and the common plane.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from payload_app.tomlcompat import tomllib
from payload_app.types import FRAME_HEIGHT_PX, FRAME_WIDTH_PX, Modality

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
IDENTITY: Matrix3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
_DIST_LENGTHS = (4, 5, 8, 12, 14)


class CalibrationError(ValueError):
    """A calibration file is missing, unreadable or invalid; one line per problem."""

    def __init__(self, problems: list[str]) -> None:
        super().__init__("\n".join(problems))
        self.problems = problems


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class PlaneCalibration(_Frozen):
    width_px: int = Field(FRAME_WIDTH_PX, gt=0, le=8192)
    height_px: int = Field(FRAME_HEIGHT_PX, gt=0, le=8192)


class CameraCalibration(_Frozen):
    """One camera: native size, optional intrinsics/distortion, homography to the plane, latency."""

    modality: Literal["rgb", "thermal", "event"]
    width_px: int = Field(gt=0, le=16384)
    height_px: int = Field(gt=0, le=16384)
    camera_matrix: Matrix3 | None = None
    dist_coeffs: tuple[float, ...] = ()
    homography: Matrix3 = IDENTITY
    latency_ms: float = Field(0.0, ge=-1000, le=1000)

    @field_validator("homography")
    @classmethod
    def _invertible(cls, h: Matrix3) -> Matrix3:
        m = np.asarray(h, float)
        if not np.isfinite(m).all():
            raise ValueError("homography has non-finite entries")
        det = float(np.linalg.det(m))
        if abs(det) < 1e-12 * max(1.0, float(np.abs(m).max()) ** 3):
            raise ValueError(f"homography is singular (det {det:.3g}); it must be invertible")
        return h

    @field_validator("camera_matrix")
    @classmethod
    def _intrinsics(cls, k: Matrix3 | None) -> Matrix3 | None:
        if k is None:
            return k
        if not (k[0][0] > 0 and k[1][1] > 0):
            raise ValueError(f"camera_matrix focal lengths must be > 0, got fx={k[0][0]}, fy={k[1][1]}")
        if tuple(k[2]) != (0.0, 0.0, 1.0):
            raise ValueError(f"camera_matrix last row must be [0, 0, 1], got {list(k[2])}")
        return k

    @field_validator("dist_coeffs")
    @classmethod
    def _dist_length(cls, d: tuple[float, ...]) -> tuple[float, ...]:
        if d and len(d) not in _DIST_LENGTHS:
            raise ValueError(f"dist_coeffs has {len(d)} values; allowed lengths: {_DIST_LENGTHS}")
        if not all(math.isfinite(v) for v in d):
            raise ValueError("dist_coeffs has non-finite entries")
        return d

    @model_validator(mode="after")
    def _dist_needs_matrix(self) -> CameraCalibration:
        if any(self.dist_coeffs) and self.camera_matrix is None:
            raise ValueError("dist_coeffs given without camera_matrix")
        return self

    @property
    def modality_flag(self) -> Modality:
        return Modality.parse(self.modality)

    @property
    def size_wh(self) -> tuple[int, int]:
        return (self.width_px, self.height_px)

    @property
    def homography_matrix(self) -> np.ndarray:
        """(3, 3) float64 mapping undistorted native pixels to common-plane pixels."""
        return np.asarray(self.homography, np.float64)

    @property
    def k_matrix(self) -> np.ndarray | None:
        return None if self.camera_matrix is None else np.asarray(self.camera_matrix, np.float64)

    @property
    def dist_vector(self) -> np.ndarray:
        return np.asarray(self.dist_coeffs, np.float64)

    @property
    def has_distortion(self) -> bool:
        return self.camera_matrix is not None and any(self.dist_coeffs)

    @property
    def latency_ns(self) -> int:
        return round(self.latency_ms * 1e6)


class RigCalibration(_Frozen):
    """All cameras of the payload and the common plane they are warped into."""

    plane: PlaneCalibration = Field(default_factory=PlaneCalibration)
    cameras: dict[str, CameraCalibration] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _one_camera_per_modality(self) -> RigCalibration:
        seen: dict[str, str] = {}
        for name, cam in self.cameras.items():
            if cam.modality in seen:
                raise ValueError(f"cameras {seen[cam.modality]!r} and {name!r} both have modality {cam.modality!r}")
            seen[cam.modality] = name
        return self

    @property
    def plane_size_wh(self) -> tuple[int, int]:
        return (self.plane.width_px, self.plane.height_px)

    def for_modality(self, modality: Modality) -> CameraCalibration | None:
        key = modality.names()[0]
        return next((c for c in self.cameras.values() if c.modality == key), None)


def identity_rig(size_wh: tuple[int, int] = (FRAME_WIDTH_PX, FRAME_HEIGHT_PX)) -> RigCalibration:
    """Three cameras already in the common plane (synthetic world, dataset replay)."""
    width, height = size_wh
    return RigCalibration(
        cameras={
            m: CameraCalibration(modality=m, width_px=width, height_px=height)  # type: ignore[arg-type]
            for m in ("rgb", "thermal", "event")
        }
    )


def _describe(source: str, exc: ValidationError) -> list[str]:
    out = []
    for e in exc.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        if e["type"] == "extra_forbidden":
            out.append(f"{source}: {loc}: unknown key; check the spelling")
        elif e["type"] == "missing":
            out.append(f"{source}: {loc}: required key is missing")
        else:
            out.append(f"{source}: {loc}: {e['msg']} (got {e.get('input')!r})")
    return out


def rig_from_mapping(data: dict[str, Any], source: str = "<calibration>") -> RigCalibration:
    try:
        return RigCalibration.model_validate(data)
    except ValidationError as exc:
        raise CalibrationError(_describe(source, exc)) from None


def load_calibration(path: str | Path) -> RigCalibration:
    """Load and validate a ``.toml`` or ``.json`` calibration file; :class:`CalibrationError` on problems."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationError([f"{p}: calibration file not found"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError([f"{p}: cannot read: {exc}"]) from None
    try:
        data = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CalibrationError([f"{p}: not valid {p.suffix.lstrip('.').upper() or 'TOML'}: {exc}"]) from None
    return rig_from_mapping(data, str(p))


def _toml_value(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(value)) if isinstance(value, float) else str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def calibration_to_toml(rig: RigCalibration, comment: str = "") -> str:
    """Serialise a rig as TOML (the inverse of :func:`load_calibration`)."""
    lines = [f"# {line}" for line in comment.splitlines()] if comment else []
    lines += ["[plane]", f"width_px = {rig.plane.width_px}", f"height_px = {rig.plane.height_px}"]
    for name, cam in rig.cameras.items():
        lines += ["", f"[cameras.{name}]"]
        for key, value in cam.model_dump(exclude_none=True).items():
            if key == "dist_coeffs" and not value:
                continue
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def save_calibration(rig: RigCalibration, path: str | Path, comment: str = "") -> None:
    p = Path(path)
    text = rig.model_dump_json(indent=2) if p.suffix.lower() == ".json" else calibration_to_toml(rig, comment)
    p.write_text(text, encoding="utf-8")
