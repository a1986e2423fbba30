"""payload@.service under a real systemd: a systemd-nspawn container booted from the host's root.

The container gets the unit exactly as ``payload-app install-units`` renders it, the sysusers
and tmpfiles snippets, the repository and venv read-only, and two profiles that need no cameras,
no trained model and no autopilot (dataset replay, the untrained ``test_tiny`` detector, a
MAVLink ``udpout`` that talks to nobody inside ``--private-network``). Two test-only drop-ins
from ``systemd/testing/``: the Python prefix bound back through ``ProtectHome=tmpfs`` (CI's
pyenv lives under /root) and, for the watchdog instance only, WatchdogSec=5 instead of 15.
The container's systemd-networkd-wait-online is masked (see :data:`INIT_ARGS`).

Checked from the host through the container's own systemctl/journalctl:

1. ``payload@systest`` reaches ``active (running)`` (Type=notify: READY=1 arrived) with the
   service's status line in StatusText and frames flowing, without a restart;
2. ``payload@hang`` (``service.inject_hang_after_s``) is killed by the watchdog and restarted;
3. ``systemctl reload payload@systest`` (ExecReload: SIGHUP) after the profile's log level was
   edited applies it live: the journal shows the reload applied, no restart;
4. ``systemctl stop payload@systest`` ends it cleanly within TimeoutStopSec.

These four are marked ``system`` and ``slow`` and share one container (about a minute). They
need root and systemd-nspawn (``apt-get install -y systemd-container``) and are skipped, with
the reason, where those are missing or a bare container cannot boot. The helpers and staged
files are checked by fast tests at the end of this file.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

from payload_app.config import load_config
from payload_app.service.install import SYSTEMD_DIR, InstallPlan
from tests.system.nspawn import (
    SHOW_PROPERTIES,
    Bind,
    Container,
    UnitState,
    boot_unavailable,
    container_init_pid,
    nspawn_command,
    tiny_boot_error,
    unavailable_reason,
)

REPO = Path(__file__).resolve().parents[2]
UNIT = "payload@systest.service"
HANG_UNIT = "payload@hang.service"
REPLAY_IN_CONTAINER = Path("/srv/systest/replay")
CODE_PATHS_PLACEHOLDER = "@CODE_PATHS@"
INIT_ARGS = ("systemd.mask=systemd-networkd-wait-online.service",)
"""With ``--private-network`` the container has only ``lo``, so wait-online would hold the unit's
``After=network-online.target`` for its full 120 s timeout before the service even starts."""

BOOT_TIMEOUT_S = 90.0
READY_TIMEOUT_S = 200.0
"""Torch import, model build and a first inference on a loaded 2-core CPU, two services at once
(the unit's own TimeoutStartSec=180 fails a start that takes longer)."""
STOP_BOUND_S = 30.0
"""TimeoutStopSec of the shipped unit: a clean stop must finish well within it."""

PROFILE = """\
# System-test profile: replayed frames, untrained detector, no autopilot (udpout to nobody).
[link]
url = "udpout:127.0.0.1:14550"

[sensors]
source = "replay"
replay_dir = "{replay_dir}"
replay_loop = true

[sensors.trigger]
rate_hz = 2.0

[sensors.capture]
frame_timeout_ms = 1000.0

[detector]
untrained_preset = "test_tiny"
device = "cpu"
"""
HANG_PROFILE = PROFILE + """
[service]
# Block the event loop right after start-up: the watchdog must kill and restart the service.
inject_hang_after_s = 2.0
"""

T = TypeVar("T")


def wait_for(probe: Callable[[], T], done: Callable[[T], bool], timeout_s: float, what: str) -> T:
    """Poll ``probe`` every 0.5 s until ``done`` holds; AssertionError naming ``what`` and the last value."""
    deadline = time.monotonic() + timeout_s
    value = probe()
    while not done(value):
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not reached within {timeout_s:.0f} s; last: {value!r}")
        time.sleep(0.5)
        value = probe()
    return value


def frames_in_status(state: UnitState) -> int:
    """The frame-set count of the service's status line (``... | frames N (...) | ...``), -1 if absent."""
    match = re.search(r"\bframes (\d+) \(", state.status_text)
    return int(match.group(1)) if match else -1


def write_replay_dataset(directory: Path, n_frames: int = 4) -> None:
    """A tiny dataset in the paper's layout: ``images/frame_NNNNN.npy`` uint8 (301, 391, 5) + YOLO labels."""
    rng = np.random.default_rng(8)
    (directory / "images").mkdir(parents=True)
    (directory / "labels").mkdir()
    for i in range(n_frames):
        np.save(directory / "images" / f"frame_{i:05d}.npy", rng.integers(0, 256, (301, 391, 5), dtype=np.uint8))
        (directory / "labels" / f"frame_{i:05d}.txt").write_text("0 0.5 0.5 0.05 0.04\n")


def make_world_readable(root: Path) -> None:
    """The service runs as the unprivileged ``payload`` user: let it read what is bound in."""
    root.chmod(0o755)
    for path in root.rglob("*"):
        path.chmod(0o755 if path.is_dir() else 0o644)


def stage_binds(stage: Path) -> list[Bind]:
    """Write everything the container needs below ``stage``; return the bind mounts that place it.

    payload.target is left out on purpose: a first boot presets units from an empty /etc, which
    would enable it and start ``payload@sitl`` (a profile this test does not provide).
    """
    plan = InstallPlan(root=Path("/"), venv=Path(sys.prefix), profile="systest")
    files = {path: text for path, text in plan.files().items() if path.name != "payload.target"}
    dropins = {
        Path("/etc/systemd/system/payload@.service.d/python-under-root.conf"):
            (SYSTEMD_DIR / "testing/python-under-root.conf").read_text().replace(
                CODE_PATHS_PLACEHOLDER, " ".join(str(p) for p in code_paths())).replace("@REPO@", str(REPO)),
        Path(f"/etc/systemd/system/{HANG_UNIT}.d/fast-watchdog.conf"):
            (SYSTEMD_DIR / "testing/fast-watchdog.conf").read_text(),
        Path("/etc/payload/systest.toml"): PROFILE.format(replay_dir=REPLAY_IN_CONTAINER),
        Path("/etc/payload/hang.toml"): HANG_PROFILE.format(replay_dir=REPLAY_IN_CONTAINER),
    }
    binds = []
    for path, text in {**files, **dropins}.items():
        host = stage / "etc-files" / path.relative_to("/")
        host.parent.mkdir(parents=True, exist_ok=True)
        host.write_text(text)
        binds.append(Bind(host, path))
    write_replay_dataset(stage / "replay")
    binds.append(Bind(stage / "replay", REPLAY_IN_CONTAINER))
    make_world_readable(stage)
    binds += [Bind(path, path) for path in code_paths()]
    return binds


def code_paths() -> list[Path]:
    """The repository, the venv and the interpreter prefix, without paths nested in another."""
    dirs = sorted({REPO, Path(sys.prefix).resolve(), Path(sys.base_prefix).resolve()})
    return [p for p in dirs if not any(p != other and p.is_relative_to(other) for other in dirs)]


@pytest.fixture(scope="module")
def stage(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The host directory whose files are bound into the container (edit them to change its /etc)."""
    return tmp_path_factory.mktemp("nspawn")


@pytest.fixture(scope="module")
def container(stage: Path) -> Iterator[Container]:
    """A booted container with both payload units started (not waited for)."""
    machine = f"payload-systest-{os.getpid()}"
    reason = boot_unavailable(machine)
    if reason is not None:
        pytest.skip(reason)
    binds = stage_binds(stage)
    with Container(machine, binds, stage / "console.log", init_args=INIT_ARGS, lifetime_s=480) as box:
        box.wait_booted(BOOT_TIMEOUT_S)
        box.exec(["systemctl", "start", "--no-block", UNIT, HANG_UNIT])
        yield box


@pytest.mark.system
@pytest.mark.slow
def test_reaches_active_running_with_status_line(container: Container) -> None:
    state = wait_for(lambda: container.unit_state(UNIT), lambda s: s.running and frames_in_status(s) >= 1,
                     READY_TIMEOUT_S, f"{UNIT} active (running) with frames in its status line")
    assert state.status_text.startswith("detection "), state
    assert " | link " in state.status_text, state
    assert state.n_restarts == 0, container.journal(UNIT)[-3000:]
    assert "payload ready: detection" in container.journal(UNIT)


@pytest.mark.system
@pytest.mark.slow
def test_watchdog_kills_a_hung_service_and_systemd_restarts_it(container: Container) -> None:
    state = wait_for(lambda: container.unit_state(HANG_UNIT), lambda s: s.n_restarts >= 1,
                     READY_TIMEOUT_S, f"{HANG_UNIT} restarted")
    journal = container.journal(HANG_UNIT)
    assert "injected hang (service.inject_hang_after_s)" in journal, journal[-3000:]
    assert re.search(rf"{re.escape(HANG_UNIT)}: Watchdog timeout \(limit 5s\)", journal), journal[-3000:]
    assert "Scheduled restart job" in journal, journal[-3000:]
    assert state.n_restarts >= 1


@pytest.mark.system
@pytest.mark.slow
def test_systemctl_reload_applies_the_edited_profile_live(container: Container, stage: Path) -> None:
    wait_for(lambda: container.unit_state(UNIT), lambda s: s.running, READY_TIMEOUT_S, f"{UNIT} running")
    profile = stage / "etc-files/etc/payload/systest.toml"  # bound read-only: edited in place from the host
    with profile.open("a") as f:
        f.write('\n[service]\nlog_level = "DEBUG"\n')
    container.exec(["systemctl", "reload", UNIT], timeout_s=30)
    journal = wait_for(lambda: container.journal(UNIT), lambda j: "SIGHUP: applied" in j, 20, "reload logged")
    assert "SIGHUP: applied ['service.log_level']; needs a restart: nothing" in journal, journal[-3000:]
    state = container.unit_state(UNIT)
    assert state.running and state.n_restarts == 0, journal[-3000:]


@pytest.mark.system
@pytest.mark.slow
def test_systemctl_stop_ends_it_cleanly(container: Container) -> None:
    wait_for(lambda: container.unit_state(UNIT), lambda s: s.running, READY_TIMEOUT_S, f"{UNIT} running")
    t0 = time.monotonic()
    container.exec(["systemctl", "stop", UNIT], timeout_s=STOP_BOUND_S + 30)
    elapsed_s = time.monotonic() - t0
    state = container.unit_state(UNIT)
    journal = container.journal(UNIT)
    assert (state.active_state, state.result, state.exec_main_status) == ("inactive", "success", 0), journal[-3000:]
    assert "payload stopped cleanly" in journal, journal[-3000:]
    assert elapsed_s < STOP_BOUND_S, f"stop took {elapsed_s:.1f} s"


# ---- the helpers themselves (fast, no container) ------------------------------------------------
SHOW_SAMPLE = """ActiveState=active
SubState=running
NRestarts=2
StatusText=detection off | frames 12 (0 degraded, 0 dropped) | detector - | tracks 0 | timesync unsynced | link down
Result=success
ExecMainStatus=0
"""


def test_unit_state_parses_systemctl_show() -> None:
    state = UnitState.parse(SHOW_SAMPLE)
    assert state.running and state.n_restarts == 2 and state.result == "success"
    assert frames_in_status(state) == 12
    assert frames_in_status(UnitState.parse(SHOW_SAMPLE.replace("frames 12 (", "loading ("))) == -1


def test_unit_state_names_missing_properties() -> None:
    with pytest.raises(ValueError, match=r"lacks \['NRestarts'\]"):
        UnitState.parse(SHOW_SAMPLE.replace("NRestarts=2\n", ""))
    assert len(SHOW_PROPERTIES) == len(SHOW_SAMPLE.splitlines())


def test_nspawn_command_isolates_the_container(tmp_path: Path) -> None:
    cmd = nspawn_command("m1", [Bind(tmp_path, Path("/srv/x")), Bind(tmp_path, Path("/run/y"), read_only=False)],
                         INIT_ARGS, 60)
    assert cmd[:3] == ["timeout", "--kill-after=10", "60"]
    for flag in ("--directory=/", "--volatile=yes", "--private-network", "--register=no", "--keep-unit"):
        assert flag in cmd
    assert f"--bind-ro={tmp_path}:/srv/x" in cmd and f"--bind={tmp_path}:/run/y" in cmd
    assert cmd[cmd.index("--boot") + 1:] == list(INIT_ARGS)


def test_no_container_init_below_a_plain_process() -> None:
    with subprocess.Popen(["sleep", "30"]) as proc:
        try:
            assert container_init_pid(proc.pid) is None
        finally:
            proc.kill()


def test_staged_files_are_the_installed_units_plus_test_dropins(tmp_path: Path) -> None:
    binds = {bind.container: bind.host for bind in stage_binds(tmp_path)}
    unit = binds[Path("/etc/systemd/system/payload@.service")].read_text()
    assert f"{sys.prefix}/bin/payload-app run --config /etc/payload/%i.toml" in unit
    assert Path("/etc/systemd/system/payload.target") not in binds
    dropin = binds[Path("/etc/systemd/system/payload@.service.d/python-under-root.conf")].read_text()
    assert f"BindReadOnlyPaths={' '.join(map(str, code_paths()))}" in dropin and CODE_PATHS_PLACEHOLDER not in dropin
    assert f"Environment=PYTHONPATH={REPO}" in dropin
    assert "WatchdogSec=5" in binds[Path(f"/etc/systemd/system/{HANG_UNIT}.d/fast-watchdog.conf")].read_text()
    frames = sorted((binds[REPLAY_IN_CONTAINER] / "images").glob("frame_*.npy"))
    assert len(frames) == 4
    arr = np.load(frames[0])
    assert arr.shape == (301, 391, 5) and arr.dtype == np.uint8
    assert all(path.stat().st_mode & 0o004 for path in tmp_path.rglob("*"))  # readable by the payload user
    assert binds[REPO] == REPO


@pytest.mark.parametrize(("profile", "hang_after_s"), [(PROFILE, None), (HANG_PROFILE, 2.0)])
def test_profiles_are_valid_with_the_units_environment(tmp_path: Path, profile: str,
                                                       hang_after_s: float | None) -> None:
    path = tmp_path / "p.toml"
    path.write_text(profile.format(replay_dir=REPLAY_IN_CONTAINER))
    environ = {"PAYLOAD_SERVICE__STATE_DIR": "/var/lib/payload/p", "PAYLOAD_SERVICE__PROFILE": "p"}
    cfg = load_config(path, environ=environ)
    assert (cfg.sensors.source, cfg.sensors.replay_loop, cfg.detector.untrained_preset) == ("replay", True, "test_tiny")
    assert cfg.service.state_dir == Path("/var/lib/payload/p") and cfg.service.inject_hang_after_s == hang_after_s


def test_missing_nspawn_is_reported_with_its_package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))  # an empty PATH: no systemd-nspawn, no nsenter
    assert unavailable_reason() == "systemd-nspawn is not installed (apt-get install -y systemd-container)"


def test_a_failed_boot_returns_nspawns_error() -> None:
    reason = unavailable_reason()
    if reason is not None:
        pytest.skip(reason)
    error = tiny_boot_error("not a valid machine name!")
    assert error is not None and error.startswith("systemd-nspawn exited 1:") and "machine name" in error, error
