"""Camera clock -> local clock, from two-way exchanges (RFP/1 ``CLOCK_REQ``/``CLOCK_RESP``).

Each exchange gives ``t1`` (request sent, local ns), ``t2``/``t3`` (received/answered, camera
ns) and ``t4`` (answer received, local ns). Assuming symmetric one-way delays, the camera
instant ``(t2 + t3) / 2`` happened at local ``(t1 + t4) / 2``, within +-``rtt / 2`` where
``rtt = (t4 - t1) - (t3 - t2)``. :class:`CameraClockFit` keeps the newest ``window`` samples,
uses those with a round trip no longer than ``rtt_quantile`` of the window (delay spikes from
a loaded host are rejected, as NTP's clock filter does) and fits ``local = a + b * camera``
(offset and skew) by least squares; with fewer than ``min_fit`` samples it uses the
shortest-round-trip sample's offset alone.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ClockSample:
    """One exchange reduced to a pair: camera ns and local ns of one instant, and the round trip."""

    t_cam_ns: int
    t_local_ns: int
    rtt_ns: int


class CameraClockFit:
    """Offset and skew of a camera clock against local ``time.monotonic_ns()`` (see module doc)."""

    def __init__(self, *, window: int = 128, rtt_quantile: float = 0.2, min_fit: int = 8) -> None:
        if window < 2 or not 0 < rtt_quantile <= 1:
            raise ValueError("window must be >= 2 and rtt_quantile in (0, 1]")
        self._samples: deque[ClockSample] = deque(maxlen=window)
        self._rtt_quantile = rtt_quantile
        self._min_fit = min_fit
        self._fit: tuple[int, int, float, float] | None = None
        """(cam_ref_ns, local_ref_ns, intercept_ns, slope): local = local_ref + intercept + slope * (cam - cam_ref)."""
        self.samples_total = 0

    def add_exchange(self, t1_local_ns: int, t2_cam_ns: int, t3_cam_ns: int, t4_local_ns: int) -> ClockSample | None:
        """Add one exchange; None (ignored) when its times are inconsistent (negative round trip)."""
        rtt = (t4_local_ns - t1_local_ns) - (t3_cam_ns - t2_cam_ns)
        if rtt < 0 or t3_cam_ns < t2_cam_ns:
            return None
        sample = ClockSample((t2_cam_ns + t3_cam_ns) // 2, (t1_local_ns + t4_local_ns) // 2, rtt)
        self._samples.append(sample)
        self.samples_total += 1
        self._refit()
        return sample

    @property
    def ready(self) -> bool:
        return self._fit is not None

    def _refit(self) -> None:
        samples = list(self._samples)
        rtts = np.array([s.rtt_ns for s in samples], np.float64)
        cut = np.quantile(rtts, self._rtt_quantile)  # once, not per sample: 7 ms -> 0.2 ms per exchange
        keep = [s for s in samples if s.rtt_ns <= cut]
        best = min(samples, key=lambda s: s.rtt_ns)
        cam_ref, local_ref = best.t_cam_ns, best.t_local_ns
        if len(keep) < self._min_fit:
            self._fit = (cam_ref, local_ref, 0.0, 1.0)
            return
        x = np.array([s.t_cam_ns - cam_ref for s in keep], np.float64)
        y = np.array([s.t_local_ns - local_ref for s in keep], np.float64)
        if np.ptp(x) < 1e8:  # under 0.1 s of spread: the skew is not observable yet
            self._fit = (cam_ref, local_ref, float(np.median(y - x)), 1.0)
            return
        slope, intercept = np.polyfit(x, y, 1)
        self._fit = (cam_ref, local_ref, float(intercept), float(slope))

    def local_ns(self, t_cam_ns: int) -> int | None:
        """Local ``time.monotonic_ns()`` of camera instant ``t_cam_ns``; None before the first exchange."""
        if self._fit is None:
            return None
        cam_ref, local_ref, intercept, slope = self._fit
        return local_ref + round(intercept + slope * (t_cam_ns - cam_ref))

    @property
    def skew_ppm(self) -> float:
        """How much faster the camera clock runs than the local one, parts per million."""
        return 0.0 if self._fit is None else (1.0 / self._fit[3] - 1.0) * 1e6

    @property
    def best_rtt_ns(self) -> int | None:
        return min((s.rtt_ns for s in self._samples), default=None)
