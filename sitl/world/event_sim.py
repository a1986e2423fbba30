"""Event-camera simulation from rendered log intensity (the ESIM / v2e idea, vectorised).

Each pixel keeps a reference log intensity; whenever the rendered log intensity departs from it
by a whole contrast threshold ``C`` (per-pixel, with mismatch) the pixel emits one event per
threshold crossed (ON for brighter, OFF for darker, capped by the refractory period) and moves
its reference along. Intensity is rendered at a few sub-times inside the window; the crossings
of each sub-step get times spread over that step. On top: background-activity noise (more in
the dark) and hot pixels. The result is real :class:`~payload_app.sensors.events.EventArrays`,
binned with the payload's own :func:`~payload_app.sensors.events.bin_polarity`.

The reference at the window start is the first sub-frame plus a random fraction of a threshold
(the sensor's memory of earlier changes is unknown), so a static scene under a static camera
gives nothing but noise, and every event comes from motion in the rendered scene.
"""

from __future__ import annotations

import numpy as np

from payload_app.sensors.events import EventArrays
from sitl.world.settings import EventSettings


class EventSimulator:
    """Turns a burst of intensity frames into events, for a sensor of ``shape_hw`` pixels."""

    def __init__(self, settings: EventSettings, shape_hw: tuple[int, int], seed: int) -> None:
        self.settings = settings
        self.shape_hw = shape_hw
        rng = np.random.default_rng([seed, 11])
        self.threshold = np.maximum(
            settings.contrast_threshold + settings.threshold_sigma * rng.standard_normal(shape_hw), 0.03
        ).astype(np.float32)
        n_hot = round(settings.hot_pixel_fraction * shape_hw[0] * shape_hw[1])
        self.hot_pixels = rng.choice(shape_hw[0] * shape_hw[1], size=n_hot, replace=False)

    def log_intensity(self, luminance: np.ndarray) -> np.ndarray:
        """``log(I + eps)`` of a linear luminance image (0..1, daylight white = 1)."""
        return np.log(np.maximum(luminance, 0.0) + self.settings.log_eps).astype(np.float32)

    def simulate(self, log_frames: list[np.ndarray], times_us: np.ndarray, rng: np.random.Generator,
                 darkness: float = 0.0) -> EventArrays:
        """Events between the first and last of ``log_frames`` ((H, W) each, at ``times_us``).

        ``darkness`` in 0..1 scales the background activity up (x6 at full darkness).
        """
        s = self.settings
        if len(log_frames) < 2 or len(log_frames) != len(times_us):
            raise ValueError(f"need >= 2 log frames with one time each, got {len(log_frames)} and {len(times_us)}")
        h, w = self.shape_hw
        thr = self.threshold
        ref = log_frames[0] + (rng.random((h, w), dtype=np.float32) - 0.5) * thr
        xs, ys, ps, ts = [], [], [], []
        for k in range(1, len(log_frames)):
            t0, t1 = int(times_us[k - 1]), int(times_us[k])
            step_s = (t1 - t0) * 1e-6
            cap = max(int(step_s / s.refractory_s), 1) if s.refractory_s > 0 else 1 << 20
            diff = log_frames[k] - ref
            n = np.minimum(np.floor(np.abs(diff) / thr), cap).astype(np.int32)
            ref += np.sign(diff) * n * thr
            idx = np.flatnonzero(n)
            if idx.size == 0:
                continue
            counts = n.ravel()[idx]
            flat = np.repeat(idx, counts)
            pol = np.repeat((diff.ravel()[idx] > 0).astype(np.uint8), counts)
            xs.append(flat % w)
            ys.append(flat // w)
            ps.append(pol)
            ts.append(rng.integers(t0, max(t1, t0 + 1), size=flat.size))
        t_first, t_last = int(times_us[0]), int(times_us[-1])
        duration_s = (t_last - t_first) * 1e-6
        rate = s.noise_rate_hz * (1.0 + 5.0 * float(np.clip(darkness, 0.0, 1.0)))
        n_noise = int(rng.poisson(rate * duration_s * h * w))
        if n_noise:
            flat = rng.integers(0, h * w, size=n_noise)
            xs.append(flat % w)
            ys.append(flat // w)
            ps.append(rng.integers(0, 2, size=n_noise).astype(np.uint8))
            ts.append(rng.integers(t_first, max(t_last, t_first + 1), size=n_noise))
        if self.hot_pixels.size:
            per_pixel = rng.poisson(150.0 * duration_s, size=self.hot_pixels.size)
            flat = np.repeat(self.hot_pixels, per_pixel)
            xs.append(flat % w)
            ys.append(flat // w)
            ps.append((rng.random(flat.size) < 0.8).astype(np.uint8))
            ts.append(rng.integers(t_first, max(t_last, t_first + 1), size=flat.size))
        if not xs:
            return EventArrays.empty()
        t_rel = (np.concatenate(ts) - t_first).astype(np.int32)
        order = np.argsort(t_rel)  # deterministic for equal input; ties have no meaning
        return EventArrays(
            np.concatenate(xs)[order].astype(np.uint16),
            np.concatenate(ys)[order].astype(np.uint16),
            np.concatenate(ps)[order].astype(np.uint8),
            t_rel[order].astype(np.int64) + t_first,
        )
