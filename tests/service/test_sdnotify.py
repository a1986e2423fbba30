"""The notify protocol reaches a real AF_UNIX datagram socket, like systemd's."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

from payload_app.service.sdnotify import SystemdNotifier, watchdog_interval_s


@pytest.fixture
def notify_socket(tmp_path: Path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2)
    yield str(path), sock
    sock.close()


def test_ready_status_watchdog_are_datagrams(notify_socket) -> None:
    path, sock = notify_socket
    n = SystemdNotifier(path)
    assert n.enabled
    assert n.ready("model loaded")
    assert sock.recv(1024) == b"READY=1\nSTATUS=model loaded"
    assert n.watchdog()
    assert sock.recv(1024) == b"WATCHDOG=1"
    assert n.extend_timeout(2.5)
    assert sock.recv(1024) == b"EXTEND_TIMEOUT_USEC=2500000"
    n.close()


def test_abstract_socket_name() -> None:
    name = f"payload-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2)
    try:
        assert SystemdNotifier("@" + name).stopping()
        assert sock.recv(1024).startswith(b"STOPPING=1")
    finally:
        sock.close()


def test_outside_systemd_is_a_noop(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = SystemdNotifier()
    assert not n.enabled and not n.ready("x")


def test_dead_socket_never_raises(tmp_path: Path) -> None:
    assert SystemdNotifier(str(tmp_path / "missing.sock")).watchdog() is False


def test_a_manager_that_stops_reading_never_blocks_the_service(notify_socket) -> None:
    """The manager's queue fills (nobody reads): the notifications beyond it are dropped at once,
    not waited for (a blocking send stalled the service's event loop), and sending resumes."""
    import time

    path, sock = notify_socket
    n = SystemdNotifier(path)
    t0 = time.monotonic()
    sent = [n.watchdog() for _ in range(500)]
    assert time.monotonic() - t0 < 1.0
    assert sent[0] and not all(sent)  # the queue (net.unix.max_dgram_qlen, 10 by default) filled
    while True:  # the manager catches up
        sock.settimeout(0.05)
        try:
            sock.recv(1024)
        except TimeoutError:
            break
    assert n.stopping("bye")
    assert sock.recv(1024).startswith(b"STOPPING=1")
    n.close()


def test_watchdog_interval(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "10000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert watchdog_interval_s() == 5.0
    monkeypatch.setenv("WATCHDOG_PID", "1")
    assert watchdog_interval_s() is None
