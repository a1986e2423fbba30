"""The shipped units pass systemd-analyze verify (silently) and a security threshold."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from payload_app.service.install import InstallPlan, install, render_units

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
    assert len(done) == 5
