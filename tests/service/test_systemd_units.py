"""The shipped units pass systemd-analyze verify (silently) and a security threshold."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from payload_app.config import config_from_mapping
from payload_app.service.install import InstallPlan, install, render_profile_dropin, render_units

REPO = Path(__file__).resolve().parents[2]
SECURITY_THRESHOLD = 3.0
"""systemd-analyze security exposure must stay at or below this (0 = locked down, 10 = open)."""

needs_analyze = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed on this machine"
)


@pytest.fixture
def rendered(tmp_path: Path) -> Path:
    render_units(Path(sys.prefix), tmp_path)
    # Templates are verified through an instance name.
    shutil.copyfile(tmp_path / "payload@.service", tmp_path / "payload@sitl.service")
    return tmp_path


@needs_analyze
@pytest.mark.parametrize("unit", ["payload@sitl.service", "payload.target"])
def test_verify_is_silent(rendered: Path, unit: str) -> None:
    result = subprocess.run(
        ["systemd-analyze", "verify", str(rendered / unit)], capture_output=True, text=True, cwd=rendered
    )
    # verify exits 0 on unknown keys, so any output at all is a failure.
    assert result.returncode == 0 and not (result.stdout + result.stderr).strip(), result.stdout + result.stderr


@needs_analyze
def test_security_exposure_below_threshold(rendered: Path) -> None:
    result = subprocess.run(
        [
            "systemd-analyze",
            "security",
            "--offline=true",
            f"--threshold={int(SECURITY_THRESHOLD * 10)}",
            str(rendered / "payload@sitl.service"),
        ],
        capture_output=True,
        text=True,
    )
    assert "Overall exposure level" in result.stdout, result.stderr
    level = float(result.stdout.split("Overall exposure level for payload@sitl.service:")[1].split()[0])
    assert level <= SECURITY_THRESHOLD, result.stdout[-2000:]


def test_unit_essentials() -> None:
    text = (Path(__file__).resolve().parents[2] / "systemd" / "payload@.service").read_text()
    essentials = ("Type=notify", "WatchdogSec=", "Restart=on-failure", "StartLimitBurst=", "ProtectSystem=strict")
    for line in (*essentials, "StateDirectory=", "LogsDirectory=", "ConfigurationDirectory=", "User=payload"):
        assert line in text
    assert not any(ln.startswith("ProtectClock") for ln in text.splitlines())


def test_install_below_a_root(tmp_path: Path) -> None:
    done = install(InstallPlan(root=tmp_path, venv=Path("/venv"), profile="sitl"), reload=False)
    unit = (tmp_path / "etc/systemd/system/payload@.service").read_text()
    assert "/venv/bin/payload-app run --config /etc/payload/%i.toml" in unit
    assert (tmp_path / "etc/sysusers.d/payload.conf").read_text().startswith("#")
    assert (tmp_path / "etc/payload/sitl.toml").exists()
    sysctl = (tmp_path / "etc/sysctl.d/60-payload.conf").read_text()
    assert "net.core.rmem_max = 4194304" in sysctl.splitlines()  # the link's default rx_buffer_bytes
    dropin = (tmp_path / "etc/systemd/system/payload@sitl.service.d/profile.conf").read_text()
    assert dropin.splitlines()[-1] == "[Service]"  # the example profile: loopback UDP, synthetic cameras
    assert len(done) == 7


UNIT_TEXT = (REPO / "systemd" / "payload@.service").read_text()


def _unit_values(key: str) -> list[str]:
    return [ln.split("=", 1)[1] for ln in UNIT_TEXT.splitlines() if ln.startswith(f"{key}=")]


def test_unit_hardening_and_reload() -> None:
    assert _unit_values("ExecReload") == ["/bin/kill -HUP $MAINPID"]
    assert _unit_values("SystemCallFilter") == ["@system-service", "~@privileged"]
    assert _unit_values("IPAddressDeny") == ["any"] and _unit_values("IPAddressAllow") == ["localhost"]
    assert _unit_values("MemoryMax") and _unit_values("TasksMax")
    devices = _unit_values("DeviceAllow")
    assert devices and all(d.startswith("/dev/nv") or d.startswith("char-nvidia") for d in devices), devices


def test_tmpfiles_parents_match_the_units_directory_modes() -> None:
    """tmpfiles creates the parents; the unit owns the per-instance leaves, with the same mode and owner."""
    tmpfiles = {}
    for line in (REPO / "systemd" / "payload.tmpfiles.conf").read_text().splitlines():
        if line and not line.startswith("#"):
            _, path, mode, user, group, _ = line.split()
            tmpfiles[path] = (mode, user, group)
    for kind, root in (("State", "/var/lib"), ("Logs", "/var/log")):
        (leaf,) = _unit_values(f"{kind}Directory")
        assert leaf == "payload/%i"
        assert _unit_values(f"{kind}DirectoryMode") == [tmpfiles[f"{root}/payload"][0]] == ["0750"]
        assert tmpfiles[f"{root}/payload"][1:] == ("payload", "payload")


def test_example_tlog_path_is_writable_under_the_unit() -> None:
    text = (REPO / "config" / "payload.example.toml").read_text()
    (line,) = [ln for ln in text.splitlines() if ln.startswith("# tlog_file = ")]
    path = line.split('"')[1]
    assert path.startswith("/var/log/payload/PROFILE/"), path  # LogsDirectory=payload/%i


@pytest.mark.parametrize(("profile", "expected"), [
    ({}, []),
    ({"link": {"url": "udpout:10.0.0.2:14550"}}, ["IPAddressAllow=10.0.0.2"]),
    ({"link": {"url": "udpout:localhost:14550"}}, []),
    ({"link": {"url": "tcp:127.0.0.1:5760"}, "report": {"adsb_mirror_url": "udpout:192.168.1.20:14560"}},
     ["IPAddressAllow=192.168.1.20"]),
    ({"link": {"url": "udpin:0.0.0.0:14550"}}, ["IPAddressAllow=any"]),
    ({"link": {"url": "serial:/dev/ttyTHS1:921600"},
      "sensors": {"source": "opencv", "rgb": {"device": "0"}, "thermal": {"device": "/dev/video2"},
                  "event": {"device": "/dev/evt3"}}},
     ["DeviceAllow=/dev/ttyTHS1 rw", "DeviceAllow=/dev/video0 rw", "DeviceAllow=/dev/video2 rw",
      "DeviceAllow=/dev/evt3 rw"]),
    ({"sensors": {"source": "opencv", "rgb": {"device": "/srv/clip.mp4"}}}, []),
])
def test_profile_dropin_allows_what_the_profile_needs(profile: dict, expected: list[str]) -> None:
    dropin = render_profile_dropin(config_from_mapping(profile))
    body = dropin.split("[Service]\n", 1)[1].splitlines()
    assert body == expected, dropin


@needs_analyze
def test_unit_with_a_rendered_dropin_verifies_silently(tmp_path: Path) -> None:
    render_units(Path(sys.prefix), tmp_path)
    shutil.copyfile(tmp_path / "payload@.service", tmp_path / "payload@sitl.service")
    dropin = render_profile_dropin(config_from_mapping({"link": {"url": "udpout:10.0.0.2:14550"}}))
    (tmp_path / "payload@sitl.service.d").mkdir()
    (tmp_path / "payload@sitl.service.d" / "profile.conf").write_text(dropin)
    result = subprocess.run(["systemd-analyze", "verify", str(tmp_path / "payload@sitl.service")],
                            capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 0 and not (result.stdout + result.stderr).strip(), result.stdout + result.stderr


def test_install_units_refuses_an_invalid_profile(tmp_path: Path) -> None:
    from payload_app.cli import main

    (tmp_path / "etc/payload").mkdir(parents=True)
    (tmp_path / "etc/payload/bad.toml").write_text("[link]\nurl = 'udp:127.0.0.1'\n")
    assert main(["install-units", "--root", str(tmp_path), "--profile", "bad", "--no-reload"]) == 2
    assert not (tmp_path / "etc/systemd/system/payload@bad.service.d").exists()
