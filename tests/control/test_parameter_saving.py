"""PARAM_SET never writes on the event loop: coalesced saves from a worker, none lost at shutdown.

Real parts: the MavlinkLink and ControlServer on UDP, a pymavlink ground station, the real
atomic JSON writer with its fsyncs; only made slow (0.3 s per write, a busy SD card) so that a
write on the loop would show as loop lag and late PARAM_VALUE echoes.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from payload_app.control import parameters
from payload_app.control.parameters import CoalescingSaver
from tests.control.harness import D, control_rig, loop_lag_probe

SLOW_WRITE_S = 0.3


@pytest.fixture
def slow_writes(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Every parameter write takes SLOW_WRITE_S; returns the names of the threads that wrote."""
    threads: list[str] = []
    real = parameters.write_json_atomic

    def slow(path: Path, document: Any) -> None:
        time.sleep(SLOW_WRITE_S)
        real(path, document)
        threads.append(threading.current_thread().name)

    monkeypatch.setattr(parameters, "write_json_atomic", slow)
    return threads


def test_param_set_burst_is_answered_at_once_and_saved_coalesced_off_the_loop(
    tmp_path: Path, slow_writes: list[str]
) -> None:
    values = [round(0.51 + 0.01 * i, 2) for i in range(10)]

    async def scenario() -> tuple[list[float], float]:
        async with control_rig(tmp_path) as rig:
            async with loop_lag_probe() as lags:
                await asyncio.sleep(0.02)
                echo_s = []
                for value in values:
                    start = len(rig.client.received)
                    t0 = time.perf_counter()
                    rig.client.send(D.MAVLink_param_set_message(1, 191, b"DET_MIN_CONF", value, 9))
                    echo = await rig.client.expect("PARAM_VALUE", lambda m: m.param_id == "DET_MIN_CONF", start=start)
                    echo_s.append(time.perf_counter() - t0)
                    assert echo.param_value == pytest.approx(value)
                await asyncio.sleep(0.02)
            assert rig.params.saver is not None
            assert rig.params.saver.writes <= 2  # the first set at once, the rest coalesced into one
            return echo_s, max(lags)

    echo_s, max_lag_s = asyncio.run(scenario())  # leaving the rig closes the table: the last write
    assert max(echo_s) < SLOW_WRITE_S, echo_s  # echoes never wait for the disk
    assert max_lag_s < SLOW_WRITE_S, max_lag_s
    assert json.loads((tmp_path / "parameters.json").read_text())["DET_MIN_CONF"] == pytest.approx(values[-1])
    assert 1 <= len(slow_writes) <= 3 and threading.main_thread().name not in slow_writes, slow_writes


def test_saver_writes_newest_at_most_once_per_interval_and_flushes_on_close(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "p.json"
    saver = CoalescingSaver(path, min_interval_s=5.0)
    t0 = time.monotonic()
    for i in range(200):
        saver.save({"X": float(i)})
    while saver.writes == 0 and time.monotonic() - t0 < 4:
        time.sleep(0.01)
    time.sleep(0.1)
    assert saver.writes == 1  # the first write at once, then the worker waits out the interval
    saver.close()  # the pending newest value is written now, not after the interval
    assert time.monotonic() - t0 < 5.0
    assert json.loads(path.read_text()) == {"X": 199.0} and saver.writes <= 2
    saver.save({"X": -1.0})  # after close: written synchronously
    assert json.loads(path.read_text()) == {"X": -1.0}


def test_saver_worker_ends_when_idle_and_a_later_save_starts_another(tmp_path: Path) -> None:
    saver = CoalescingSaver(tmp_path / "p.json", min_interval_s=0.05)
    saver.save({"X": 1.0})
    deadline = time.monotonic() + 5
    while saver._worker is not None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert saver._worker is None and saver.writes == 1
    saver.save({"X": 2.0})
    saver.close()
    assert json.loads((tmp_path / "p.json").read_text()) == {"X": 2.0} and saver.writes == 2


def test_unwritable_state_dir_is_logged_and_the_value_kept(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    table = parameters.ParameterTable(
        parameters.payload_parameters(parameters.ControlSettings(), parameters.ReportSettings()),
        blocker / "p.json")
    table.set("DET_MIN_CONF", 0.7)
    table.close()
    assert table.get("DET_MIN_CONF") == 0.7
    assert "cannot persist parameters" in caplog.text
