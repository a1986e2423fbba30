"""MAVProxy (its own venv, built by ``make test`` or ``make mavproxy``) joins the hub as a second real ground station.

Beside a pymavlink ground station, MAVProxy must see the payload's components (supervisor 191,
cameras 100-102), read the supervisor's parameters (``param fetch`` to 1/191, over PARAM_REQUEST_LIST:
with ``param_ftp`` on, MAVProxy first tries a MAVLink FTP download the payload does not serve and
falls back only after its FTP retries, which on a loaded machine outlasted the test) and receive its
camera messages and companion status. What MAVProxy received is read back from its own tlog.
The hub runs in mavlink-router's targeted mode (:mod:`sitl.routing`).
"""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from pymavlink import mavutil

from payload_app.companion.settings import CompanionSettings
from payload_app.companion.status import CompanionReporter
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from sitl.hub import UdpHub
from tests.control.harness import D, camera_payload
from tests.ports import free_udp_port
from tests.report.factories import make_frame_set

REPO = Path(__file__).resolve().parents[2]
MAVPROXY_VENV = REPO / ".venv-mavproxy"
MAVPROXY = MAVPROXY_VENV / "bin" / "mavproxy.py"


def mavproxy_unavailable(venv: Path) -> str | None:
    """Why the MAVProxy venv at ``venv`` cannot be used (the Makefile's build failed or never ran), else None."""
    if (venv / ".installed").exists() and (venv / "bin" / "mavproxy.py").exists():
        return None
    failed = venv / ".build-failed"
    if failed.exists():
        return " ".join(failed.read_text(errors="replace").split())
    return f"{venv.name} not built (make test or make mavproxy builds it from the package index)"


@pytest.mark.skipif(shutil.which("make") is None,
                    reason="make not installed: this test runs the Makefile's mavproxy target (make test needs make)")
def test_mavproxy_venv_build_without_the_package_index_leaves_the_reason_and_does_not_fail(tmp_path: Path) -> None:
    """The Makefile's build, run for real with pip cut off from every index: exit 0, no stamp, a reason."""
    venv = tmp_path / ".venv-mavproxy"
    assert "not built" in (mavproxy_unavailable(venv) or "")
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}  # under `make test`
    no_index = {"PIP_CONFIG_FILE": os.devnull, "PIP_NO_INDEX": "1", "PIP_FIND_LINKS": str(tmp_path)}
    make = ["make", "--no-print-directory", "-C", str(REPO), f"MAVPROXY_VENV={venv}"]
    done = subprocess.run([*make, "mavproxy"], env={**env, **no_index}, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "its test will be skipped" in done.stdout
    assert not (venv / ".installed").exists()
    reason = mavproxy_unavailable(venv) or ""
    assert "failed (no access to the package index?)" in reason and "MAVProxy==1.8.75" in reason, reason
    # Once stamped (newer than requirements-mavproxy.txt), the target is up to date: no rebuild.
    (venv / "bin" / "mavproxy.py").touch()
    (venv / ".installed").touch()
    assert mavproxy_unavailable(venv) is None
    assert subprocess.run([*make, "-q", "mavproxy"], env=env, timeout=30).returncode == 0


_REASON = mavproxy_unavailable(MAVPROXY_VENV)


@pytest.mark.skipif(_REASON is not None, reason=f"no usable MAVProxy venv: {_REASON}")
def test_mavproxy_sees_components_reads_parameters_and_receives_camera_messages(tmp_path: Path) -> None:
    tlog = tmp_path / "mavproxy.tlog"

    async def scenario() -> None:
        port = free_udp_port()
        async with UdpHub("127.0.0.1", port, routing="targeted"):
            link = MavlinkLink(LinkSettings(url=f"udpout:127.0.0.1:{port}", message_rates_hz={}), dialect=D)
            async with link:
                server, sink, _capture = camera_payload(link, tmp_path)
                companion = CompanionReporter(CompanionSettings(), link, D, component_id=191, storage_dir=tmp_path,
                                              post_warning=server.outbox.post, link_bytes=lambda: (0, 0))
                async with server, sink, companion:
                    proc = subprocess.Popen(
                        [str(MAVPROXY), f"--master=udpout:127.0.0.1:{port}", "--non-interactive",
                         "--target-system=1", "--target-component=191", "--source-system=254",
                         f"--logfile={tlog}", "--cmd=set heartbeat 1; set param_ftp 0; param fetch"],
                        cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                        stderr=subprocess.STDOUT)
                    try:
                        for i in range(30):
                            sink.on_frame_set(make_frame_set(i))  # CAMERA_IMAGE_CAPTURED, broadcast
                            await asyncio.sleep(0.5)
                    finally:
                        proc.terminate()
                        try:
                            proc.wait(10)
                        except subprocess.TimeoutExpired:
                            proc.kill()

    asyncio.run(scenario())
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    seen: dict[tuple[int, str], int] = {}
    param_names: set[str] = set()
    while (msg := log.recv_match()) is not None:
        key = (msg.get_srcComponent(), msg.get_type())
        seen[key] = seen.get(key, 0) + 1
        if msg.get_type() == "PARAM_VALUE" and msg.get_srcComponent() == 191:
            param_names.add(msg.param_id)
    for comp in (191, 100, 101, 102):
        assert seen.get((comp, "HEARTBEAT"), 0) >= 3, seen
    assert {"DET_MIN_CONF", "RPT_RATE_HZ"} <= param_names, param_names
    assert seen.get((100, "CAMERA_IMAGE_CAPTURED"), 0) + seen.get((191, "CAMERA_IMAGE_CAPTURED"), 0) >= 5, seen
    assert seen.get((191, "ONBOARD_COMPUTER_STATUS"), 0) >= 5, seen
