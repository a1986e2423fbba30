"""The service's supervision: failing tasks stop it (exit 1), SIGHUP reloads, start-up is bounded.

Real parts: ``payload-app run``'s own entry point (``run_service``: asyncio loop, signal
handlers, the service built from a TOML profile), the untrained ``test_tiny`` detector on CPU,
replayed frames, the MAVLink link on real UDP, a real ``AF_UNIX`` notify socket standing in for
systemd, and real signals. Failures are injected by making one real part raise.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from payload_app.config import load_config
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.parser import PacketParser
from payload_app.service.health import HealthMonitor
from payload_app.service.payload_service import run_service
from payload_app.service.sdnotify import SystemdNotifier, await_extending_start
from tests.system.test_nspawn_unit import write_replay_dataset

PROFILE = """\
[service]
state_dir = "{state}"
log_level = "{log_level}"
stop_timeout_s = 5.0

[link]
url = "udpout:127.0.0.1:{port}"

[sensors]
source = "replay"
replay_dir = "{replay}"
replay_loop = true

[sensors.trigger]
rate_hz = 2.0

[sensors.capture]
frame_timeout_ms = 1000.0

[detector]
untrained_preset = "test_tiny"
device = "cpu"
"""


class Profile:
    """A runnable profile in ``tmp_path`` whose link sends to ``port`` (where nothing or the test listens)."""

    def __init__(self, tmp_path: Path, port: int) -> None:
        self.dir = tmp_path
        self.port = port
        self.path = tmp_path / "payload.toml"
        if not (tmp_path / "replay").exists():
            write_replay_dataset(tmp_path / "replay")
        self.write("INFO")

    def write(self, log_level: str) -> None:
        self.path.write_text(PROFILE.format(state=self.dir / "state", log_level=log_level, port=self.port,
                                            replay=self.dir / "replay"))


@pytest.fixture
def profile(tmp_path: Path, free_udp_port: Callable[[], int]) -> Profile:
    return Profile(tmp_path, free_udp_port())


@pytest.fixture
def restore_root_level() -> Iterator[None]:
    root = logging.getLogger()
    level = root.level
    yield
    root.setLevel(level)


class NotifySocket:
    """A bound ``AF_UNIX`` datagram socket as systemd's ``$NOTIFY_SOCKET``; a thread records (time, message)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.05)
        self.messages: list[tuple[float, str]] = []
        self._closed = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while not self._closed.is_set():
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode()))

    def wait_for(self, prefix: str, timeout_s: float, after: int = 0) -> int:
        """Index of the first message at or after ``after`` starting with ``prefix``."""
        deadline = time.monotonic() + timeout_s
        while True:
            for i, (_, text) in enumerate(list(self.messages)[after:], after):
                if text.startswith(prefix):
                    return i
            if time.monotonic() > deadline:
                raise AssertionError(f"no {prefix!r} within {timeout_s} s: {[m for _, m in self.messages]}")
            time.sleep(0.02)

    def close(self) -> None:
        self._closed.set()
        self._reader.join(2)
        self.sock.close()


def run_in_main_thread(profile: Profile, helper: Callable[[], None]) -> int:
    """``run_service`` on the main thread (signal handlers need it) while ``helper`` runs beside it."""
    errors: list[BaseException] = []

    def guarded() -> None:
        try:
            helper()
        except BaseException as exc:  # reported by the test, and the service is stopped
            errors.append(exc)
            os.kill(os.getpid(), signal.SIGTERM)

    thread = threading.Thread(target=guarded, daemon=True)
    thread.start()
    rc = run_service(load_config(profile.path, environ={}), config_path=profile.path, duration_s=120)
    thread.join(10)
    if errors:
        raise errors[0]
    return rc


# ---- item 12: a failing task stops the service with exit 1 and its traceback --------------------
def test_failing_link_task_stops_the_service_with_exit_1_and_its_traceback(
    profile: Profile, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
    capsys: pytest.CaptureFixture[str], restore_root_level: None,
) -> None:
    real = MavlinkLink._send_heartbeats
    calls = {"n": 0}

    def failing(self: MavlinkLink) -> None:
        calls["n"] += 1
        if calls["n"] > 3:  # after start-up, inside the heartbeat task
            raise RuntimeError("injected heartbeat failure")
        real(self)

    monkeypatch.setattr(MavlinkLink, "_send_heartbeats", failing)
    t0 = time.monotonic()
    rc = run_service(load_config(profile.path, environ={}), config_path=profile.path, duration_s=120)
    assert rc == 1
    assert time.monotonic() - t0 < 90  # stopped at the failure, not at the end of the duration
    err = capsys.readouterr().err
    assert "stopped on a failure: task 'mavlink-heartbeat' failed: RuntimeError: injected heartbeat failure" in err
    failed = [r for r in caplog.records if "task 'mavlink-heartbeat' failed" in r.getMessage()]
    assert failed and failed[0].exc_info is not None and failed[0].levelno == logging.ERROR
    assert "injected heartbeat failure" in caplog.text and "Traceback" in caplog.text
    assert "payload stopped cleanly" not in caplog.text


def test_failing_housekeeping_stops_the_service(
    profile: Profile, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, restore_root_level: None,
) -> None:
    def broken(self: HealthMonitor) -> list[Any]:
        raise KeyError("injected housekeeping failure")

    monkeypatch.setattr(HealthMonitor, "stalled", broken)
    rc = run_service(load_config(profile.path, environ={}), config_path=profile.path, duration_s=120)
    assert rc == 1
    assert "task 'housekeeping' failed" in caplog.text and "injected housekeeping failure" in caplog.text


def test_exception_in_a_receive_callback_fails_the_service(
    profile: Profile, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
    capsys: pytest.CaptureFixture[str], restore_root_level: None,
) -> None:
    """asyncio only reports an exception from a transport callback: the payload would go deaf silently."""

    def broken(self: PacketParser, data: bytes) -> list[Any]:
        raise ZeroDivisionError("injected parser bug")

    monkeypatch.setattr(PacketParser, "feed", broken)
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    autopilot.bind(("127.0.0.1", profile.port))
    autopilot.settimeout(120)

    def answer_the_first_heartbeat() -> None:
        _, address = autopilot.recvfrom(4096)
        autopilot.sendto(b"\xfd\x09", address)

    try:
        rc = run_in_main_thread(profile, answer_the_first_heartbeat)
    finally:
        autopilot.close()
    assert rc == 1
    assert "stopped on a failure: event loop: " in capsys.readouterr().err
    assert "Traceback" in caplog.text and "injected parser bug" in caplog.text


# ---- item 5: SIGHUP re-reads the profile it was started with -----------------------------------
def test_sighup_reloads_the_profile_and_applies_the_log_level(
    profile: Profile, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
    restore_root_level: None,
) -> None:
    profile.write("WARNING")
    notify = NotifySocket(tmp_path / "notify.sock")
    monkeypatch.setenv("NOTIFY_SOCKET", str(notify.path))

    def reload_then_stop() -> None:
        ready = notify.wait_for("READY=1", 120)
        assert logging.getLogger().level == logging.WARNING
        profile.write("DEBUG")
        os.kill(os.getpid(), signal.SIGHUP)
        reloading = notify.wait_for("RELOADING=1", 10, after=ready + 1)
        assert "MONOTONIC_USEC=" in notify.messages[reloading][1]
        notify.wait_for("READY=1", 10, after=reloading)
        assert logging.getLogger().level == logging.DEBUG
        os.kill(os.getpid(), signal.SIGTERM)

    try:
        assert run_in_main_thread(profile, reload_then_stop) == 0
    finally:
        notify.close()
    assert "SIGHUP: applied ['service.log_level']; needs a restart: nothing" in caplog.text
    assert "no config file" not in caplog.text


@pytest.mark.slow
def test_sighup_reloads_a_real_payload_app_run_process(profile: Profile, tmp_path: Path) -> None:
    """``payload-app run --config`` as systemd starts it: SIGHUP (ExecReload) changes the log level live."""
    profile.write("WARNING")
    notify = NotifySocket(tmp_path / "notify.sock")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PAYLOAD_")}
    env["NOTIFY_SOCKET"] = str(notify.path)
    log_path = tmp_path / "stderr.log"
    with log_path.open("w") as log, subprocess.Popen(
        [sys.executable, "-m", "payload_app", "run", "--config", str(profile.path)],
        stdout=subprocess.DEVNULL, stderr=log, env=env,
    ) as proc:
        try:
            ready = notify.wait_for("READY=1", 150)
            assert "payload ready" not in log_path.read_text()  # INFO is below WARNING
            profile.write("INFO")
            proc.send_signal(signal.SIGHUP)
            notify.wait_for("READY=1", 15, after=ready + 1)
            deadline = time.monotonic() + 10
            while "SIGHUP: applied" not in log_path.read_text() and time.monotonic() < deadline:
                time.sleep(0.1)
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(30) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
            notify.close()
    text = log_path.read_text()
    assert "SIGHUP: applied ['service.log_level']; needs a restart: nothing" in text, text[-3000:]
    assert "payload stopped cleanly" in text  # logged at INFO: the reloaded level is in force


# ---- item 11: the start-timeout extension is capped ---------------------------------------------
def test_start_timeout_extensions_stop_at_the_cap(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    notify = NotifySocket(tmp_path / "notify.sock")
    notifier = SystemdNotifier(str(notify.path))
    cap_s = 0.6

    async def slow_start() -> tuple[float, str]:
        t0 = time.monotonic()
        task = asyncio.ensure_future(asyncio.sleep(1.5, result="loaded"))
        result = await await_extending_start(task, notifier, cap_s, step_s=0.25, poll_s=0.1)
        return t0, result

    try:
        t0, result = asyncio.run(slow_start())
        with pytest.raises(AssertionError):
            notify.wait_for("never", 0.3)
    finally:
        notifier.close()
        notify.close()
    assert result == "loaded"
    extends = [(t, int(m.split("=")[1])) for t, m in notify.messages if m.startswith("EXTEND_TIMEOUT_USEC=")]
    assert len(extends) >= 4, notify.messages
    # Every extension ends by the cap (plus delivery slack); none is sent after it.
    assert all(t + usec / 1e6 <= t0 + cap_s + 0.1 for t, usec in extends), (t0, extends)
    assert extends[-1][0] <= t0 + cap_s + 0.1
    assert "no more start-timeout extensions" in caplog.text


def test_start_timeout_is_never_extended_with_a_zero_cap(tmp_path: Path) -> None:
    notify = NotifySocket(tmp_path / "notify.sock")
    notifier = SystemdNotifier(str(notify.path))

    async def start() -> None:
        await await_extending_start(asyncio.ensure_future(asyncio.sleep(0.3)), notifier, 0.0, poll_s=0.05)

    try:
        asyncio.run(start())
        with pytest.raises(AssertionError):
            notify.wait_for("EXTEND_TIMEOUT_USEC=", 0.3)
    finally:
        notifier.close()
        notify.close()


def test_a_second_reload_compares_with_what_the_first_applied() -> None:
    from payload_app.config import config_from_mapping
    from payload_app.service.reload import changed_keys, reloaded_config

    old = config_from_mapping({"service": {"log_level": "WARNING"}, "link": {"heartbeat_hz": 2.0}})
    new = config_from_mapping({"service": {"log_level": "DEBUG"}, "link": {"heartbeat_hz": 5.0}})
    running = reloaded_config(old, new, ["service.log_level"])
    assert running.service.log_level == "DEBUG" and running.link.heartbeat_hz == 2.0  # restart-only kept
    assert changed_keys(running, old) == ["service.log_level"]  # back to WARNING: seen as a change, applied
    assert changed_keys(running, new) == ["link.heartbeat_hz"]  # still reported as needing a restart
