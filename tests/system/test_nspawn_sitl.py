"""``payload@sitl.service`` under a real systemd, flying against ``payload-app sitl up`` (issue 14 item 5).

The container is the one of :mod:`tests.system.test_nspawn_unit` (host root, volatile, the
checkout and venv bound in). It has ``--private-network`` (only its own ``lo``), so the simulated
vehicle runs **inside** it too: ``sitl up`` (hub on 127.0.0.1:14550, stub, world, RFP/1 cameras on
127.0.0.1:5600-5602) as a transient unit ``sitl-up.service`` (``systemd-run``), then the shipped
``payload@sitl.service`` with ``/etc/payload/sitl.toml``: ``config/sitl.toml`` unchanged except for
its two checkout-relative paths made absolute. Test-only drop-ins shorten the watchdog
(WatchdogSec=5) and the abort grace after it (TimeoutAbortSec=5), and point ``geo.terrain_file``
at the DEM ``sitl up`` writes into ``--out /srv/sitl-up`` before it is ready (as ``sitl run`` does).

The ground tool (:mod:`tests.system.ground_station`, a pymavlink listener) runs on the host in the
container's network namespace (``nsenter --net``): it joins the hub, switches detection on with
MAV_CMD_USER_1 to component 191 and logs what it receives. Checked, in order, on one container:

1. ``payload@sitl`` reaches ``active (running)`` (READY=1) with frame sets counted in its status;
2. the ground tool receives the payload's HEARTBEAT and ONBOARD_COMPUTER_STATUS from 191, the
   ACCEPTED ack of MAV_CMD_USER_1, and PAYLOAD_TRACK_REPORTs;
3. a hang injected with SIGSTOP to the main PID is killed by the watchdog (systemd sends SIGABRT
   and then SIGCONT, so the stopped process dies of the SIGABRT; TimeoutAbortSec=5 bounds the
   SIGKILL fallback), the result is 'watchdog', NRestarts goes up by one, the payload
   sends nothing while stopped, and after the restart detection is on again (the ground tool
   repeats MAV_CMD_USER_1), frame sets are processed and heartbeats and companion status resume
   (track reports after the restart are counted, not required: they depend on what the survey
   has in view by then);
4. ``systemctl stop`` ends it: inactive, Result=success, exit status 0, no failed state.

Marked ``system`` and ``slow``; skipped with the reason where nspawn is unavailable.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from payload_app.config import load_config
from payload_app.service.install import SYSTEMD_DIR, InstallPlan, render_profile_dropin
from tests.system.nspawn import Bind, Container, boot_unavailable
from tests.system.test_nspawn_unit import (
    CODE_PATHS_PLACEHOLDER,
    INIT_ARGS,
    REPO,
    code_paths,
    frames_in_status,
    make_world_readable,
    wait_for,
)

UNIT = "payload@sitl.service"
SITL_UNIT = "sitl-up.service"
SUPERVISOR_ID = 191
BOOT_TIMEOUT_S = 90.0
READY_TIMEOUT_S = 200.0
"""Torch import, model load and a first inference on a loaded 2-core CPU next to the renderer."""
REPORTS_TIMEOUT_S = 90.0
WATCHDOG_DROPIN = """\
# TEST-ONLY (tests/system/test_nspawn_sitl.py): a hang is caught in 5 s instead of 15, and a
# process that does not die of the watchdog's SIGABRT is SIGKILLed 5 s later, not TimeoutStopSec.
[Service]
WatchdogSec=5
TimeoutAbortSec=5
"""
RELATIVE_PATHS = ("config/calibration/sitl.toml", "config/models/sitl_detector.pt")
SITL_OUT = Path("/srv/sitl-up")
"""``sitl up --out`` in the container: not under /tmp or /var/tmp, which the unit's PrivateTmp hides."""
TERRAIN_DROPIN = f"""\
# TEST-ONLY: the DEM that `sitl up` writes before it is ready, as `payload-app sitl run` passes it.
[Service]
Environment=PAYLOAD_GEO__TERRAIN_FILE={SITL_OUT / "terrain.tif"}
"""


def sitl_profile() -> str:
    """``config/sitl.toml`` with its checkout-relative paths absolute (the unit's cwd is /)."""
    text = (REPO / "config/sitl.toml").read_text()
    for rel in RELATIVE_PATHS:
        assert f'"{rel}"' in text, f"config/sitl.toml no longer names {rel}"
        text = text.replace(f'"{rel}"', f'"{REPO / rel}"')
    return text


def stage_binds(stage: Path) -> list[Bind]:
    """The installed units for profile ``sitl`` (no payload.target), the test drop-ins and the profile."""
    plan = InstallPlan(root=Path("/"), venv=Path(sys.prefix), profile="sitl")
    files = {path: text for path, text in plan.files().items() if path.name != "payload.target"}
    profile = sitl_profile()
    profile_path = stage / "sitl.toml"
    profile_path.write_text(profile)
    files.update({
        Path("/etc/systemd/system/payload@.service.d/python-under-root.conf"):
            (SYSTEMD_DIR / "testing/python-under-root.conf").read_text().replace(
                CODE_PATHS_PLACEHOLDER, " ".join(str(p) for p in code_paths())).replace("@REPO@", str(REPO)),
        Path(f"/etc/systemd/system/{UNIT}.d/profile.conf"): render_profile_dropin(load_config(profile_path)),
        Path(f"/etc/systemd/system/{UNIT}.d/fast-watchdog.conf"): WATCHDOG_DROPIN,
        Path(f"/etc/systemd/system/{UNIT}.d/sitl-terrain.conf"): TERRAIN_DROPIN,
        Path("/etc/payload/sitl.toml"): profile,
    })
    binds = []
    for path, text in files.items():
        host = stage / "etc-files" / path.relative_to("/")
        host.parent.mkdir(parents=True, exist_ok=True)
        host.write_text(text)
        binds.append(Bind(host, path))
    make_world_readable(stage)
    return binds + [Bind(path, path) for path in code_paths()]


@dataclass
class GroundLog:
    """What the ground tool printed, collected by a reader thread."""

    lines: list[dict[str, object]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def since(self, t_mono_s: float, kind: str, src_comp: int | None = SUPERVISOR_ID) -> list[dict[str, object]]:
        """Messages of ``kind`` received at or after ``t_mono_s`` (host monotonic), from ``src_comp`` (None: any)."""
        with self.lock:
            return [m for m in self.lines if m["type"] == kind and src_comp in (None, m["src_comp"])
                    and float(str(m["t_mono_s"])) >= t_mono_s]

    def count(self, t_mono_s: float) -> dict[str, int]:
        """Heartbeats and companion status from 191, track reports from any payload component."""
        return {"HEARTBEAT": len(self.since(t_mono_s, "HEARTBEAT")),
                "ONBOARD_COMPUTER_STATUS": len(self.since(t_mono_s, "ONBOARD_COMPUTER_STATUS")),
                "PAYLOAD_TRACK_REPORT": len(self.since(t_mono_s, "PAYLOAD_TRACK_REPORT", None))}


@dataclass
class Flight:
    box: Container
    ground: GroundLog
    t_start_mono_s: float


def _read(proc: subprocess.Popen[str], log: GroundLog) -> None:
    assert proc.stdout is not None
    for text in proc.stdout:
        try:
            line = json.loads(text)
        except json.JSONDecodeError:
            continue
        with log.lock:
            log.lines.append(line)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flight]:
    """A booted container running ``sitl up`` and ``payload@sitl`` (not waited for), and the ground tool."""
    machine = f"payload-sitl-{os.getpid()}"
    reason = boot_unavailable(machine)
    if reason is not None:
        pytest.skip(reason)
    stage = tmp_path_factory.mktemp("nspawn-sitl")
    binds = stage_binds(stage)
    with Container(machine, binds, stage / "console.log", init_args=INIT_ARGS, lifetime_s=540) as box:
        box.wait_booted(BOOT_TIMEOUT_S)
        box.exec(["systemd-run", f"--unit={SITL_UNIT}", f"--working-directory={REPO}",
                  f"--setenv=PYTHONPATH={REPO}", "--setenv=PYTHONUNBUFFERED=1",
                  f"{sys.prefix}/bin/payload-app", "sitl", "up", "--out", str(SITL_OUT),
                  "--duration", "500", "--seed", "0"])
        wait_for(lambda: box.journal(SITL_UNIT), lambda j: "sitl up: ready" in j, 60, "sitl up ready")
        t_start = time.monotonic()
        box.exec(["systemctl", "start", "--no-block", UNIT])
        assert box.init_pid is not None
        ground = GroundLog()
        proc = subprocess.Popen(
            ["nsenter", f"--target={box.init_pid}", "--net", "--", sys.executable, "-m",
             "tests.system.ground_station", "--supervisor", str(SUPERVISOR_ID)],
            cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=(stage / "ground.err").open("w"), text=True)
        reader = threading.Thread(target=_read, args=(proc, ground), daemon=True)
        reader.start()
        try:
            yield Flight(box, ground, t_start)
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            print(f"ground tool received: {ground.count(0.0)}\n{UNIT} journal tail:\n{box.journal(UNIT)[-4000:]}"
                  f"\n{SITL_UNIT} journal tail:\n{box.journal(SITL_UNIT)[-2000:]}")


def main_pid(box: Container) -> int:
    return int(box.exec(["systemctl", "show", UNIT, "--property=MainPID", "--value"]).stdout.strip())


@pytest.mark.system
@pytest.mark.slow
def test_sitl_service_reaches_ready_and_counts_frame_sets(flight: Flight) -> None:
    state = wait_for(lambda: flight.box.unit_state(UNIT), lambda s: s.running and frames_in_status(s) >= 2,
                     READY_TIMEOUT_S, f"{UNIT} active (running) with frame sets in its status line")
    assert state.n_restarts == 0, flight.box.journal(UNIT)[-3000:]
    assert "payload ready: detection" in flight.box.journal(UNIT)
    print(f"READY after {time.monotonic() - flight.t_start_mono_s:.0f} s: {state.status_text}")


@pytest.mark.system
@pytest.mark.slow
def test_ground_tool_gets_heartbeats_companion_status_and_track_reports(flight: Flight) -> None:
    g = flight.ground
    wait_for(lambda: g.count(0.0), lambda c: c["HEARTBEAT"] >= 3 and c["ONBOARD_COMPUTER_STATUS"] >= 3,
             60, "heartbeats and ONBOARD_COMPUTER_STATUS from component 191")
    acks = wait_for(lambda: [a for a in g.since(0.0, "COMMAND_ACK") if a["command"] == 31010],
                    lambda a: any(x["result"] == 0 for x in a), 60, "MAV_CMD_USER_1 ACCEPTED by 191")
    assert acks
    wait_for(lambda: g.since(0.0, "PAYLOAD_TRACK_REPORT", None),
             lambda r: len(r) >= 1, REPORTS_TIMEOUT_S, "PAYLOAD_TRACK_REPORT at the ground tool")
    state = flight.box.unit_state(UNIT)
    assert state.status_text.startswith("detection on"), state
    print(f"ground tool so far: {g.count(0.0)}; status: {state.status_text}")


@pytest.mark.system
@pytest.mark.slow
def test_watchdog_restarts_a_hung_service_and_reports_resume(flight: Flight) -> None:
    box, g = flight.box, flight.ground
    before = wait_for(lambda: box.unit_state(UNIT), lambda s: s.running, READY_TIMEOUT_S, f"{UNIT} running")
    pid = main_pid(box)
    box.exec(["systemctl", "kill", "--kill-whom=main", "--signal=SIGSTOP", UNIT])
    t_hang = time.monotonic()
    after = wait_for(lambda: box.unit_state(UNIT), lambda s: s.n_restarts >= before.n_restarts + 1,
                     60, f"{UNIT} restarted by the watchdog")
    journal = box.journal(UNIT)
    assert f"{UNIT}: Watchdog timeout (limit 5s)" in journal, journal[-3000:]
    assert "Failed with result 'watchdog'" in journal, journal[-3000:]
    assert after.n_restarts == before.n_restarts + 1
    ready = wait_for(lambda: box.unit_state(UNIT), lambda s: s.running and frames_in_status(s) >= 1,
                     READY_TIMEOUT_S, f"{UNIT} running again with frame sets")
    assert main_pid(box) != pid
    t_restart = time.monotonic()
    # The ground tool repeats MAV_CMD_USER_1, so the new process switches detection on again and
    # keeps processing frame sets; its heartbeats and companion status reach the ground tool.
    resumed = wait_for(lambda: box.unit_state(UNIT),
                       lambda s: s.status_text.startswith("detection on")
                       and frames_in_status(s) >= frames_in_status(ready) + 2,
                       REPORTS_TIMEOUT_S, "detection on and frame sets processed after the restart")
    wait_for(lambda: g.count(t_restart), lambda c: c["HEARTBEAT"] >= 2 and c["ONBOARD_COMPUTER_STATUS"] >= 2,
             30, "heartbeats and companion status after the restart")
    # While stopped it sent nothing. The watchdog fires 4-5 s after the hang (5 s after the last
    # ping); systemd follows its SIGABRT with SIGCONT, so a last heartbeat may slip out then.
    silent = [m for m in g.since(t_hang + 1.0, "HEARTBEAT") if float(str(m["t_mono_s"])) < t_hang + 3.5]
    assert not silent, silent
    # Track reports depend on what the survey has in view by now: counted, not required here
    # (test_ground_tool_gets_heartbeats_companion_status_and_track_reports requires them).
    print(f"hang -> running again in {t_restart - t_hang:.0f} s; after the restart: {g.count(t_restart)}; "
          f"status: {resumed.status_text}")


@pytest.mark.system
@pytest.mark.slow
def test_systemctl_stop_ends_the_sitl_service_cleanly(flight: Flight) -> None:
    box = flight.box
    wait_for(lambda: box.unit_state(UNIT), lambda s: s.running, READY_TIMEOUT_S, f"{UNIT} running")
    t0 = time.monotonic()
    box.exec(["systemctl", "stop", UNIT], timeout_s=60)
    elapsed_s = time.monotonic() - t0
    state = box.unit_state(UNIT)
    journal = box.journal(UNIT)
    assert (state.active_state, state.result, state.exec_main_status) == ("inactive", "success", 0), journal[-3000:]
    assert "payload stopped cleanly" in journal, journal[-3000:]
    failed = box.exec(["systemctl", "is-failed", UNIT], check=False).stdout.strip()
    assert failed == "inactive", failed
    assert elapsed_s < 30.0, f"stop took {elapsed_s:.1f} s"
    print(f"stopped in {elapsed_s:.1f} s")


# ---- fast checks of what is staged (no container) -----------------------------------------------
def test_sitl_profile_is_config_sitl_with_absolute_paths(tmp_path: Path) -> None:
    path = tmp_path / "sitl.toml"
    path.write_text(sitl_profile())
    cfg = load_config(path, environ={"PAYLOAD_SERVICE__STATE_DIR": "/var/lib/payload/sitl"})
    assert cfg.sensors.source == "network" and cfg.link.url == "udpout:127.0.0.1:14550"
    assert Path(cfg.sensors.calibration_file).is_file() and Path(cfg.sensors.calibration_file).is_absolute()
    assert cfg.link.supervisor_component_id == SUPERVISOR_ID


def test_staged_units_carry_the_fast_watchdog_and_loopback_profile(tmp_path: Path) -> None:
    binds = {bind.container: bind.host for bind in stage_binds(tmp_path)}
    dropin = binds[Path(f"/etc/systemd/system/{UNIT}.d/fast-watchdog.conf")].read_text()
    assert "WatchdogSec=5" in dropin and "TimeoutAbortSec=5" in dropin
    assert Path("/etc/systemd/system/payload.target") not in binds
    unit = binds[Path("/etc/systemd/system/payload@.service")].read_text()
    assert "payload-app run --config /etc/payload/%i.toml" in unit
    terrain = binds[Path(f"/etc/systemd/system/{UNIT}.d/sitl-terrain.conf")].read_text()
    assert f"Environment=PAYLOAD_GEO__TERRAIN_FILE={SITL_OUT}/terrain.tif" in terrain
