"""Camera model and error model from the ``[geo]`` settings."""

from __future__ import annotations

from payload_app.geo.camera import CameraIntrinsics, CameraModel, CameraMount
from payload_app.geo.settings import GeoSettings
from payload_app.geo.uncertainty import ErrorModel


def build_camera(settings: GeoSettings) -> CameraModel:
    """Camera model from the ``[geo]`` settings (``fx_px`` given: explicit; else ``hfov_deg``)."""
    if settings.fx_px is not None:
        intrinsics = CameraIntrinsics(
            fx_px=settings.fx_px,
            fy_px=settings.fy_px if settings.fy_px is not None else settings.fx_px,
            cx_px=settings.cx_px if settings.cx_px is not None else (settings.width_px - 1) / 2.0,
            cy_px=settings.cy_px if settings.cy_px is not None else (settings.height_px - 1) / 2.0,
            width_px=settings.width_px,
            height_px=settings.height_px,
            dist=settings.dist,
        )
    else:
        intrinsics = CameraIntrinsics.from_hfov(settings.hfov_deg, settings.width_px, settings.height_px,
                                                settings.dist)
    mount = CameraMount(
        roll_deg=settings.mount_roll_deg,
        pitch_deg=settings.mount_pitch_deg,
        yaw_deg=settings.mount_yaw_deg,
        boresight_roll_deg=settings.boresight_roll_deg,
        boresight_pitch_deg=settings.boresight_pitch_deg,
        boresight_yaw_deg=settings.boresight_yaw_deg,
        offset_frd_m=settings.lever_arm_frd_m,
    )
    return CameraModel(intrinsics, mount)


def error_model(settings: GeoSettings) -> ErrorModel:
    yaw = settings.sigma_yaw_deg if settings.sigma_yaw_deg is not None else settings.sigma_attitude_deg
    return ErrorModel(
        sigma_pixel_px=settings.sigma_pixel_px,
        sigma_roll_deg=settings.sigma_attitude_deg,
        sigma_pitch_deg=settings.sigma_attitude_deg,
        sigma_yaw_deg=yaw,
        sigma_altitude_m=settings.sigma_altitude_m,
        sigma_timing_ms=settings.sigma_timing_ms,
    )
