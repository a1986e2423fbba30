"""The mavlink benchmark pieces and the inspect command."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import pytest

from payload_app.cli import main
from payload_app.mavlink import bench
from payload_app.mavlink.dialect import load_dialect
from sitl.clock_peer import SimulatedClockPeer
from tests.mavlink.clock_peer import JitteryClockAutopilot


def test_rx_rate_counts_every_packet() -> None:
    packets = bench._telemetry_packets(load_dialect(), 500)
    for with_history in (False, True):
        out = bench._rx_rate(packets, with_history)
        assert out["packets"] == 501 and out["packets_per_s"] > 1000


def test_product_bench_without_a_peer_measures_rx_only() -> None:
    out = bench.run(quick=True)
    assert "timesync" not in out and out["rx_dispatch"]["packets"] == 5001


def test_timesync_bench_run_converges() -> None:
    run = bench._timesync_run(SimulatedClockPeer, 20.0, rate_hz=100.0, settle_s=0.2, timeout_s=10.0, seed=0)
    out = asyncio.run(run)
    assert out["converged"] and abs(out["error_after_convergence_max_abs_ms"]) < 1.0


@pytest.mark.slow
def test_full_quick_bench() -> None:
    out = bench.run(quick=True, clock_peer=SimulatedClockPeer)
    assert out["timesync"][0]["converged"]


def test_inspect_command(capsys: Any) -> None:
    peer = JitteryClockAutopilot(delay_ms=0.0, jitter_ms=0.0, loss=0.0)
    peer.start()
    try:
        rc = main(["mavlink", "inspect", "--url", f"udpout:127.0.0.1:{peer.port}", "--seconds", "0.5"])
    finally:
        peer.stop()
    report = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert report["heard"]["1/1"]["autopilot"] == 3 and report["health"]["autopilot_sysid"] == 1


def test_inspect_bad_url(capsys: Any) -> None:
    assert main(["mavlink", "inspect", "--url", "bogus"]) == 2
    out = capsys.readouterr()
    assert "bad MAVLink URL 'bogus'" in out.err and out.out == ""  # stdout is for the JSON only
