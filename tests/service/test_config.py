"""check-config: every shipped profile is valid; broken files are rejected with the key named."""

from __future__ import annotations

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
    assert "sensors.source = 'synthetic' runs inside 'payload-app sitl run --in-process'" in result.stderr
    assert "'network'" in result.stderr
