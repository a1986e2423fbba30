"""check-config: every shipped profile is valid; broken files are rejected with the key named."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from payload_app.config import ConfigError, env_overrides, load_config

REPO = Path(__file__).resolve().parents[2]
PROFILES = sorted((REPO / "config").glob("*.toml"))


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "payload_app", *args], capture_output=True, text=True, env=env, timeout=120
    )


def test_profiles_exist() -> None:
    names = {p.name for p in PROFILES}
    assert {"sitl.toml", "payload.example.toml"} <= names


def test_check_config_accepts_every_shipped_profile() -> None:
    result = _cli("check-config", *map(str, PROFILES))
    assert result.returncode == 0, result.stderr
    assert result.stdout.count(": ok") == len(PROFILES)


BROKEN = {
    "unknown_key": ("[link]\nurll = 'udpin:0.0.0.0:14550'\n", "link.urll"),
    "unknown_section": ("[linkk]\nurl = 'x'\n", "linkk"),
    "wrong_type": ("[link]\nheartbeat_hz = 'fast'\n", "link.heartbeat_hz"),
    "out_of_range": ("[detector]\nscore_threshold = 1.5\n", "detector.score_threshold"),
    "negative": ("[report]\nbandwidth_bytes_s = -1\n", "report.bandwidth_bytes_s"),
    "bad_enum": ("[service]\nlog_level = 'LOUD'\n", "service.log_level"),
    "not_toml": ("[link\nurl=\n", "not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_check_config_rejects_broken_file_naming_the_key(case: str, tmp_path: Path) -> None:
    text, key = BROKEN[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path, environ={})
    assert any(key in line and str(path) in line for line in err.value.problems), err.value.problems


def test_check_config_cli_exit_code_and_one_line_per_problem(tmp_path: Path) -> None:
    path = tmp_path / "two.toml"
    path.write_text("[link]\nheartbeat_hz = 0\n[detector]\nscore_threshold = 7\n")
    result = _cli("check-config", str(path))
    assert result.returncode == 2
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 2
    assert "link.heartbeat_hz = 0" in lines[0] and "greater than 0" in lines[0]
    assert "detector.score_threshold = 7" in lines[1]


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "nope.toml", environ={})


def test_env_overrides_nest_and_parse() -> None:
    env = {"PAYLOAD_LINK__HEARTBEAT_HZ": "2.5", "PAYLOAD_LINK__URL": "udpin:127.0.0.1:1", "HOME": "/x"}
    assert env_overrides(env) == {"link": {"heartbeat_hz": 2.5, "url": "udpin:127.0.0.1:1"}}
    cfg = load_config(REPO / "config" / "sitl.toml", environ=env)
    assert cfg.link.heartbeat_hz == 2.5
    assert cfg.link.url == "udpin:127.0.0.1:1"


def test_bad_env_override_names_the_key() -> None:
    with pytest.raises(ConfigError) as err:
        load_config(REPO / "config" / "sitl.toml", environ={"PAYLOAD_LINK__HEARTBEAT_HZ": "abc"})
    assert "link.heartbeat_hz" in err.value.problems[0]
    assert "(+env)" in err.value.problems[0]


def test_config_is_frozen() -> None:
    cfg = load_config(None, environ={})
    with pytest.raises(Exception, match="frozen"):
        cfg.link.url = "x"  # type: ignore[misc]


def test_service_refuses_to_start_on_invalid_config(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[tracker]\nconfirm_hits = 0\n")
    result = _cli("run", "--config", str(path))
    assert result.returncode == 2
    assert "tracker.confirm_hits = 0" in result.stderr
    assert "refusing to start" in result.stderr


def test_standalone_service_explains_that_synthetic_cameras_need_sitl_run() -> None:
    env = {**os.environ, "PAYLOAD_SENSORS__SOURCE": '"synthetic"'}  # config/sitl.toml itself names "network"
    result = _cli("run", "--config", str(REPO / "config" / "sitl.toml"), "--duration", "1", env=env)
    assert result.returncode == 1
    assert "sensors.source = 'synthetic' runs inside 'payload-app sitl run'" in result.stderr
    assert "'network'" in result.stderr


# ---- semantic errors: caught by the models, so check-config and run both exit 2 naming the key ----
SEMANTIC = {
    "bad_url": ("[link]\nurl = 'udp:127.0.0.1'\n", "link.url = 'udp:127.0.0.1'", "allowed: udpin:HOST:PORT"),
    "missing_key_file": ("[link]\nsigning_key_file = '{tmp}/absent.key'\n", "link.signing_key_file",
                         "No such file"),
    "short_key_file": ("[link]\nsigning_key_file = '{tmp}/short.key'\n", "link.signing_key_file",
                       "got 5 bytes"),
    "supervisor_is_camera": ("[link]\nsupervisor_component_id = 103\ncamera_component_ids = [100, 101, 102]\n"
                             "[[control.cameras]]\ncomponent_id = 103\nmodel_name = 'X'\n",
                             "link.supervisor_component_id = 103", "also a camera component id (control.cameras)"),
    "link_supervisor_is_camera": ("[link]\nsupervisor_component_id = 100\n", "link.camera_component_ids",
                                  "supervisor_component_id 100 is also a camera"),
    "unknown_rate_name": ("[link.message_rates_hz]\nATTITUDE_QUATERNIONS = 50.0\n", "link.message_rates_hz",
                          "unknown message name(s) ['ATTITUDE_QUATERNIONS']"),
    "unknown_dialect": ("[link]\ndialect = 'klingon'\n", "link.dialect = 'klingon'", "unknown MAVLink dialect"),
    "mirror_udp": ("[report]\nadsb_mirror_url = 'udp:10.0.0.2:14560'\n", "report.adsb_mirror_url",
                   "allowed forms udpout:HOST:PORT"),
    "mirror_serial": ("[report]\nadsb_mirror_url = '/dev/ttyUSB0'\n", "report.adsb_mirror_url", "allowed forms"),
    "timeout_inf": ("[link]\nautopilot_timeout_s = inf\n", "link.autopilot_timeout_s = inf", "finite number"),
    "rate_nan": ("[sensors.trigger]\nrate_hz = nan\n", "sensors.trigger.rate_hz = nan", "finite number"),
    "baud_bool": ("[link]\nbaud = true\n", "link.baud = True", "whole number, not true/false"),
    "hz_bool": ("[link]\nheartbeat_hz = true\n", "link.heartbeat_hz = True", "number, not true/false"),
    "ids_bool": ("[link]\ncamera_component_ids = [100, true]\n", "link.camera_component_ids", "not true/false"),
    "bool_from_int": ("[control]\ndetection_enabled_at_start = 1\n", "control.detection_enabled_at_start = 1",
                      "true or false"),
    "int_from_string": ("[link]\nbaud = '57600'\n", "link.baud = '57600'", "not a string"),
}


@pytest.mark.parametrize("case", sorted(SEMANTIC))
def test_check_config_cli_rejects_semantic_error_naming_the_key(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from payload_app.cli import main

    for name in [n for n in os.environ if n.startswith("PAYLOAD_")]:
        monkeypatch.delenv(name)
    (tmp_path / "short.key").write_bytes(b"12345")
    text, key, reason = SEMANTIC[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(text.format(tmp=tmp_path))
    assert main(["check-config", str(path)]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if str(path) in ln]
    # One line per problem; the cross-section case also breaks "control.cameras within link.camera_component_ids".
    assert len(lines) == (2 if case == "supervisor_is_camera" else 1), lines
    assert any(key in line and reason in line for line in lines), lines


def test_semantic_error_from_the_environment_names_the_key(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(None, environ={"PAYLOAD_LINK__BAUD": "true"})
    assert err.value.problems == ["<defaults> (+env): link.baud = True: must be a whole number, not true/false"]


def test_unknown_camera_values_may_stay_nan() -> None:
    cfg = load_config(None, environ={})
    assert math.isnan(cfg.control.cameras[0].focal_length_mm)  # NaN = unknown, sent as such


def test_run_exits_2_on_a_semantic_error_instead_of_a_restart_loop(tmp_path: Path) -> None:
    path = tmp_path / "inf.toml"
    path.write_text("[link]\nautopilot_timeout_s = inf\n")
    result = _cli("run", "--config", str(path), "--duration", "1")
    assert result.returncode == 2, result.stderr
    assert "link.autopilot_timeout_s = inf" in result.stderr and "refusing to start" in result.stderr
