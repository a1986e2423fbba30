"""RFP/1 network cameras against the simulated rig over real loopback TCP: timestamps from the
cameras' own (offset, skewed) clocks mapped to local time, Y16 kept, EVT 3.0 decoded and binned."""

from __future__ import annotations

import socket
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from payload_app.sensors import rfp
from payload_app.sensors.camera import CameraError
from payload_app.sensors.camera_clock import CameraClockFit
from payload_app.sensors.events import EventArrays
from payload_app.sensors.rfp_camera import RfpEventCamera, RfpFrameCamera
from payload_app.sensors.settings import EventCameraSettings, NetworkCameraSettings
from payload_app.types import Modality
from sitl.cameras.evt3_encode import events_from_polarity_frame
from sitl.cameras.rig import CameraRig, SimCameraClock

H, W = 60, 80


def _render(t_mono_ns: int) -> tuple[np.ndarray, np.ndarray, EventArrays]:
    k = (t_mono_ns // 1_000_000) % 200
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = k
    thermal = np.full((H, W), 30_000 + k, np.uint16)  # needs all 16 bits
    event = np.full((H, W), 128, np.uint8)
    event[10:20, 10:40] = 255
    event[40:50, 30:70] = 1
    # an ON and an OFF block of events over the 20 ms window around the exposure
    x, y, p, t = events_from_polarity_frame(event, -10_000, 10_000, np.random.default_rng(t_mono_ns))
    return rgb, thermal, EventArrays(x, y, p, t)


def _clocks() -> dict[str, SimCameraClock]:
    epoch = time.monotonic_ns()
    # large offsets (the 24-bit EVT time wraps many times), skews of tens of ppm either way
    return {"rgb": SimCameraClock(7 * 10**12 + 123_456_789, 60.0, epoch),
            "thermal": SimCameraClock(-(10**11), -45.0, epoch),
            "event": SimCameraClock(3 * 10**12 + 987_654_321, 35.0, epoch)}


def test_clock_fit_recovers_offset_and_skew_from_noisy_exchanges() -> None:
    rng = np.random.default_rng(1)
    fit = CameraClockFit()
    offset, skew = 5 * 10**12, 50e-6
    errs = []
    for i in range(200):
        t1 = 10**9 + i * 100_000_000
        d_up, d_down = rng.exponential(100_000, 2) + (5e6 if i % 7 == 0 else 0)  # delay spikes
        t2 = round(offset + (t1 + d_up) * (1 + skew))
        t3 = t2 + 20_000
        t4 = round(t1 + d_up + 20_000 / (1 + skew) + d_down)
        fit.add_exchange(t1, t2, t3, t4)
        cam = round(offset + (t1 + 5e7) * (1 + skew))
        if i > 20:
            errs.append(abs((fit.local_ns(cam) or 0) - (t1 + 5e7)))
    assert np.percentile(errs, 95) < 200_000  # 0.2 ms
    assert abs(fit.skew_ppm - 50.0) < 5.0


def test_frames_carry_the_camera_exposure_time_mapped_to_local_time() -> None:
    settings = NetworkCameraSettings(clock_rate_hz=50.0, frame_timeout_ms=10_000.0)
    with CameraRig(_render, shape_hw=(H, W), latency_ms=3.0, clocks=_clocks()) as rig:
        rgb = RfpFrameCamera(rig.urls["rgb"], Modality.RGB, settings)
        thermal = RfpFrameCamera(rig.urls["thermal"], Modality.THERMAL, settings)
        rgb.open()
        thermal.open()
        try:
            errors_ms: list[float] = []
            pool = ThreadPoolExecutor(2)  # both triggers at once, as the frame source fires them
            for _ in range(40):
                t = time.monotonic_ns()
                f_rgb, f_th = pool.map(lambda cam, t=t: cam.read(t), (rgb, thermal))
                truth = next(e for e in rig.exposures if e.tags.get("rgb") == t)
                assert truth.tags.get("thermal") == t  # one shared exposure for both
                errors_ms += [abs(f.t_mono_ns - truth.t_exposure_mono_ns) / 1e6 for f in (f_rgb, f_th)]
                assert f_th.image.dtype == np.uint16 and int(f_th.image[0, 0]) >= 30_000
                assert f_rgb.image.shape == (H, W, 3)
                time.sleep(0.05)
        finally:
            pool.shutdown()
            rgb.close()
            thermal.close()
    assert float(np.percentile(errors_ms, 95)) < 1.0, errors_ms
    assert f_rgb.t_mono_ns - t > 2_000_000  # the exposure, not the trigger


def test_event_camera_decodes_windows_and_bins_the_evt3_stream() -> None:
    settings = NetworkCameraSettings(clock_rate_hz=50.0)
    event = EventCameraSettings(sensor_width_px=W, sensor_height_px=H, read_timeout_ms=2000.0, window_ms=20.0)
    with CameraRig(_render, shape_hw=(H, W), latency_ms=0.0, clocks=_clocks(), event_window_ms=20.0,
                   background_hz=500.0) as rig:
        cam = RfpEventCamera(rig.urls["event"], settings, event)
        cam.open()
        try:
            frames = []
            for _ in range(5):
                frames.append(cam.read(time.monotonic_ns()))
                time.sleep(0.1)
        finally:
            cam.close()
    assert cam.events.events_decoded > 5 * 300 * 3  # every window's events arrived
    assert cam.events.clock_mode == "external"
    for f in frames[1:]:
        assert f.modality == Modality.EVENT and f.image.shape == (H, W)
        assert f.image[10:20, 10:40].mean() > 200  # ON block
        assert f.image[40:50, 30:70].mean() < 60  # OFF block
        assert abs(float(f.image[25:35, :].mean()) - 128) < 10  # elsewhere only sparse noise


def test_bad_endpoint_and_a_peer_that_is_not_rfp_give_camera_errors() -> None:
    with pytest.raises(ValueError, match="allowed"):
        NetworkCameraSettings(rgb_url="http://camera")
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    cam = RfpFrameCamera(f"tcp:127.0.0.1:{port}", Modality.RGB, NetworkCameraSettings(connect_timeout_ms=500))
    import threading

    def liar() -> None:
        c, _ = srv.accept()
        c.sendall(b"HTTP/1.1 200 OK\r\n\r\n" + b"x" * 32)
        time.sleep(0.5)
        c.close()

    threading.Thread(target=liar, daemon=True).start()
    with pytest.raises(CameraError, match="magic"):
        cam.open()
    srv.close()
    with pytest.raises(CameraError, match="cannot open"):
        cam.open()  # nobody listens any more
    with pytest.raises(rfp.ProtocolError, match="pixel bytes"):
        rfp.unpack_frame(rfp.FRAME.pack(0, 0, 0, 0, 0, 4, 4, 1, 0, 0, 12) + b"\0" * 10)


def test_clock_fit_equals_the_filter_it_documents() -> None:
    """Offset and skew from the samples whose round trip is within the window's 20 % quantile."""
    rng = np.random.default_rng(5)
    fit = CameraClockFit(window=64)
    pairs = []
    for k in range(200):
        t1 = 10_000_000_000 + k * 100_000_000
        rtt = int(rng.integers(50_000, 2_000_000))
        t2 = round((t1 + rtt // 2) * (1 + 40e-6)) + 7_000_000  # camera 40 ppm fast, offset 7 ms
        fit.add_exchange(t1, t2, t2 + 1000, t1 + rtt + 1000)
        pairs.append(((t2 + t2 + 1000) // 2, (t1 + t1 + rtt + 1000) // 2, rtt))
    window = pairs[-64:]
    cut = np.quantile([r for _, _, r in window], 0.2)
    kept = [(c, loc) for c, loc, r in window if r <= cut]
    cam_ref, local_ref, _ = min(window, key=lambda p: p[2])
    slope, intercept = np.polyfit([c - cam_ref for c, _ in kept], [loc - local_ref for _, loc in kept], 1)
    probe = pairs[-1][0] + 50_000_000
    assert fit.local_ns(probe) == local_ref + round(intercept + slope * (probe - cam_ref))
    assert abs(fit.skew_ppm - 40.0) < 2.0
