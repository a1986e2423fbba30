"""Encoders: domain values -> MAVLink bytes -> decoded fields (real pymavlink packing)."""

from __future__ import annotations

import math
from typing import Any

import pytest

from payload_app.mavlink.dialect import load_dialect
from payload_app.report import encoders as enc
from tests.report.factories import LAT0_DEG, make_frame_set, make_track

D = load_dialect("payload_app")


def roundtrip(msg: Any) -> Any:
    tx, rx = D.MAVLink(None, 1, 191), D.MAVLink(None)
    buf = bytes(msg.pack(tx))
    assert len(buf) <= enc.wire_bytes(msg)
    out = rx.parse_buffer(buf)
    assert out and len(out) == 1
    return out[0]


def test_payload_track_report_fields() -> None:
    track = make_track(42)
    msg = roundtrip(enc.payload_track_report(D, track, state=enc.TrackReportState.NEW, t_unix_s=1_765_000_000.5))
    assert msg.get_type() == "PAYLOAD_TRACK_REPORT"
    assert msg.track_id == 42 and msg.state == 0 and msg.time_boot_ms == 10_000
    assert msg.time_utc_us == 1_765_000_000_500_000 and msg.lat == round(LAT0_DEG * 1e7)
    assert msg.h_acc == pytest.approx(math.sqrt(3.125 + math.hypot(0.875, 0.5)), rel=1e-6)
    assert (msg.vn, msg.ve, msg.modalities, msg.hits) == (3.0, 4.0, 3, 5)


def test_track_state_mapping_and_refusals() -> None:
    assert enc.track_report_state(make_track(1), first_report=True) is enc.TrackReportState.NEW
    assert enc.track_report_state(make_track(1), first_report=False) is enc.TrackReportState.UPDATED
    assert enc.track_report_state(make_track(1, state="coasting"), False) is enc.TrackReportState.COASTING
    assert enc.track_report_state(make_track(1, state="lost"), False) is enc.TrackReportState.LOST
    with pytest.raises(ValueError, match="tentative"):
        enc.track_report_state(make_track(1, state="tentative"), True)
    with pytest.raises(ValueError, match="coordinate nan"):
        enc.deg_e7(float("nan"))


def test_standard_camera_messages() -> None:
    coasting = make_track(3, state="coasting")
    geo = roundtrip(enc.tracking_geo_status(D, coasting))
    assert geo.tracking_status == D.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE | D.CAMERA_TRACKING_STATUS_FLAGS_COASTING
    idle = roundtrip(enc.tracking_geo_status(D, None))
    assert idle.tracking_status == 0
    image = roundtrip(enc.tracking_image_status(D, make_track(3)))
    assert image.rec_top_x == pytest.approx(100 / 391) and image.rec_bottom_y == pytest.approx(150 / 301)
    captured = roundtrip(enc.camera_image_captured(D, make_frame_set(4), image_index=4))
    assert captured.image_index == 4 and captured.alt == 588_000 and captured.relative_alt == 100_000
    assert captured.time_utc == 1_765_000_000_400_000 and captured.capture_result == 1
    no_pose = roundtrip(enc.camera_image_captured(D, make_frame_set(5, with_pose=False), image_index=5))
    assert no_pose.lat == 0 and math.isnan(no_pose.q[0])
    fov = roundtrip(enc.camera_fov_status(D, make_frame_set(4), hfov_deg=60.0, vfov_deg=47.0))
    assert fov.hfov == 60.0 and fov.lat_image == enc.INT32_MAX
    assert enc.camera_fov_status(D, make_frame_set(4, with_pose=False)) is None
    centred = roundtrip(enc.camera_fov_status(D, make_frame_set(4), image_centre=enc.GroundPoint(47.5, 8.5, 490.0)))
    assert (centred.lat_image, centred.lon_image, centred.alt_image) == (475_000_000, 85_000_000, 490_000)


def test_adsb_vehicle_is_simulated_and_statustext_chunks() -> None:
    msg = roundtrip(enc.adsb_vehicle(D, make_track(9), icao_address=0xF00009))
    assert msg.flags & D.ADSB_FLAGS_SIMULATED and msg.ICAO_address == 0xF00009
    assert msg.heading == round(math.degrees(math.atan2(4, 3)) * 100) and msg.hor_velocity == 500
    parts = enc.statustext(D, "x" * 120, severity=6, chunk_id=7)
    assert len(parts) == 3 and [p.chunk_seq for p in parts] == [0, 1, 2] and {p.id for p in parts} == {7}
    assert enc.statustext(D, "short", severity=6)[0].id == 0
