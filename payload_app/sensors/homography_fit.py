"""Estimating a camera's homography into the common plane from matched point pairs.

Pairs file: CSV with columns ``u_src, v_src, u_dst, v_dst`` (a header line is optional), or
JSON ``[[u_src, v_src, u_dst, v_dst], ...]``. Source points are native pixels of the camera
(distorted, as seen in its raw image); destination points are common-plane pixels. When the
camera has intrinsics and distortion, the source points are undistorted first, so the fitted
homography maps undistorted native pixels, as :mod:`payload_app.sensors.calibration` defines.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from payload_app.sensors.calibration import CameraCalibration


@dataclass(frozen=True, eq=False)
class HomographyFit:
    """A fitted homography (3, 3), its RANSAC inliers (N,) and the inliers' reprojection error (px)."""

    homography: np.ndarray
    inliers: np.ndarray
    rms_px: float
    max_px: float

    @property
    def n_pairs(self) -> int:
        return int(self.inliers.size)

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def load_pairs(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a pairs file -> (src (N, 2), dst (N, 2)) float64; ``ValueError`` naming the bad line."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{p}: cannot read pairs file: {exc}") from None
    rows: list[list[float]] = []
    if p.suffix.lower() == ".json":
        data = json.loads(text)
        data = data.get("pairs", data) if isinstance(data, dict) else data
        for i, row in enumerate(data):
            if not (isinstance(row, list) and len(row) == 4):
                raise ValueError(f"{p}: pair {i} is {row!r}; expected [u_src, v_src, u_dst, v_dst]")
            rows.append([float(v) for v in row])
    else:
        for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
            if not row or row[0].strip().startswith("#"):
                continue
            try:
                values = [float(v) for v in row]
            except ValueError:
                if lineno == 1:
                    continue  # header
                raise ValueError(f"{p}:{lineno}: {row!r} is not four numbers") from None
            if len(values) != 4:
                raise ValueError(f"{p}:{lineno}: {len(values)} values; expected u_src,v_src,u_dst,v_dst")
            rows.append(values)
    if len(rows) < 4:
        raise ValueError(f"{p}: {len(rows)} point pairs; a homography needs at least 4")
    arr = np.asarray(rows, np.float64)
    return arr[:, :2], arr[:, 2:]


def undistort_pixels(points_px: np.ndarray, camera: CameraCalibration | None) -> np.ndarray:
    """Distorted native pixels (N, 2) -> undistorted native pixels (same K), identity without distortion."""
    if camera is None or not camera.has_distortion:
        return points_px
    k = camera.k_matrix
    assert k is not None  # has_distortion implies a camera matrix
    pts = cv2.undistortPoints(points_px.reshape(-1, 1, 2), k, camera.dist_vector, P=k)
    return pts.reshape(-1, 2).astype(np.float64)


def reprojection_errors_px(homography: np.ndarray, src_px: np.ndarray, dst_px: np.ndarray) -> np.ndarray:
    """Euclidean distance (N,) in plane pixels between ``H @ src`` and ``dst``."""
    projected = cv2.perspectiveTransform(src_px.reshape(-1, 1, 2), homography).reshape(-1, 2)
    return np.asarray(np.linalg.norm(projected - dst_px, axis=1))


def fit_homography(
    src_px: np.ndarray,
    dst_px: np.ndarray,
    *,
    ransac_px: float = 3.0,
    camera: CameraCalibration | None = None,
) -> HomographyFit:
    """Fit with ``cv2.findHomography`` (RANSAC, threshold ``ransac_px`` plane pixels)."""
    if src_px.shape != dst_px.shape or src_px.ndim != 2 or src_px.shape[1] != 2:
        raise ValueError(f"point arrays must both be (N, 2); got {src_px.shape} and {dst_px.shape}")
    if len(src_px) < 4:
        raise ValueError(f"{len(src_px)} point pairs; a homography needs at least 4")
    if ransac_px <= 0:
        raise ValueError(f"ransac_px must be > 0, got {ransac_px}")
    src = undistort_pixels(src_px, camera)
    h, mask = cv2.findHomography(src, dst_px, cv2.RANSAC, ransac_px)
    if h is None:
        raise ValueError("no homography fits these pairs (degenerate: collinear or repeated points?)")
    inliers = mask.ravel().astype(bool)
    err = reprojection_errors_px(h, src[inliers], dst_px[inliers])
    return HomographyFit(h / h[2, 2], inliers, float(np.sqrt(np.mean(err**2))), float(err.max()))
