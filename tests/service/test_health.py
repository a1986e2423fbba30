from __future__ import annotations

from payload_app.service.health import HealthMonitor


class FakeClock:
    """Deterministic clock for the monitor (the monitor itself is real)."""

    def __init__(self) -> None:
        self.t_ns = 0

    def __call__(self) -> int:
        return self.t_ns

    def advance(self, s: float) -> None:
        self.t_ns += int(s * 1e9)


def test_stalled_stage_makes_it_unhealthy_and_recovers() -> None:
    clock = FakeClock()
    h = HealthMonitor(clock_ns=clock)
    h.register("capture", 1.0)
    h.register("detector", 5.0)
    clock.advance(0.5)
    h.beat("capture")
    assert h.healthy()
    clock.advance(1.2)
    assert [s.name for s in h.stalled()] == ["capture"]
    h.beat("capture", note="30 Hz")
    assert h.healthy()
    assert next(s for s in h.snapshot() if s.name == "capture").beats == 2


def test_paused_stage_is_not_stalled() -> None:
    clock = FakeClock()
    h = HealthMonitor(clock_ns=clock)
    h.register("detector", 1.0)
    h.pause("detector")
    clock.advance(10)
    assert h.healthy()
    h.pause("detector", False)
    clock.advance(1.5)
    assert not h.healthy()
