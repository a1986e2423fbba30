"""PX4's time-offset filter (Holt double exponential smoothing of offset and skew).

Each sample is one TIMESYNC round trip: ``offset_ns = (t_send + t_recv) / 2 - t_remote``, the
local clock minus the remote clock in nanoseconds, assuming symmetric one-way delays. Samples
with ``rtt >= max_rtt_ms`` are rejected. While not converged (fewer than ``convergence_window``
samples) the gains move from their initial to their final values along PX4's curve
``p = 1 - exp(0.5 * (1 - 1 / (1 - progress)))``. Once converged, a sample deviating from the
estimate by more than ``max_deviation_ms`` is discarded; ``max_consecutive_high_deviation`` of
them in a row mean the remote clock jumped and the filter resets.
"""

from __future__ import annotations

import math
from enum import Enum

from payload_app.mavlink.settings import TimeSyncSettings


class SampleOutcome(str, Enum):
    ACCEPTED = "accepted"
    HIGH_RTT = "high_rtt"
    HIGH_DEVIATION = "high_deviation"
    RESET = "reset"


class OffsetFilter:
    """Offset/skew estimator; ``offset_ns`` is local minus remote (ns), ``skew_ns`` its change per sample."""

    def __init__(self, settings: TimeSyncSettings) -> None:
        self.settings = settings
        self.offset_ns = 0.0
        self.skew_ns = 0.0
        self.samples = 0
        self.resets = 0
        self.rejected_rtt = 0
        self.rejected_deviation = 0
        self._high_deviation_count = 0

    @property
    def converged(self) -> bool:
        return self.samples >= self.settings.convergence_window

    def reset(self) -> None:
        """Forget everything (remote clock restarted or jumped)."""
        self.offset_ns = 0.0
        self.skew_ns = 0.0
        self.samples = 0
        self._high_deviation_count = 0
        self.resets += 1

    def _gains(self) -> tuple[float, float]:
        s = self.settings
        if self.converged:
            return s.alpha_gain_final, s.beta_gain_final
        progress = self.samples / s.convergence_window
        p = 1.0 - math.exp(0.5 * (1.0 - 1.0 / (1.0 - progress)))
        alpha = p * s.alpha_gain_final + (1.0 - p) * s.alpha_gain_initial
        beta = p * s.beta_gain_final + (1.0 - p) * s.beta_gain_initial
        return alpha, beta

    def add(self, offset_ns: float, rtt_ns: float) -> SampleOutcome:
        """Offer one round-trip sample; returns what the filter did with it."""
        if rtt_ns >= self.settings.max_rtt_ms * 1e6 or rtt_ns < 0:
            self.rejected_rtt += 1
            return SampleOutcome.HIGH_RTT
        deviation_ns = abs(self.offset_ns - offset_ns)
        if self.converged and deviation_ns > self.settings.max_deviation_ms * 1e6:
            self._high_deviation_count += 1
            self.rejected_deviation += 1
            if self._high_deviation_count >= self.settings.max_consecutive_high_deviation:
                self.reset()
                return SampleOutcome.RESET
            return SampleOutcome.HIGH_DEVIATION
        alpha, beta = self._gains()
        if self.samples == 0:
            self.offset_ns = float(offset_ns)
            self.skew_ns = 0.0
        else:
            previous = self.offset_ns
            self.offset_ns = alpha * offset_ns + (1.0 - alpha) * (self.offset_ns + self.skew_ns)
            self.skew_ns = beta * (self.offset_ns - previous) + (1.0 - beta) * self.skew_ns
        self.samples += 1
        self._high_deviation_count = 0
        return SampleOutcome.ACCEPTED
