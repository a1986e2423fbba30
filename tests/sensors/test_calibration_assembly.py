"""Calibration files, homography fitting, plane warps and 5-channel assembly."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from payload_app.sensors.assemble import Assembler, PlaneWarper
from payload_app.sensors.calibration import (
    CalibrationError,
    CameraCalibration,
    RigCalibration,
    identity_rig,
    load_calibration,
    save_calibration,
)
from payload_app.sensors.camera import RawFrame
from payload_app.sensors.homography_fit import fit_homography, load_pairs, reprojection_errors_px
from payload_app.types import Modality

REPO = Path(__file__).resolve().parents[2]
H_THERMAL = np.array([[0.6, 0.02, 5.0], [-0.01, 0.58, 3.0], [1e-5, 2e-5, 1.0]])


def _pattern(h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return (((xx // 16 + yy // 16) % 2) * 180 + 40).astype(np.uint8)


def test_shipped_calibration_files_load() -> None:
    sitl = load_calibration(REPO / "config/calibration/sitl.toml")
    assert sitl.plane_size_wh == (391, 301) and len(sitl.cameras) == 3
    paper = load_calibration(REPO / "config/calibration/paper_payload.example.toml")
    thermal = paper.for_modality(Modality.THERMAL)
    assert thermal is not None and thermal.size_wh == (640, 512)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[cameras.a]\nmodality='rgb'\nwidth_px=10\nheight_px=10\nhomography=[[0,0,0],[0,0,0],[0,0,0]]", "singular"),
        ("[cameras.a]\nmodality='uv'\nwidth_px=10\nheight_px=10", "cameras.a.modality"),
        ("[cameras.a]\nmodality='rgb'\nwidth_px=10", "cameras.a.height_px: required key is missing"),
        ("[cameras.a]\nmodality='rgb'\nwidth_px=1\nheight_px=1\ndist_coeffs=[0.1,0,0,0]", "without camera_matrix"),
        (
            "[cameras.a]\nmodality='rgb'\nwidth_px=1\nheight_px=1\ncamera_matrix=[[1,0,0],[0,1,0],[0,0,1]]\n"
            "dist_coeffs=[0.1,0,0]",
            "allowed lengths",
        ),
        ("[cameras.a]\nmodality='rgb'\nwidth_px=1\nheight_px=1\nfocal=3", "unknown key"),
        (
            "[cameras.a]\nmodality='rgb'\nwidth_px=1\nheight_px=1\n[cameras.b]\nmodality='rgb'\nwidth_px=1\n"
            "height_px=1",
            "both have modality",
        ),
        ("not toml [", "not valid TOML"),
    ],
)
def test_bad_calibration_files_name_the_problem(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "cal.toml"
    path.write_text(text)
    with pytest.raises(CalibrationError, match=needle) as info:
        load_calibration(path)
    assert str(path) in str(info.value)


def test_missing_calibration_file(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="not found"):
        load_calibration(tmp_path / "none.toml")


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    rig = RigCalibration(cameras={"thermal": CameraCalibration(
        modality="thermal", width_px=640, height_px=512, homography=tuple(map(tuple, H_THERMAL.tolist())),
        camera_matrix=((500.0, 0.0, 320.0), (0.0, 500.0, 256.0), (0.0, 0.0, 1.0)),
        dist_coeffs=(-0.2, 0.05, 0.0, 0.0, 0.0), latency_ms=12.5)})  # fmt: skip
    for name in ("cal.toml", "cal.json"):
        save_calibration(rig, tmp_path / name, comment="test rig")
        assert load_calibration(tmp_path / name) == rig


def test_homography_fit_rejects_outliers_and_reports_error(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    src = rng.uniform([0, 0], [640, 512], (40, 2))
    dst = cv2.perspectiveTransform(src.reshape(-1, 1, 2), H_THERMAL).reshape(-1, 2) + rng.normal(0, 0.3, (40, 2))
    dst[:4] += 50.0  # four gross mismatches
    path = tmp_path / "pairs.csv"
    path.write_text("u_src,v_src,u_dst,v_dst\n" + "\n".join(",".join(f"{v:.4f}" for v in (*s, *d)) for s, d in
                                                              zip(src, dst, strict=True)))  # fmt: skip
    s, d = load_pairs(path)
    fit = fit_homography(s, d, ransac_px=3.0)
    assert fit.n_pairs == 40 and fit.n_inliers == 36 and not fit.inliers[:4].any()
    assert fit.rms_px < 0.6
    truth_err = reprojection_errors_px(fit.homography, src[4:], dst[4:] - 0.0)
    assert truth_err.max() < 2.0


def test_bad_pairs(tmp_path: Path) -> None:
    path = tmp_path / "p.csv"
    path.write_text("1,2,3,4\n5,6,7,8\n")
    with pytest.raises(ValueError, match="at least 4"):
        load_pairs(path)
    path.write_text("1,2,3,4\n5,6,7\n")
    with pytest.raises(ValueError, match=r"p.csv:2: 3 values"):
        load_pairs(path)


def test_warp_round_trip_through_a_homography() -> None:
    native = cv2.GaussianBlur(_pattern(512, 640), (0, 0), 4)
    cal = CameraCalibration(modality="thermal", width_px=640, height_px=512,
                            homography=tuple(map(tuple, H_THERMAL.tolist())))  # fmt: skip
    plane = PlaneWarper(cal, (391, 301))(native)
    assert plane.shape == (301, 391)
    back_cal = CameraCalibration(modality="thermal", width_px=391, height_px=301,
                                 homography=tuple(map(tuple, np.linalg.inv(H_THERMAL).tolist())))  # fmt: skip
    back = PlaneWarper(back_cal, (640, 512))(plane)
    covered = cv2.warpPerspective(np.ones((301, 391), np.uint8), np.linalg.inv(H_THERMAL), (640, 512)) > 0
    covered = cv2.erode(covered.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    diff = np.abs(back.astype(int) - native.astype(int))[covered]
    assert covered.sum() > 100_000 and diff.mean() < 2.0
    blob = np.zeros((512, 640), np.uint8)
    cv2.circle(blob, (200, 150), 6, 255, -1)  # a target at native pixel (200, 150)
    m = cv2.moments(PlaneWarper(cal, (391, 301))(blob))
    expected = cv2.perspectiveTransform(np.array([[[200.0, 150.0]]]), H_THERMAL)[0, 0]
    assert np.hypot(m["m10"] / m["m00"] - expected[0], m["m01"] / m["m00"] - expected[1]) < 0.2


def test_distortion_composed_remap_matches_undistort_then_warp() -> None:
    k = ((400.0, 0.0, 320.0), (0.0, 400.0, 240.0), (0.0, 0.0, 1.0))
    cal = CameraCalibration(modality="event", width_px=640, height_px=480, camera_matrix=k,
                            dist_coeffs=(-0.25, 0.07, 0.0, 0.0, 0.0),
                            homography=((0.6, 0.0, 3.0), (0.0, 0.6, 5.0), (0.0, 0.0, 1.0)))  # fmt: skip
    native = cv2.GaussianBlur(_pattern(480, 640), (0, 0), 3)
    ours = PlaneWarper(cal, (391, 301))(native)
    reference = cv2.warpPerspective(cv2.undistort(native, cal.k_matrix, cal.dist_vector),
                                    cal.homography_matrix, (391, 301))  # fmt: skip
    inner = (slice(20, 280), slice(20, 370))
    assert np.abs(ours[inner].astype(int) - reference[inner].astype(int)).mean() < 1.5


def test_assembly_channels_and_degraded_sets() -> None:
    rig = RigCalibration(cameras={
        "rgb": CameraCalibration(modality="rgb", width_px=391, height_px=301),
        "thermal": CameraCalibration(modality="thermal", width_px=640, height_px=512,
                                     homography=tuple(map(tuple, H_THERMAL.tolist()))),
        "event": CameraCalibration(modality="event", width_px=391, height_px=301)})  # fmt: skip
    asm = Assembler(rig)
    rgb = np.dstack([np.full((301, 391), v, np.uint8) for v in (10, 20, 30)])
    thermal = np.full((512, 640), 30_000, np.uint16)
    thermal[:, 320:] = 31_000
    event = np.full((301, 391), 200, np.uint8)
    frames = {
        Modality.RGB: RawFrame(Modality.RGB, 1, rgb, 0),
        Modality.THERMAL: RawFrame(Modality.THERMAL, 1, thermal, 0),
        Modality.EVENT: RawFrame(Modality.EVENT, 1, event, 0),
    }
    fs = asm.assemble(frames, seq=7, t_mono_ns=1, t_boot_ms=5.0)
    assert fs.image.shape == (301, 391, 5) and fs.image.dtype == np.uint8 and not fs.degraded
    assert fs.image[150, 200, :3].tolist() == [10, 20, 30] and fs.image[150, 200, 4] == 200
    assert fs.image[150, 20, 3] < 50 and fs.image[150, 370, 3] > 200  # AGC'd thermal, warped
    del frames[Modality.EVENT]
    fs = asm.assemble(frames, seq=8, t_mono_ns=2)
    assert fs.degraded and fs.modalities == Modality.RGB | Modality.THERMAL and not fs.image[..., 4].any()
    bad = {Modality.RGB: RawFrame(Modality.RGB, 1, np.zeros((10, 10, 3), np.uint8), 0)}
    fs = asm.assemble(bad, seq=9, t_mono_ns=3)
    assert fs.modalities == Modality.NONE and "10x10" in (asm.last_error[Modality.RGB] or "")
    assert Assembler(identity_rig()).assemble({}, seq=0, t_mono_ns=0).modalities == Modality.NONE


def test_a_washed_out_thermal_frame_keeps_its_pixels_but_loses_its_bit() -> None:
    """Under ``washout_span_counts`` of raw scene span the thermal image is recorded (its AGC'd
    pixels stay in channel 3) but its bit is cleared, so the detector masks it as a lost camera;
    the reason is the modality's ``last_error``; a frame with contrast again restores the bit."""
    from payload_app.sensors.agc import ThermalAgc
    from payload_app.sensors.settings import AgcSettings

    asm = Assembler(identity_rig(), ThermalAgc(AgcSettings(washout_span_counts=300, smoothing=1.0)))
    rng = np.random.default_rng(0)
    rgb = np.full((301, 391, 3), 90, np.uint8)

    def thermal(span_counts: int) -> np.ndarray:
        img = np.full((301, 391), 28_400, np.int64) + rng.integers(0, 6, (301, 391))  # ~0.06 K NETD
        img[:, 195:] += span_counts
        return img.astype(np.uint16)

    def assemble(counts: np.ndarray, seq: int):  # type: ignore[no-untyped-def]
        return asm.assemble({Modality.RGB: RawFrame(Modality.RGB, 1, rgb, 0),
                             Modality.THERMAL: RawFrame(Modality.THERMAL, 1, counts, 0)}, seq=seq, t_mono_ns=seq)

    wet = assemble(thermal(150), 1)  # a 1.5 K step: rain
    assert wet.modalities == Modality.RGB and wet.image[:, :, 3].std() > 50  # stretched, recorded
    assert "washed out" in (asm.last_error[Modality.THERMAL] or "") and "300 counts" in asm.last_error[Modality.THERMAL]
    dry = assemble(thermal(1_500), 2)  # 15 K: a dry scene
    assert dry.modalities == Modality.RGB | Modality.THERMAL and asm.last_error[Modality.THERMAL] is None
    default = Assembler(identity_rig())  # washout_span_counts 0 (the default): never washed out
    flat = {Modality.THERMAL: RawFrame(Modality.THERMAL, 1, thermal(20), 0)}
    assert default.assemble(flat, seq=3, t_mono_ns=3).modalities == Modality.THERMAL
