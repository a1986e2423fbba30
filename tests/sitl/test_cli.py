"""``payload-app sitl hub`` and ``sitl autopilot`` through their real handlers."""

from __future__ import annotations

import argparse
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from sitl.autopilot.mavlink_common import mavlink
from sitl.cli import register

DEMO = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "demo.toml"


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="payload-app")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return int(args.handler(args))


def test_autopilot_command_flies_and_prints_status(
    free_udp_port: Callable[[], int], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ground:
        ground.bind(("127.0.0.1", port))
        ground.settimeout(0.1)
        truth = tmp_path / "truth.jsonl"
        argv = ["sitl", "autopilot", "--scenario", str(DEMO), "--url", f"udpout:127.0.0.1:{port}",
                "--duration", "1.0", "--status-every", "0.4", "--truth", str(truth)]  # fmt: skip
        assert _run(argv) == 0
        parser = mavlink.MAVLink(None)
        kinds: set[str] = set()
        try:
            while True:
                kinds |= {m.get_type() for m in parser.parse_buffer(ground.recv(65535)) or []}
        except TimeoutError:
            pass
    assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT"} <= kinds
    out = capsys.readouterr().out
    assert "scenario 'demo'" in out
    assert out.count("link=up") == 2
    assert truth.stat().st_size > 0


def test_autopilot_command_reports_bad_scenario(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[mission]\nspeed = 3\n", encoding="utf-8")
    assert _run(["sitl", "autopilot", "--scenario", str(bad)]) == 2
    assert "mission.speed: unknown key" in capsys.readouterr().err


def test_autopilot_command_reports_bad_url(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["sitl", "autopilot", "--scenario", str(DEMO), "--url", "serial:/dev/ttyS0"]) == 2
    assert "connection url 'serial:/dev/ttyS0'" in capsys.readouterr().err


def test_hub_command_forwards(free_udp_port: Callable[[], int], capsys: pytest.CaptureFixture[str]) -> None:
    port = free_udp_port()
    result: list[int] = []
    argv = ["sitl", "hub", "--port", str(port), "--duration", "1.0", "--status-every", "0.6"]
    thread = threading.Thread(target=lambda: result.append(_run(argv)))
    thread.start()
    time.sleep(0.3)
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b.settimeout(1.0)
    b.sendto(b"join", ("127.0.0.1", port))
    time.sleep(0.05)
    a.sendto(b"ping", ("127.0.0.1", port))
    assert b.recv(100) == b"ping"
    thread.join(3.0)
    a.close()
    b.close()
    assert result == [0]
    assert "2 peer(s)" in capsys.readouterr().out


def test_hub_command_reports_port_in_use(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert _run(["sitl", "hub", "--port", str(port), "--duration", "0.1"]) == 1
    assert "cannot listen" in capsys.readouterr().err


def test_sitl_without_subcommand_shows_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["sitl"]) == 2
    assert "autopilot" in capsys.readouterr().out
