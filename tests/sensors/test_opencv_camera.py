"""OpenCV cameras from real files: an MJPG AVI for RGB, a 16-bit PNG sequence for Y16 thermal; AGC."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from payload_app.sensors.agc import ThermalAgc, agc_linear, percentile_limits
from payload_app.sensors.camera import CameraError
from payload_app.sensors.opencv_camera import OpenCVCamera, thermal_counts
from payload_app.sensors.settings import AgcSettings, OpenCVCameraSettings
from payload_app.types import Modality


def _write_avi(path: Path, n: int) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    assert writer.isOpened()
    for i in range(n):
        bgr = np.zeros((48, 64, 3), np.uint8)
        bgr[:, :, 2] = 200  # red in OpenCV's BGR order
        bgr[:, : 8 * (i + 1), 0] = 255  # a blue bar that grows each frame
        writer.write(bgr)
    writer.release()


def test_rgb_from_mjpg_avi_is_rgb_ordered_and_stamped(tmp_path: Path) -> None:
    path = tmp_path / "rgb.avi"
    _write_avi(path, 3)
    cam = OpenCVCamera(OpenCVCameraSettings(device=str(path)), Modality.RGB, latency_ns=5_000_000)
    cam.open()
    frames = [cam.read(0) for _ in range(3)]
    for i, f in enumerate(frames):
        assert f.image.shape == (48, 64, 3) and f.image.dtype == np.uint8 and f.seq == i
        assert abs(int(f.image[24, 60, 0]) - 200) < 20  # red is channel 0
        assert (f.image[:, : 8 * (i + 1), 2] > 200).mean() > 0.9  # the bar is blue, channel 2
    assert frames[0].t_mono_ns < frames[1].t_mono_ns
    with pytest.raises(CameraError, match="end of stream"):
        cam.read(0)
    cam.close()


def test_thermal_y16_from_16_bit_png_sequence(tmp_path: Path) -> None:
    ramp = (np.arange(12 * 16, dtype=np.uint16).reshape(12, 16) * 97 + 20_000).astype(np.uint16)
    for i in range(2):
        cv2.imwrite(str(tmp_path / f"t_{i:03d}.png"), ramp + i)
    settings = OpenCVCameraSettings(device=str(tmp_path / "t_%03d.png"), y16=True)
    cam = OpenCVCamera(settings, Modality.THERMAL)
    cam.open()
    f = cam.read(0)
    assert f.image.dtype == np.uint16 and np.array_equal(f.image, ramp)
    assert np.array_equal(cam.read(0).image, ramp + 1)
    cam.close()


def test_y16_layouts() -> None:
    counts = np.array([[1, 258], [65535, 4096]], np.uint16)
    as_pairs = counts.view(np.uint8).reshape(2, 2, 2)
    flat = counts.view(np.uint8).reshape(1, 8)
    assert np.array_equal(thermal_counts(counts, None), counts)
    assert np.array_equal(thermal_counts(as_pairs, None), counts)
    assert np.array_equal(thermal_counts(flat, (2, 2)), counts)
    with pytest.raises(ValueError, match="width_px/height_px"):
        thermal_counts(flat, None)


def test_bad_devices() -> None:
    with pytest.raises(CameraError, match="does not exist"):
        OpenCVCamera(OpenCVCameraSettings(device="/tmp/nope.avi"), Modality.RGB).open()
    with pytest.raises(ValueError, match="needs a device"):
        OpenCVCamera(OpenCVCameraSettings(), Modality.RGB)
    with pytest.raises(ValueError, match="RGB or THERMAL"):
        OpenCVCamera(OpenCVCameraSettings(device="x"), Modality.EVENT)
    with pytest.raises(CameraError, match="not open"):
        OpenCVCamera(OpenCVCameraSettings(device="x"), Modality.RGB).read(0)


def test_percentile_agc_stretches_and_clips() -> None:
    rng = np.random.default_rng(0)
    counts = rng.integers(30_000, 31_000, (64, 80)).astype(np.uint16)
    counts[0, 0], counts[0, 1] = 0, 65535  # outliers must not set the range
    low, high = percentile_limits(counts, 1.0, 99.0)
    assert 30_000 <= low < 30_030 and 30_970 < high <= 31_000
    out = agc_linear(counts, low, high)
    assert out.dtype == np.uint8 and out[0, 0] == 0 and out[0, 1] == 255
    assert 100 < out.mean() < 155
    flat = agc_linear(np.full((4, 4), 1000, np.uint16), 1000, 1000, min_span_counts=64)
    assert (flat == 128).all()  # a uniform scene stays mid-grey, not noise-amplified
    with pytest.raises(ValueError, match="uint16"):
        percentile_limits(counts.astype(np.int32), 1, 99)


def test_agc_smooths_limits_over_time() -> None:
    agc = ThermalAgc(AgcSettings(smoothing=0.5))
    agc(np.linspace(1000, 2000, 100).astype(np.uint16).reshape(10, 10))
    first = agc.limits
    agc(np.linspace(3000, 4000, 100).astype(np.uint16).reshape(10, 10))
    assert first is not None and agc.limits is not None
    assert first[0] < agc.limits[0] < 3000  # moved half way, not jumped
    eight_bit = np.zeros((3, 3), np.uint8)
    assert agc(eight_bit) is eight_bit


def test_exposure_time_prefers_a_plausible_driver_stamp() -> None:
    from payload_app.sensors.opencv_camera import exposure_time_ns

    rx = 50_000_000_000  # 50 s of monotonic time
    assert exposure_time_ns(rx, 49_980.0, 5_000_000) == 49_975_000_000  # V4L2 stamp 20 ms earlier
    assert exposure_time_ns(rx, None, 5_000_000) == rx - 5_000_000  # no driver stamp
    assert exposure_time_ns(rx, 33.3, 0) == rx  # a file position, not a clock
    assert exposure_time_ns(rx, 50_010.0, 0) == rx  # in the future: rejected
