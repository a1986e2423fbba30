"""``payload-app geo locate`` end to end (argument parsing, config loading, JSON output)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pymap3d
import pytest

from payload_app.geo import cli

ROOT = Path(__file__).resolve().parents[2]
BASE = ["geo", "locate", "--lat", "47.3977", "--lon", "8.5456", "--alt-amsl", "588", "--ground-amsl", "488"]


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    parser = argparse.ArgumentParser(prog="payload-app")
    cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    rc = args.handler(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_locate_prints_geodetic_json(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run([*BASE, "--config", str(ROOT / "config/sitl.toml"), "--pixel", "195,150", "--yaw", "90"], capsys)
    assert rc == 0
    doc = json.loads(out)
    # SITL mount: 20 deg ahead of nadir, heading east: 100 m * tan(20 deg) = 36.4 m east.
    lat, lon, _ = pymap3d.ned2geodetic(0.0, 36.397, 0.0, 47.3977, 8.5456, 488.0)
    assert doc["lat_deg"] == pytest.approx(lat, abs=1e-7) and doc["lon_deg"] == pytest.approx(lon, abs=1e-7)
    assert doc["alt_amsl_m"] == 488.0 and doc["ground_range_m"] == pytest.approx(36.397, abs=1e-3)
    assert 0.5 < doc["h_acc_m"] < 3.0 and doc["v_acc_m"] == pytest.approx(10**0.5, abs=1e-3)  # flat: + unknown relief


def test_gimbal_angles_in_vehicle_and_earth_frames(capsys: pytest.CaptureFixture[str]) -> None:
    gimbal = ["--pixel", "195,150", "--yaw", "90", "--gimbal-pitch", "-45", "--gimbal-yaw", "90"]
    _, out, _ = run([*BASE, *gimbal], capsys)
    vehicle_frame = json.loads(out)  # heading east + 90 = south
    assert vehicle_frame["north_m"] == pytest.approx(-100.0, abs=1e-3)
    _, out, _ = run([*BASE, *gimbal, "--gimbal-earth-frame"], capsys)
    assert json.loads(out)["east_m"] == pytest.approx(100.0, abs=1e-3)


def test_rejection_has_exit_3_and_a_reason(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run([*BASE, "--pixel", "195,150", "--gimbal-pitch", "0"], capsys)
    assert rc == cli.EXIT_REJECTED and json.loads(out)["rejected"] == "above_horizon"


def test_bad_config_and_bad_pixel(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[geo]\nhfov_deg = 500\n")
    rc, _, err = run([*BASE, "--config", str(bad), "--pixel", "1,2"], capsys)
    assert rc == cli.EXIT_CONFIG and "geo.hfov_deg = 500" in err
    with pytest.raises(SystemExit):
        run([*BASE, "--pixel", "1;2"], capsys)
    assert "expected 2 comma-separated numbers" in capsys.readouterr().err
